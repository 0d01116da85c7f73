"""Property-based fuzzing (hypothesis) of what a user hands in: parameter files, scenario files, road files,
and every command line (``rrsa``'s commands and the run script's).

Each generated input goes through the real entry points in-process, at their parse and validate stage only
(``rrsa_hil.cli.main.main(argv, check_only=True)``, ``rrsa_hil.graph.cli.main(argv, check_only=True)``:
the options parsed, the files loaded, every value checked, nothing run or started). The property: the
outcome is exit 0 with nothing on stderr, or exit 2 with exactly one line on stderr; never a traceback,
never more than :data:`MAX_STDERR_BYTES` of output, never longer than :data:`MAX_SECONDS` (a bound that
only a hang or a blow-up reaches: a refusal takes milliseconds).

Seeded (:data:`SEED`, printed by each test; no example database), so a run is repeatable: the examples are
the same on every run, and a failure names its input. :data:`EXAMPLES` inputs in all (at least 500).
"""

from __future__ import annotations

import contextlib
import io
import os
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, event, given, seed, settings
from hypothesis import strategies as st

from rrsa_hil.cli import main as rrsa_cli
from rrsa_hil.config.run import NODE_PARAMS, RUN_KEYS
from rrsa_hil.config.scenario import TOP_KEYS
from rrsa_hil.graph import cli as graph_cli
from rrsa_msgs_py.textfiles import MAX_YAML_BYTES

#: The fuzz seed (hypothesis ``@seed``): change it to explore other inputs; printed by every test.
SEED = 25_2026
#: Output of one input at most: under 1 KB of stderr, whatever the input.
MAX_STDERR_BYTES = 1024
#: Seconds one input may take at most: a hang or an exponential blow-up, not a slow machine, passes it.
MAX_SECONDS = 10.0
#: Generated inputs per test (their sum is the whole fuzz: at least 500).
EXAMPLES = {'params': 130, 'scenario': 90, 'road': 110, 'rrsa': 110, 'run_graph': 80}
SCENARIO = 'iso_b_70'


def fuzz(name: str) -> settings:
    """The settings of the test ``name`` of :data:`EXAMPLES`: its number of inputs, no example database
    (the seed alone decides the inputs), no per-example deadline (the bound is checked here)."""
    return settings(
        max_examples=EXAMPLES[name],
        database=None,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
    )


#: The seed in every fuzz test's id (``pytest -v`` prints it: ``...[seed=252026]``) and on its stdout.
SEEDED = pytest.mark.parametrize('fuzz_seed', [SEED], ids=[f'seed={SEED}'])

NODES = sorted(NODE_PARAMS)
PARAMS = sorted({name for cls in NODE_PARAMS.values() for name in cls.specs()})

# --- the run ----------------------------------------------------------------------------------------


