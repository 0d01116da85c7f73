"""Error lines of bounded length: a value shown shortened, a message kept to one line.

Pure standard library. Why: an error message that prints the value at fault (``got {value!r}``) can be
as large as the input, and a YAML alias bomb's value is exponentially larger than its file; every error
line shows a value through :func:`shown` (at most :data:`SHOWN_CHARS` characters plus ``...``, built
by :mod:`reprlib`, whose cost is bounded whatever the value's size) and every printer of an error line
passes it through :func:`one_line` (one line, at most :data:`MAX_LINE_CHARS`).
"""

from __future__ import annotations

import reprlib
from typing import Any

#: Characters of a value an error line shows (then ``...``).
SHOWN_CHARS = 60
#: Characters of one error line at most (then ``...``): a path, a field name and a shortened value fit.
MAX_LINE_CHARS = 600

_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxtuple = _REPR.maxlist = _REPR.maxarray = _REPR.maxset = _REPR.maxfrozenset = _REPR.maxdeque = 4
_REPR.maxdict = 4
# Long enough that reprlib does not cut a string in its middle before :func:`cut` keeps the head.
_REPR.maxstring = _REPR.maxlong = _REPR.maxother = 4 * SHOWN_CHARS


def cut(text: str, limit: int = SHOWN_CHARS) -> str:
    """``text`` whole when it has at most ``limit`` characters, else its first ``limit`` and ``...``."""
    return text if len(text) <= limit else text[:limit] + '...'


def shown(value: Any, limit: int = SHOWN_CHARS) -> str:
    """``repr(value)`` for an error line: one line, at most ``limit`` characters and ``...``.

    Nested containers show their first few items and levels only (``[[[...]]]``); the cost is bounded
    by those limits, not by the value's size."""
    try:
        text = _REPR.repr(value)
    except Exception:  # noqa: BLE001 - a value whose repr fails is still shown as its type
        text = f'<{type(value).__name__}>'
    return cut(' '.join(text.split()), limit)


def one_line(text: str, limit: int = MAX_LINE_CHARS) -> str:
    """``text`` as one line (every run of whitespace, newlines too, one space), at most ``limit``
    characters and ``...``."""
    return cut(' '.join(str(text)[: 4 * limit].split()), limit)
