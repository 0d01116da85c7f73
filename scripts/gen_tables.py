"""The interface tables of docs/interface.md, generated from the code so that they cannot drift.

    .venv/bin/python scripts/gen_tables.py            # print the topic, parameter and exit-code tables
    .venv/bin/python scripts/gen_tables.py --write    # rewrite their blocks in docs/interface.md in place
    .venv/bin/python scripts/gen_tables.py --check    # exit 1 when docs/interface.md is stale

Each table sits in docs/interface.md between ``<!-- BEGIN GENERATED: NAME -->`` and
``<!-- END GENERATED: NAME -->``; --write replaces what is between the markers and nothing else.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path

from rrsa_bench_sim.bench_io import BenchIoParams
from rrsa_hil.config.run import NODE_PARAMS, RUNTIME_NODES
from rrsa_msgs_py import contract as C
from rrsa_msgs_py import exit_codes

ROOT = Path(__file__).resolve().parents[1]
INTERFACE = ROOT / 'docs' / 'interface.md'


def parameter_table() -> str:
    rows = [
        '| node | parameter | default | units | range / choices | runtime | description |',
        '| --- | --- | --- | --- | --- | --- | --- |',
    ]
    # bench_io (the real bench's I/O node) is no node of the engine's run configuration: its own class.
    for node, cls in [*NODE_PARAMS.items(), (C.NODE_BENCH_IO, BenchIoParams)]:
        for name, (default, spec) in cls.specs().items():
            if spec.choices:
                rng = ' \\| '.join(spec.choices)
            elif spec.lo is not None or spec.hi is not None:
                lo = '' if spec.lo is None else f'{spec.lo:g}'
                hi = '' if spec.hi is None else f'{spec.hi:g}'
                rng = f'{"(" if spec.lo_open else "["}{lo}, {hi}]'
            else:
                rng = ''
            rt = 'read-only' if spec.read_only or node not in (*RUNTIME_NODES, C.NODE_BENCH_IO) else 'yes'
            rows.append(f'| {node} | `{name}` | {default!r} | {spec.units} | {rng} | {rt} | {spec.description} |')
    return '\n'.join(rows)


def _member_comments() -> dict[str, str]:
    """The ``#:`` comment above each member of ExitCode, joined into one line, by member name."""
    import inspect

    source = inspect.getsource(exit_codes.ExitCode)
    comments: dict[str, str] = {}
    pending: list[str] = []
    for line in source.splitlines():
        s = line.strip()
        if s.startswith('#:'):
            pending.append(s[2:].strip())
            continue
        m = re.match(r'([A-Z_]+)\s*=', s)
        if m:
            comments[m.group(1)] = ' '.join(pending)
        pending = []
    return comments


def exit_code_table() -> str:
    """Every exit code of the nodes, the run script, the recorder and the bag player."""
    comments = _member_comments()
    rows = ['| code | name | meaning | the launcher says of a node that ends with it |', '| --- | --- | --- | --- |']
    for member in exit_codes.ExitCode:
        verb = '' if member == exit_codes.ExitCode.OK else exit_codes.describe(int(member))
        rows.append(f'| {int(member)} | `{member.name}` | {comments.get(member.name, "")} | {verb} |')
    for signal, name in ((9, 'SIGKILL'), (15, 'SIGTERM')):
        meaning = f'killed by {name}: the code a process killed by that signal reports'
        rows.append(f'| -{signal} | ({name}) | {meaning} | {exit_codes.describe(-signal)} |')
    return '\n'.join(rows)


#: Block name -> generator, in the order they appear in docs/interface.md.
BLOCKS: dict[str, Callable[[], str]] = {
    'topics': C.topic_table_markdown,
    'parameters': parameter_table,
    'exit-codes': exit_code_table,
}


def _pattern(name: str) -> re.Pattern[str]:
    n = re.escape(name)
    return re.compile(rf'(<!-- BEGIN GENERATED: {n} [^>]*-->\n)(.*?)(<!-- END GENERATED: {n} -->)', re.S)


def rewrite(text: str) -> str:
    """``text`` with every generated block replaced by what the code generates now.

    A block missing from ``text`` raises ValueError naming it (the markers are part of the page).
    """
    for name, gen in BLOCKS.items():
        pat = _pattern(name)
        if not pat.search(text):
            where = INTERFACE.relative_to(ROOT)
            msg = f'{where}: no "<!-- BEGIN GENERATED: {name} ... -->" / "<!-- END GENERATED: {name} -->" block'
            raise ValueError(msg)
        body = gen()
        text = pat.sub(lambda m, body=body: m.group(1) + body + '\n' + m.group(3), text)
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description='Print or rewrite the generated tables of docs/interface.md.')
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument('--write', action='store_true', help='rewrite the generated blocks of docs/interface.md in place')
    mode.add_argument('--check', action='store_true', help='exit 1 when docs/interface.md differs from what --write writes')
    args = ap.parse_args(argv)
    if not (args.write or args.check):
        for name, gen in BLOCKS.items():
            print(f'### {name}\n\n{gen()}\n')
        return 0
    try:
        old = INTERFACE.read_text()
        new = rewrite(old)
    except (OSError, ValueError) as exc:
        print(f'gen_tables: {exc}', file=sys.stderr)
        return 2
    if args.check:
        if new != old:
            print(f'gen_tables: {INTERFACE.relative_to(ROOT)} is stale: run scripts/gen_tables.py --write', file=sys.stderr)
            return 1
        return 0
    if new != old:
        INTERFACE.write_text(new)
        print(f'gen_tables: rewrote {INTERFACE.relative_to(ROOT)}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
