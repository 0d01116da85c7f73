"""``rrsa compare A B``: the metrics of two runs side by side, with the change from A to B.

A and B are each a run folder (``scripts/run_graph.sh --out DIR``: its ``bag/`` is read), a bag
folder, or a metrics JSON file (what ``rrsa simulate --json`` / ``rrsa analyze --json`` wrote), so a
graph run can be compared with an engine run, a run with its replay, or one damping with another.
Prints a table (metric, unit, A, B, B - A, change in %) on stdout, and with ``--json`` the same as
one object per metric.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from rrsa_hil.errors import HilError
from rrsa_hil.output import check_output_file, emit

#: The run-status keys: compared as values, never as numbers.
STATUS_KEYS = ('complete', 'diverged', 'trip', 'steps', 'duration_reached')


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('a', metavar='A', help='first run: a run folder (its bag/), a bag folder or a metrics JSON file')
    p.add_argument('b', metavar='B', help='second run, the same kinds as A')
    p.add_argument(
        '--json',
        default=None,
        metavar='PATH',
        help="also write the comparison as JSON here ('-': stdout; default: the table only)",
    )


def metrics_of(what: str) -> dict[str, Any]:
    """The metrics JSON of a run folder, a bag folder or a metrics JSON file."""
    path = Path(what)
    if path.is_file():
        try:
            text = path.read_text(encoding='utf-8')
        except (OSError, UnicodeDecodeError) as exc:
            msg = f'{path}: cannot be read ({exc})'
            raise HilError(msg) from None
        # rrsa simulate and the run script print notes first: the metrics are the last JSON line.
        for line in reversed(text.strip().splitlines() or ['']):
            try:
                data = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(data, dict):
                return data
        try:
            data = json.loads(text)
        except json.JSONDecodeError:
            data = None
        if not isinstance(data, dict):
            msg = f'{path}: no metrics JSON object in it'
            raise HilError(msg)
        return data
    bag = path / 'bag' if (path / 'bag').is_dir() else path
    if not bag.is_dir():
        msg = f'{path}: not found (give a run folder, a bag folder or a metrics JSON file)'
        raise HilError(msg)
    # lazy: the bag analysis pulls numpy and scipy; a JSON-only comparison needs neither.
    from rrsa_hil.analysis.run import load
    from rrsa_hil.cli.analyze import check_bag  # lazy: as above

    check_bag(bag)
    return dict(load(bag).metrics)


def _number(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v)


def compare(a: dict[str, Any], b: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per metric of A or B (A's order first): ``metric``, ``a``, ``b``, ``change``, ``percent``."""
    rows = []
    for key in [*a, *(k for k in b if k not in a)]:
        va, vb = a.get(key), b.get(key)
        na, nb = _number(va), _number(vb)
        change = percent = None
        if key not in STATUS_KEYS and na is not None and nb is not None and math.isfinite(na) and math.isfinite(nb):
            change = nb - na
            percent = 100.0 * change / abs(na) if na != 0 else None
        rows.append({'metric': key, 'a': va, 'b': vb, 'change': change, 'percent': percent})
    return rows


def _cell(v: Any) -> str:
    if v is None:
        return '-'
    if isinstance(v, float):
        return f'{v:.4g}'
    if isinstance(v, dict):
        return json.dumps(v, sort_keys=True)
    return str(v)


def table(rows: list[dict[str, Any]], units: dict[str, str]) -> str:
    head = ('metric', 'unit', 'A', 'B', 'B - A', 'change')
    body = [
        (
            r['metric'],
            units.get(r['metric'], ''),
            _cell(r['a']),
            _cell(r['b']),
            _cell(r['change']),
            '-' if r['percent'] is None else f'{r["percent"]:+.1f} %',
        )
        for r in rows
    ]
    widths = [max(len(x[i]) for x in [head, *body]) for i in range(len(head))]
    lines = ['  '.join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip() for line in [head, *body]]
    return '\n'.join(lines)


def cmd_compare(args: argparse.Namespace) -> int:
    if args.json not in (None, '-'):
        check_output_file(args.json, '--json')
    a, b = metrics_of(args.a), metrics_of(args.b)
    rows = compare(a, b)
    # lazy: the unit table lives with the metrics (numpy is imported there).
    from rrsa_hil.sim.metrics import METRIC_UNITS

    sys.stdout.write(f'A: {args.a}\nB: {args.b}\n{table(rows, METRIC_UNITS)}\n')
    if args.json is not None:
        emit({'a': args.a, 'b': args.b, 'metrics': rows}, args.json)
    return 0
