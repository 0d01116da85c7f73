"""Print the README's topic and parameter tables (generated from the code, so they cannot drift)."""

from __future__ import annotations

import sys

from rrsa_hil.config.run import NODE_PARAMS, RUNTIME_NODES
from rrsa_msgs_py import contract as C


def parameter_table() -> str:
    rows = [
        '| node | parameter | default | units | range / choices | runtime | description |',
        '| --- | --- | --- | --- | --- | --- | --- |',
    ]
    for node, cls in NODE_PARAMS.items():
        for name, (default, spec) in cls.specs().items():
            if spec.choices:
                rng = ' \\| '.join(spec.choices)
            elif spec.lo is not None or spec.hi is not None:
                lo = '' if spec.lo is None else f'{spec.lo:g}'
                hi = '' if spec.hi is None else f'{spec.hi:g}'
                rng = f'{"(" if spec.lo_open else "["}{lo}, {hi}]'
            else:
                rng = ''
            rt = 'read-only' if spec.read_only or node not in RUNTIME_NODES else 'yes'
            rows.append(f'| {node} | `{name}` | {default!r} | {spec.units} | {rng} | {rt} | {spec.description} |')
    return '\n'.join(rows)


def main() -> int:
    print('### Topics\n')
    print(C.topic_table_markdown())
    print('\n### Parameters\n')
    print(parameter_table())
    return 0


if __name__ == '__main__':
    sys.exit(main())
