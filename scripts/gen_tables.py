"""The interface tables of docs/interface.md, generated from the code so that they cannot drift.

    .venv/bin/python scripts/gen_tables.py            # print the topic, parameter and exit-code tables
    .venv/bin/python scripts/gen_tables.py --write    # rewrite their blocks in docs/interface.md in place
    .venv/bin/python scripts/gen_tables.py --check    # exit 1 when docs/interface.md is stale

Each table sits in docs/interface.md between ``<!-- BEGIN GENERATED: NAME -->`` and
``<!-- END GENERATED: NAME -->``; --write replaces what is between the markers and nothing else.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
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
    rows = [
        '| code | name | meaning | the launcher says of a node that ends with it | the run script then exits with |',
        '| --- | --- | --- | --- | --- |',
    ]
    for member in exit_codes.ExitCode:
        ok = member == exit_codes.ExitCode.OK
        verb = '' if ok else exit_codes.describe(int(member))
        then = '0' if ok else str(exit_codes.run_script_code(int(member)))
        if member == exit_codes.ExitCode.INTERRUPTED:
            then = '1 (130 when the run script itself was interrupted)'
        rows.append(f'| {int(member)} | `{member.name}` | {comments.get(member.name, "")} | {verb} | {then} |')
    for signal, name in ((9, 'SIGKILL'), (15, 'SIGTERM')):
        meaning = f'killed by {name}: the code a process killed by that signal reports'
        rows.append(
            f'| -{signal} | ({name}) | {meaning} | {exit_codes.describe(-signal)} | {exit_codes.run_script_code(-signal)} |'
        )
    return '\n'.join(rows)


#: Node modules (path under src/) -> the node's name, for :func:`node_parameter_table`; the base class first.
NODE_MODULES: tuple[tuple[str, str], ...] = (
    ('rrsa_msgs_py/rrsa_msgs_py/lockstep/node.py', 'every loop node'),
    ('rrsa_qcm/rrsa_qcm/road_profile_node.py', 'road_profile'),
    ('rrsa_qcm/rrsa_qcm/quarter_car_node.py', 'quarter_car'),
    ('rrsa_hil/rrsa_hil/nodes/recorder.py', 'recorder'),
    ('rrsa_hil/rrsa_hil/nodes/bag_player.py', 'bag_player'),
    ('rrsa_hil/rrsa_hil/nodes/live_view.py', 'live_view'),
)


def _literal(node: ast.AST | None, names: dict[str, object] | None = None) -> str:
    """A default as the code gives it: a literal, a module constant's value, or the expression."""
    if node is None:
        return ''
    if isinstance(node, ast.Name) and names and node.id in names:
        return repr(names[node.id])
    try:
        value = ast.literal_eval(node)
    except ValueError:
        return ast.unparse(node)
    return repr(value)


def _text(node: ast.expr) -> str:
    """A description string; an f-string is evaluated with the contract (``C``) in scope."""
    if isinstance(node, ast.Constant):
        return str(node.value)
    try:
        return str(eval(compile(ast.Expression(node), '<description>', 'eval'), {'C': C}))  # noqa: S307 - our own source
    except Exception:  # noqa: BLE001 - an expression we cannot evaluate is shown as written
        return ast.unparse(node)


def _description(call: ast.Call, assigned: dict[str, str]) -> str:
    """The description a declare_parameter call gives: a literal ParameterDescriptor(description=...),
    a helper's first string argument, or a descriptor variable whose .description was assigned."""
    for arg in call.args[2:3] + [k.value for k in call.keywords if k.arg == 'descriptor']:
        if isinstance(arg, ast.Call):
            for kw in arg.keywords:
                if kw.arg == 'description' and isinstance(kw.value, ast.Constant):
                    return str(kw.value.value)
            if arg.args and isinstance(arg.args[0], ast.Constant) and isinstance(arg.args[0].value, str):
                return arg.args[0].value
            if arg.args and isinstance(arg.args[0], ast.JoinedStr | ast.BinOp):
                return ast.unparse(arg.args[0])
        if isinstance(arg, ast.Name):
            return assigned.get(arg.id, '')
    return ''


def node_parameters(path: Path) -> list[tuple[str, str, str]]:
    """(name, default, description) of every ``declare_parameter('name', default, ...)`` in a module."""
    tree = ast.parse(path.read_text())
    assigned: dict[str, str] = {}
    for n in ast.walk(tree):
        if isinstance(n, ast.Assign) and len(n.targets) == 1:
            t = n.targets[0]
            if isinstance(t, ast.Attribute) and t.attr == 'description' and isinstance(t.value, ast.Name):
                assigned[t.value.id] = _text(n.value)
            elif isinstance(t, ast.Name) and isinstance(n.value, ast.Call):
                for kw in n.value.keywords:
                    if kw.arg == 'description' and isinstance(kw.value, ast.Constant):
                        assigned[t.id] = str(kw.value.value)
    names: dict[str, object] = {}
    for n in tree.body if isinstance(tree, ast.Module) else []:
        if isinstance(n, ast.Assign) and len(n.targets) == 1 and isinstance(n.targets[0], ast.Name):
            with contextlib.suppress(ValueError):
                names[n.targets[0].id] = ast.literal_eval(n.value)
    out = []
    for n in ast.walk(tree):
        if not (isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) and n.func.attr == 'declare_parameter'):
            continue
        if not (n.args and isinstance(n.args[0], ast.Constant) and isinstance(n.args[0].value, str)):
            continue
        default = _literal(n.args[1], names) if len(n.args) > 1 else ''
        out.append((n.args[0].value, default, _description(n, assigned)))
    return sorted(out, key=lambda r: (n_lineno(tree, r[0]),))


def n_lineno(tree: ast.AST, name: str) -> int:
    for n in ast.walk(tree):
        if isinstance(n, ast.Call) and n.args and isinstance(n.args[0], ast.Constant) and n.args[0].value == name:
            return n.lineno
    return 0


def node_parameter_table() -> str:
    """The parameters the nodes declare besides the model sections: set by the run script from its
    options (``--duration``, ``--mode``, ``--rate``, ...), by a scenario's top level, or by hand with
    ``ros2 run ... --ros-args -p``; never with ``--set`` (which takes the model parameters above)."""
    rows = ['| node | parameter | default | description |', '| --- | --- | --- | --- |']
    for rel, node in NODE_MODULES:
        for name, default, desc in node_parameters(ROOT / 'src' / rel):
            text = ' '.join(desc.split()).replace('|', '\\|') or '(no description)'
            rows.append(f'| {node} | `{name}` | {default.replace("|", "/")} | {text} |')
    return '\n'.join(rows)


def metrics_table() -> str:
    """Every key of the metrics JSON, in its order: unit, the modes it applies to, what it is."""
    from rrsa_hil.sim.metrics import METRICS  # lazy: numpy, only when the tables are written

    rows = ['| key | unit | modes | meaning |', '| --- | --- | --- | --- |']
    for m in METRICS:
        meaning = ' '.join(m.meaning.split()).replace('|', '\\|')
        rows.append(f'| `{m.key}` | {m.unit} | {", ".join(m.modes)} | {meaning} |')
    return '\n'.join(rows)


#: Block name -> generator, in the order they appear in docs/interface.md.
BLOCKS: dict[str, Callable[[], str]] = {
    'topics': C.topic_table_markdown,
    'parameters': parameter_table,
    'node-parameters': node_parameter_table,
    'exit-codes': exit_code_table,
    'metrics': metrics_table,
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
