"""Output shared by every command and report: ``--set`` parsing, JSON emission, the number formatter.

Standard library only (plus the parameter coercion of rrsa_msgs_py), so that any layer may use it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

from rrsa_msgs_py.params import coerce


class UsageError(Exception):
    """Bad command-line input (exit code 2)."""


def parse_sets(items: Sequence[str]) -> dict[str, Any]:
    """``NAME=VALUE`` pairs -> {name: value} (values parsed as bool, int, float or string)."""
    out: dict[str, Any] = {}
    for item in items:
        name, sep, value = item.partition('=')
        if not sep or not name:
            msg = f'--set expects NAME=VALUE, got {item!r}'
            raise UsageError(msg)
        out[name.strip()] = coerce(value)
    return out


def _clean(obj: Any) -> Any:
    """JSON-safe: non-finite floats become null."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, 'item'):
        return _clean(obj.item())
    return obj


def emit(obj: Any, dest: str | None) -> None:
    """Write JSON to ``dest`` ('-' for stdout)."""
    text = json.dumps(_clean(obj), indent=None if dest == '-' else 2, sort_keys=False)
    if dest is None or dest == '-':
        print(text, flush=True)
    else:
        with open(dest, 'w') as fh:
            fh.write(text + '\n')


# --- numbers in reports, tables and titles ------------------------------------------------------


def fmt(v: Any, digits: int = 3, *, plain: bool = False) -> str:
    """A value for a Markdown table, a report or a figure title.

    ``-`` when missing or not finite, ``yes``/``no`` for a flag, an integer as it is, a string as it
    is. A float to ``digits`` significant digits: ``plain`` gives ``{:.{digits}g}``; otherwise (the
    studies' tables) scientific notation below 1e-3 and from 1e6, and no decimals from 10**digits.
    numpy scalars count as the Python value they hold.
    """
    if v is None:
        return '-'
    if hasattr(v, 'item') and not isinstance(v, (str, bytes)):
        v = v.item()  # numpy scalar -> bool / int / float
    if isinstance(v, bool):
        return 'yes' if v else 'no'
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return '-'
        if plain:
            return f'{v:.{digits}g}'
        if v != 0.0 and (abs(v) >= 1e6 or abs(v) < 1e-3):
            return f'{v:.{digits - 1}e}'
        if abs(v) >= 10**digits:
            return f'{v:.0f}'
        return f'{v:.{digits}g}'
    return str(v)


def pct(v: float | None, digits: int = 2) -> str:
    """A relative change (0.05 -> ``+5.00 %``) as a signed percentage; ``-`` when missing or not finite."""
    if v is None or not math.isfinite(v):
        return '-'
    if v != 0.0 and abs(100.0 * v) < 0.5 * 10.0**-digits:
        return f'{100.0 * v:+.1e} %'
    return f'{100.0 * v:+.{digits}f} %'
