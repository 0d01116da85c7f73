"""What the manual says of the code stays what the code does: each class of drift found once has a
check here that fails if it comes back (the generated tables have theirs in test_readme.py)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from rrsa_hil.config.run import NODE_PARAMS, RUN_KEYS, SHARED
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import ExitCode
from rrsa_qcm.road import RoadParams

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / 'README.md', *sorted((ROOT / 'docs').rglob('*.md'))]
NODES = set(C.NODE_PACKAGES)
#: Every ``node.parameter`` a run takes (``--set``, ``--params``, a scenario's ``parameters:``).
SETTABLE = {f'{node}.{name}' for node, cls in NODE_PARAMS.items() for name in cls.specs()}
#: Copies of a fact with one home elsewhere: they exist, a run fills them from the home.
COPIES = {copy for fact in SHARED for copy in fact.copies}


def _prose(page: Path) -> list[tuple[int, str]]:
    """(line number, line) of a page outside fenced code blocks."""
    out, fenced = [], False
    for n, line in enumerate(page.read_text().splitlines(), 1):
        if re.match(r'^\s*(```|~~~)', line):
            fenced = not fenced
            continue
        if not fenced:
            out.append((n, line))
    return out


def _declared(rel: str) -> set[str]:
    """The names a node module declares with ``declare_parameter('name', ...)``."""
    tree = ast.parse((ROOT / 'src' / rel).read_text())
    return {
        n.args[0].value
        for n in ast.walk(tree)
        if isinstance(n, ast.Call)
        and isinstance(n.func, ast.Attribute)
        and n.func.attr == 'declare_parameter'
        and n.args
        and isinstance(n.args[0], ast.Constant)
    }


def _infrastructure() -> set[str]:
    """``node.parameter`` names the nodes declare besides their model sections."""
    base = _declared('rrsa_msgs_py/rrsa_msgs_py/lockstep/node.py')
    loop = NODES - {C.NODE_RECORDER}
    names = {f'{n}.{p}' for n in loop for p in base}
    for node, rel in (
        (C.NODE_ROAD_PROFILE, 'rrsa_qcm/rrsa_qcm/road_profile_node.py'),
        (C.NODE_QUARTER_CAR, 'rrsa_qcm/rrsa_qcm/quarter_car_node.py'),
        (C.NODE_RECORDER, 'rrsa_hil/rrsa_hil/nodes/recorder.py'),
    ):
        names |= {f'{node}.{p}' for p in _declared(rel)}
    return names


KNOWN = SETTABLE | COPIES | _infrastructure()


def test_every_node_parameter_the_manual_names_exists() -> None:
    """A backticked ``node.parameter`` (``bench_plant.damping``) names a parameter the node has."""
    bad = []
    for page in PAGES:
        for n, line in _prose(page):
            for node, name in re.findall(r'`(?:--set )?([a-z_]+)\.([a-z_0-9]+)(?:=[^`]*)?`', line):
                if node in NODES and f'{node}.{name}' not in KNOWN:
                    bad.append(f'{page.relative_to(ROOT)}:{n}: {node}.{name}')
    assert not bad, 'no such parameter: ' + '; '.join(bad)


def test_every_set_option_the_manual_shows_is_one_a_run_accepts() -> None:
    """``--set node.parameter=value`` in a command or in prose names a settable parameter (not a copy)."""
    bad = []
    for page in PAGES:
        for n, line in enumerate(page.read_text().splitlines(), 1):
            for target in re.findall(r'--set[ =]([a-z_]+(?:\.[a-z_0-9]+)?)=', line):
                if 'refused' in line:
                    continue  # the manual showing what a run refuses
                if target == 'node.parameter':
                    continue  # the placeholder of the form itself
                if target not in SETTABLE - COPIES and target not in RUN_KEYS:
                    bad.append(f'{page.relative_to(ROOT)}:{n}: --set {target}=')
    assert not bad, 'refused by a run: ' + '; '.join(bad)


def test_the_model_tables_give_the_codes_defaults() -> None:
    """Rows ``| what | `node.param` | unit | default |`` of modelling.md carry the code's default."""
    bad = []
    for n, line in _prose(ROOT / 'docs' / 'modelling.md'):
        cells = [c.strip() for c in line.strip().strip('|').split('|')]
        if len(cells) < 4 or not re.fullmatch(r'`[a-z_]+\.[a-z_0-9]+`', cells[1]):
            continue
        node, name = cells[1].strip('`').split('.')
        if node not in NODE_PARAMS or name not in NODE_PARAMS[node].specs():
            continue
        number = re.match(r'[-+]?\d[\d.]*(?:e[-+]?\d+)?', cells[3].replace(' ', ''))
        if number is None:
            continue
        default = NODE_PARAMS[node].specs()[name][0]
        numeric = isinstance(default, (int, float)) and not isinstance(default, bool)
        if numeric and float(number.group(0)) != pytest.approx(float(default), rel=1e-12):
            bad.append(f'modelling.md:{n}: {node}.{name} = {number.group(0)}, the code says {default!r}')
    assert not bad, '; '.join(bad)


