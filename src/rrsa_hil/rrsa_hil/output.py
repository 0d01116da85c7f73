"""Terminal and JSON output shared by every command: ``--set`` parsing, JSON emission.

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