@pytest.fixture(scope='module')
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The folder the inputs are written to and the commands run in (a relative --json lands here)."""
    path = tmp_path_factory.mktemp('fuzz')
    before = Path.cwd()
    os.chdir(path)
    try:
        yield path
    finally:
        os.chdir(before)


def outcome(call: Callable[[], int]) -> tuple[int, str, float]:
    """(exit code, stderr, seconds) of one in-process call (its SystemExit counted as its exit code)."""
    err, out = io.StringIO(), io.StringIO()
    t0 = time.monotonic()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = call()
        except SystemExit as exc:  # argparse: --help (0) or its usage error (2)
            code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    return int(code), err.getvalue(), time.monotonic() - t0


def assert_one_line_or_nothing(argv: Sequence[str], code: int, err: str, seconds: float) -> None:
    """The property of every input: exit 0 and a silent stderr, or exit 2 and one line; bounded."""
    shown = f'argv {[a[:80] for a in argv]!r}: exit {code}, stderr {err[:300]!r}'
    assert 'Traceback' not in err, shown
    assert len(err.encode()) < MAX_STDERR_BYTES, shown
    assert seconds < MAX_SECONDS, (seconds, shown)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    event(f'exit {code}')  # --hypothesis-show-statistics: how many inputs were accepted, how many refused
    assert code in (0, 2), shown
    assert len(lines) == (0 if code == 0 else 1), shown


def rrsa(argv: Sequence[str]) -> None:
    assert_one_line_or_nothing(argv, *outcome(lambda: rrsa_cli.main(list(argv), check_only=True)))


def run_graph(argv: Sequence[str]) -> None:
    assert_one_line_or_nothing(argv, *outcome(lambda: graph_cli.main(list(argv), check_only=True)))


def write(workdir: Path, name: str, data: str | bytes) -> str:
    p = workdir / name
    p.write_bytes(data if isinstance(data, bytes) else data.encode('utf-8', 'surrogatepass'))
    return str(p)


# --- strategies: YAML ---------------------------------------------------------------------------------

#: Pieces of YAML syntax (and of this project's files) that raw text is built from.
YAML_PIECES = [
    '&a ', '*a', '&b ', '*b', '[', ']', '{', '}', ': ', '- ', '\n', '  ', '? ', ', ', '|\n', '>\n', '"', "'", '#',
    '%YAML 1.1\n', '---\n', '...\n', '<<: ', '!!str ', '!!binary ', '!!python/object/apply:os.system ', '!!set ',
    '!!omap ', '!foo ', '\t', '\ufeff', '\x85', '\u2028', 'é', '\x00', '\x07',
    *NODES, *PARAMS, 'ros__parameters', 'parameters', *TOP_KEYS,
    '1e999', '-.inf', '.nan', 'nan', '0x1F', '0o17', '1_000', '1:20:30', '2026-12-22', 'true', 'null', '~', '-0',
    'x' * 5000, '9' * 5000,
]  # fmt: skip

raw_yaml = st.lists(st.sampled_from(YAML_PIECES) | st.text(max_size=12), max_size=50).map(''.join)

scalars = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats()
    | st.text(max_size=20)
    | st.sampled_from(['iso', 'file', 'B', 'hil', 'vehicle', 'jeep', 'x' * 5000, 3600.0, 1e300, -1])
)
values = st.recursive(
    scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4), max_leaves=20
)
param_maps = st.dictionaries(st.sampled_from(PARAMS) | st.text(max_size=8), values, max_size=5)
node_bodies = param_maps | st.fixed_dictionaries({'ros__parameters': param_maps}) | values
params_docs = st.dictionaries(st.sampled_from(NODES) | st.text(max_size=8), node_bodies, max_size=4)


@st.composite
def valid_params(draw: st.DrawFn) -> dict[str, object]:
    """A parameter file a user would write: nodes' own parameters at their defaults, in either form, and
    now and then one value replaced by anything (most such files are accepted)."""
    doc: dict[str, object] = {}
    for node in draw(st.lists(st.sampled_from(NODES), max_size=3, unique=True)):
        specs = NODE_PARAMS[node].specs()
        # Not the copies of a shared fact (the home's value wins) nor a file that is not there.
        names = [n for n in specs if n not in ('tau_qc', 'rrsa_kt', 'gearbox_ratio', 'file', 'design_model')]
        fields: dict[str, object] = {n: specs[n][0] for n in draw(st.lists(st.sampled_from(names), max_size=4, unique=True))}
        if fields and draw(st.integers(0, 3)) == 0:
            fields[draw(st.sampled_from(sorted(fields)))] = draw(values)
        doc[node] = {'ros__parameters': fields} if draw(st.booleans()) else fields
    return doc


def bomb(width: int, depth: int, inside: str) -> str:
    """A YAML alias bomb: ``depth`` levels of ``width`` aliases to the level below, nested at ``inside``."""
    lines = [f'  {inside}:' if inside else '', f'    l0: &l0 [{", ".join(["lol"] * width)}]']
    lines += [f'    l{i}: &l{i} [{", ".join([f"*l{i - 1}"] * width)}]' for i in range(1, depth + 1)]
    return 'bench_plant:\n' + '\n'.join(ln for ln in lines if ln) + '\n'


bombs = st.builds(bomb, st.integers(1, 12), st.integers(1, 12), st.sampled_from(['damping', 'ros__parameters', '']))


def near_limit(kind: str, over: bool) -> str:
    """A document of ``kind`` just below (or just above) the size limit of a YAML file."""
    size = MAX_YAML_BYTES + (16 if over else -64)
    if kind == 'scalar':
        return 'bench_plant:\n  damping: ' + 'x' * (size - 24) + '\n'
    if kind == 'list':
        return 'bench_plant:\n  damping: [' + '1, ' * ((size - 24) // 3) + ']\n'
    if kind == 'keys':
        return ''.join(f'k{i:06d}: 1\n' for i in range(size // 11))
    if kind == 'nested':
        return '[' * (size // 2) + ']' * (size // 2)
    return '#' * size


big = st.builds(near_limit, st.sampled_from(['scalar', 'list', 'keys', 'nested', 'comment']), st.booleans())

params_text = (
    raw_yaml
    | valid_params().map(lambda d: yaml.safe_dump(d, allow_unicode=True))
    | params_docs.map(lambda d: yaml.safe_dump(d, allow_unicode=True))
    | bombs
    | big
    | st.binary(max_size=64).map(lambda b: b.decode('latin-1'))
)

scenario_docs = st.dictionaries(
    st.sampled_from([*TOP_KEYS, *RUN_KEYS]) | st.text(max_size=8),
    values | st.dictionaries(st.sampled_from(NODES) | st.text(max_size=6), param_maps | values, max_size=3),
    max_size=6,
)
valid_scenarios = st.fixed_dictionaries(
    {'duration': st.floats(0.01, 10.0), 'parameters': valid_params()},
    optional={'name': st.text(max_size=10), 'mode': st.sampled_from(['hil', 'vehicle']), 'seed': st.integers(0, 99)},
)
scenario_text = (
    raw_yaml
    | scenario_docs.map(lambda d: yaml.safe_dump(d, allow_unicode=True))
    | valid_scenarios.map(lambda d: yaml.safe_dump(d, allow_unicode=True))
    | bombs
)


@fuzz('params')
@seed(SEED)
@SEEDED
@given(text=params_text)
def test_any_parameter_file_is_accepted_or_refused_in_one_line(fuzz_seed: int, workdir: Path, text: str) -> None:
    print(f'fuzz seed {fuzz_seed}')
    path = write(workdir, 'params.yaml', text)
    rrsa(['simulate', '--scenario', SCENARIO, '--duration', '0.01', '--quiet', '--params', path])


@fuzz('scenario')
@seed(SEED)
@SEEDED
@given(text=scenario_text)
def test_any_scenario_file_is_accepted_or_refused_in_one_line(fuzz_seed: int, workdir: Path, text: str) -> None:
    print(f'fuzz seed {fuzz_seed}')
    path = write(workdir, 'scenario.yaml', text)
    rrsa(['simulate', '--scenario', path, '--quiet'])


# --- strategies: road files ---------------------------------------------------------------------------

numbers = (
    st.floats().map(repr)
    | st.integers(-(10**6), 10**6).map(str)
    | st.sampled_from(['nan', 'inf', '-inf', 'NaN', '', ' ', 'abc', '1e999', '0x10', ' 1 ', '"1"', '1,2', '9' * 400])
)
increasing = st.lists(st.floats(1e-4, 2.0), min_size=1, max_size=30).map(
    lambda steps: [sum(steps[:i]) for i in range(len(steps) + 1)]
)


@st.composite
def road_text(draw: st.DrawFn) -> str:
    header = draw(st.sampled_from(['time_s,z_m', 'z_m,time_s', 'time_s,z_m,note', 't,z', '', '# measured\ntime_s,z_m']))
    if draw(st.booleans()):  # a plausible road: increasing times, finite heights, now and then one bad cell
        times = draw(increasing)
        rows = [[f'{t!r}', draw(st.floats(-0.3, 0.3).map(repr))] for t in times]
        if rows and draw(st.booleans()):
            rows[draw(st.integers(0, len(rows) - 1))][draw(st.integers(0, 1))] = draw(numbers)
    else:
        rows = draw(st.lists(st.lists(numbers, min_size=0, max_size=3), max_size=20))
    if header.startswith('z_m'):
        rows = [r[::-1] for r in rows]
    sep = draw(st.sampled_from(['\n', '\r\n', '\n\n']))
    tail = draw(st.sampled_from(['', '\n', '', '\n', '', '\x00', '\xff']))
    return header + sep + sep.join(','.join(r) for r in rows) + tail


@fuzz('road')
@seed(SEED)
@SEEDED
@given(text=road_text(), duration=st.sampled_from(['0.01', '0.5', '1', '2', '10']), runner=st.booleans())
def test_any_road_file_is_accepted_or_refused_in_one_line(
    fuzz_seed: int, workdir: Path, text: str, duration: str, runner: bool
) -> None:
    print(f'fuzz seed {fuzz_seed}')
    path = write(workdir, 'road.csv', text)
    road = ['--duration', duration, '--set', 'road_profile.kind=file', '--set', f'road_profile.file={path}']
    if runner:
        run_graph([SCENARIO, *road])
    else:
        rrsa(['simulate', '--scenario', SCENARIO, '--quiet', *road])


# --- strategies: command lines ------------------------------------------------------------------------


def option_strings(parser: object) -> list[str]:
    """Every option string of an argparse parser and of its subparsers."""
    out: list[str] = []
    for action in getattr(parser, '_actions', []):
        out += list(action.option_strings)
        for sub in (getattr(action, 'choices', None) or {}).values() if isinstance(action.choices, dict) else ():
            out += option_strings(sub)
    return sorted(set(out))


def _rrsa_options() -> dict[str, list[str]]:
    from rrsa_hil.cli import param  # lazy: the param tool's parser, without a ROS participant

    out = {name: option_strings(rrsa_cli.build_parser(name)) for name in rrsa_cli.COMMANDS}
    out['param'] = option_strings(param.build_parser())
    return out


RRSA_OPTIONS = _rrsa_options()
#: The run script's options; --peers resolves its hosts by DNS (traffic off this machine): given fixed values only.
GRAPH_OPTIONS = [o for o in option_strings(graph_cli._parser()) if o != '--peers']

#: Values an option is given: words of the commands, numbers at and beyond their ranges, paths.
WORDS = [
    SCENARIO, 'sine_1hz_10mm', 'nope', '-1', '0', '1', '0.01', 'nan', 'inf', '1e400', '-0', '70000',
    'bench_plant.damping=1500', 'bench_plant.damping=abc', 'road_profile.kind=file', '=', 'a=', '=b', 'x' * 3000,
    '', '-', '--', 'bode', 'all', 'repair', 'get', 'set', 'list', 'dump', 'describe', '/bench_plant', 'bench_plant',
    '/bad~name', 'damping', 'loop', 'mcap', 'sqlite3', 'zstd', 'none', 'hil', 'vehicle', 'localhost', 'subnet',
    'recorder', 'bench_plant,recorder', 'params.yaml', 'scenario.yaml', 'road.csv', 'no_such.yaml', '.', 'out',
    'tcp://127.0.0.1:1', 'é', '\u2028',
]  # fmt: skip
#: Free text of an argument: no '/' (a relative path only: a check may create, then remove, a --json file).
free_text = st.text(st.characters(blacklist_characters='/\x00', blacklist_categories=['Cs']), max_size=16)
tokens = st.sampled_from(WORDS) | free_text


@st.composite
def rrsa_argv(draw: st.DrawFn) -> list[str]:
    command = draw(st.sampled_from([*rrsa_cli.COMMANDS, 'nope', '', '-h', '--version']))
    opts = RRSA_OPTIONS.get(command, [])
    args = [command]
    for _ in range(draw(st.integers(0, 8))):
        args.append(draw(st.sampled_from(opts) | tokens) if opts else draw(tokens))
    return args


@st.composite
def graph_argv(draw: st.DrawFn) -> list[str]:
    args = [draw(st.sampled_from([SCENARIO, 'nope', '-h', 'scenario.yaml', '--duration']))]
    for _ in range(draw(st.integers(0, 8))):
        args.append(draw(st.sampled_from(GRAPH_OPTIONS) | tokens | st.just('--peers=127.0.0.1')))
    return args


@fuzz('rrsa')
@seed(SEED)
@SEEDED
@given(argv=rrsa_argv())
def test_any_rrsa_command_line_is_accepted_or_refused_in_one_line(fuzz_seed: int, workdir: Path, argv: list[str]) -> None:
    print(f'fuzz seed {fuzz_seed}')
    rrsa(argv)


@fuzz('run_graph')
@seed(SEED)
@SEEDED
@given(argv=graph_argv())
def test_any_run_script_command_line_is_accepted_or_refused_in_one_line(fuzz_seed: int, workdir: Path, argv: list[str]) -> None:
    print(f'fuzz seed {fuzz_seed}')
    run_graph(argv)


def test_the_fuzz_tries_at_least_500_inputs() -> None:
    assert sum(EXAMPLES.values()) >= 500