def test_the_trip_exit_code_names_every_interlock_cause_and_no_other() -> None:
    tree = ast.parse((ROOT / 'src/rrsa_bench_sim/rrsa_bench_sim/interlock.py').read_text())
    # The compiled interlock step returns a cause's index in CAUSES (0: no trip); trip_of words each one.
    table = next(
        n.value
        for n in ast.walk(tree)
        if isinstance(n, ast.Assign) and any(isinstance(t, ast.Name) and t.id == 'CAUSES' for t in n.targets)
    )
    causes = set(ast.literal_eval(table)) - {''}
    worded = {
        c.value
        for n in ast.walk(tree)
        if isinstance(n, ast.Compare) and isinstance(n.left, ast.Name) and n.left.id == 'cause'
        for c in n.comparators
        if isinstance(c, ast.Constant)
    }
    assert worded < causes and len(causes - worded) == 1, (worded, causes)  # the last one is trip_of's else
    assert causes == {'saturation', 'load_cell', 'tracking', 'non_finite'}
    src = (ROOT / 'src/rrsa_msgs_py/rrsa_msgs_py/exit_codes.py').read_text()
    comment = re.search(r'#: (.*)\n\s*TRIPPED = ', src)
    assert comment is not None
    words = {'saturation': 'saturation', 'load_cell': 'load-cell', 'tracking': 'tracking', 'non_finite': 'non-finite'}
    assert all(w in comment.group(1) for w in words.values()), comment.group(1)
    assert 'travel' not in comment.group(1)
    assert int(ExitCode.TRIPPED) == 4


def test_no_page_says_clock_goes_out_every_step() -> None:
    """/clock goes out at ``road_profile.clock_rate`` (default 100 Hz), not once per step."""
    assert RoadParams().clock_rate < C.STEP_HZ
    bad = []
    for page in PAGES:
        for n, line in _prose(page):
            if '/clock' in line and re.search(r'(once|one|published|goes out) (per|every|each) step', line):
                bad.append(f'{page.relative_to(ROOT)}:{n}')
    assert not bad, '/clock said to go out per step: ' + '; '.join(bad)


def _bench_keys() -> set[str]:
    text = (ROOT / 'scripts' / 'bench.py').read_text()
    return set(re.findall(r"'([a-z][a-z0-9_]*_(?:factor|seconds|fraction|overhead|us|ratio))'", text))


def test_measured_figures_live_on_the_performance_page_only() -> None:
    """A bench figure with a number next to it appears only in performance.md (one home for figures)."""
    keys = _bench_keys()
    assert 'hil_realtime_factor' in keys
    bad = []
    for page in PAGES:
        if page.name == 'performance.md':
            continue
        for n, line in _prose(page):
            for key in keys:
                if re.search(rf'`{key}`[^.;]{{0,40}}?\b\d+\.\d+', line):
                    bad.append(f'{page.relative_to(ROOT)}:{n}: {key}')
    assert not bad, 'figures outside performance.md: ' + '; '.join(bad)


def test_a_figure_that_misses_its_target_says_so() -> None:
    """Rows ``| `figure` | value | >= or <= target |`` of performance.md mark a missed target."""
    bad = []
    for n, line in _prose(ROOT / 'docs' / 'performance.md'):
        cells = [c.strip() for c in line.strip().strip('|').split('|')]
        if len(cells) < 3:
            continue
        target = re.match(r'(>=|<=)\s*([\d.]+)', cells[-1])
        value = re.search(r'(?<![\w.])(\d+(?:\.\d+)?)', cells[-2].replace('**', ''))
        if target is None or value is None:
            continue
        op, goal, got = target.group(1), float(target.group(2)), float(value.group(1))
        missed = got < goal if op == '>=' else got > goal
        if missed and not re.search(r'not (reached|met|shown)', line):
            bad.append(f'performance.md:{n}: {cells[0]} {got:g} against {op} {goal:g}')
    assert not bad, 'a missed target without "not reached": ' + '; '.join(bad)


def test_the_layer_diagram_names_every_module_of_rrsa_hil() -> None:
    """architecture.md's diagram of rrsa_hil lists each subpackage's modules; a new module must join it."""
    text = (ROOT / 'docs' / 'architecture.md').read_text()
    m = re.search(r'```text\n  cli/ .*?```', text, flags=re.S)
    assert m is not None, 'no layer diagram in architecture.md'
    words = set(re.findall(r'[a-z_]+', m.group(0)))
    pkg = ROOT / 'src' / 'rrsa_hil' / 'rrsa_hil'
    missing = []
    for f in sorted(pkg.rglob('*.py')):
        if f.name == '__init__.py':
            continue
        rel = f.relative_to(pkg)
        if rel.parts[0] not in words and len(rel.parts) > 1:
            missing.append(f'{rel} (its package)')
        elif f.stem not in words:
            missing.append(str(rel))
    assert not missing, 'modules missing from the layer diagram: ' + ', '.join(missing)
