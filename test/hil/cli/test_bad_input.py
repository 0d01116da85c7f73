"""Bad input never gives a traceback: every ``rrsa`` command and the run script, one table.

Each case is a command line that must be refused before any work starts (no graph run, no fit, no
study): exit code :attr:`ExitCode.USAGE`, nothing on stdout, exactly one non-empty line on stderr,
that line naming the thing at fault (the file, the option, the field), and no ``Traceback``.

The commands are the real ones (``.venv/bin/rrsa``, ``scripts/run_graph.sh``) in subprocesses, all
started at once by a module fixture (each is mostly interpreter and import time); the bags that
``rrsa analyze`` and ``rrsa identify`` are given are tiny synthetic ones written here (40 steps of
zeros on the contract's topics), so no graph runs either. No ROS participant starts: the table needs
neither the ``ros`` nor the ``slow`` mark.
"""

from __future__ import annotations

import os
import socket
import subprocess
from collections.abc import Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

from rrsa_hil.bag.io import BagWriter
from rrsa_hil.config.scenario import load
from rrsa_hil.sim.engine import run
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import ExitCode
from rrsa_msgs_py.timebase import ns_of_step

ROOT = Path(__file__).resolve().parents[3]
RRSA = str(ROOT / '.venv' / 'bin' / 'rrsa')
RUN_GRAPH = str(ROOT / 'scripts' / 'run_graph.sh')
#: Steps of the synthetic bags: enough for an analysis (>= 2), small enough to write in milliseconds.
BAG_STEPS = 40
#: Seconds one case may take (they run concurrently on a loaded machine); none does real work.
CASE_TIMEOUT_S = 120.0


@dataclass(frozen=True)
class Case:
    """One refused command line. ``argv`` and ``names`` may hold ``{placeholders}`` of :func:`inputs`;
    ``names``: substrings the error line must hold (the thing at fault)."""

    id: str
    tool: str  # 'rrsa' or 'run_graph'
    argv: tuple[str, ...]
    names: tuple[str, ...]
    code: int = ExitCode.USAGE


def rrsa(id: str, *argv: str, names: str | tuple[str, ...]) -> Case:
    return Case(id, 'rrsa', argv, (names,) if isinstance(names, str) else names)


def run_graph(id: str, *argv: str, names: str | tuple[str, ...]) -> Case:
    # Every run-script case names an --out of its own unless it is about --out: the refusal must leave it absent.
    out = () if '--out' in argv else ('--out', f'{{tmp}}/out-{id}')
    return Case(id, 'run_graph', (*argv, *out), (names,) if isinstance(names, str) else names)


SIM = ('simulate', '--scenario', 'iso_b_70', '--duration', '0.01', '--quiet')


def road(key: str) -> tuple[str, ...]:
    """The ``--set`` options of a file road: the input ``key`` of :func:`inputs`."""
    return ('--set', 'road_profile.kind=file', '--set', f'road_profile.file={{{key}}}')


#: The table (at least 40 cases, about 1.5 s of CPU each for a command that imports the engine: all of
#: them together well under a minute on two cores).
CASES: list[Case] = [
    # --- rrsa simulate: scenario ---------------------------------------------------------------------
    rrsa('simulate-unknown-scenario', 'simulate', '--scenario', 'no_such_road', names="unknown scenario 'no_such_road'"),
    rrsa('simulate-scenario-not-utf8', 'simulate', '--scenario', '{binary_yaml}', names=('scenario {binary_yaml}', 'UTF-8')),
    rrsa(
        'simulate-scenario-bad-value-named-by-its-path',
        'simulate',
        '--scenario',
        '{named_scenario}',
        names='scenario {named_scenario}: invalid parameter duration',
    ),
    rrsa('simulate-scenario-is-a-folder', 'simulate', '--scenario', '{folder}', names='{folder} is a directory'),
    # --- rrsa simulate: --params ----------------------------------------------------------------------
    rrsa(
        'simulate-params-wrong-typed-value',
        *SIM,
        '--params',
        '{wrong_type}',
        names='parameter file {wrong_type}: invalid parameter bench_plant.damping: expected a number',
    ),
    # --- rrsa simulate: options -----------------------------------------------------------------------
    rrsa('simulate-json-unwritable', *SIM, '--json', '/proc/x.json', names='--json /proc/x.json cannot be written'),
    # --- rrsa stability / spectral --------------------------------------------------------------------
    rrsa('stability-json-unwritable', 'stability', '--json', '/proc/x.json', names='--json /proc/x.json'),
    rrsa('spectral-json-is-a-folder', 'spectral', '--scenario', 'iso_b_70', '--json', '{folder}', names='--json {folder}'),
    # --- rrsa analyze ---------------------------------------------------------------------------------
    rrsa('analyze-plain-folder', 'analyze', '{folder}', names='{folder} is not a rosbag2 bag'),
    rrsa('analyze-json-unwritable', 'analyze', '{hil_bag}', '--json', '/proc/x.json', names='--json /proc/x.json'),
    rrsa('analyze-out-is-a-file', 'analyze', '{hil_bag}', '--out', '{a_file}', names='--out {a_file} is a file'),
    rrsa('analyze-out-unwritable', 'analyze', '{hil_bag}', '--out', '/proc/nope', names='--out /proc/nope cannot be created'),
    # --- rrsa identify --------------------------------------------------------------------------------
    rrsa(
        'identify-vehicle-bag', 'identify', '{vehicle_bag}', names=('bag {vehicle_bag} is a vehicle-mode run', C.TOPIC_MEASURED)
    ),
    rrsa('identify-json-unwritable', 'identify', '{hil_bag}', '--json', '/proc/x.json', names='--json /proc/x.json'),
    rrsa('identify-out-is-a-file', 'identify', '{hil_bag}', '--out', '{a_file}', names='--out {a_file} is a file'),
    rrsa('identify-csv-not-utf8', 'identify', '{binary_csv}', names='CSV {binary_csv}'),
    # --- rrsa bag -------------------------------------------------------------------------------------
    rrsa('bag-repair-missing', 'bag', 'repair', '{tmp}/no_bag', names='bag {tmp}/no_bag'),
    rrsa('bag-repair-a-file', 'bag', 'repair', '{a_file}', names='bag {a_file}'),
    rrsa('bag-unknown-subcommand', 'bag', 'info', '{hil_bag}', names="'info'"),
    # --- rrsa study -----------------------------------------------------------------------------------
    rrsa('study-unknown', 'study', 'nope', names="'nope'"),
    rrsa('study-out-is-a-file', 'study', 'bode', '--out', '{a_file}', names='{a_file}'),
    rrsa('study-out-unwritable', 'study', 'bode', '--out', '/proc/nope', names='/proc/nope'),
    rrsa('study-duration-negative', 'study', 'bode', '--duration', '-1', '--out', '{tmp}/study', names='--duration'),
    rrsa('study-jobs-zero', 'study', 'bode', '--jobs', '0', '--out', '{tmp}/study', names='--jobs'),
    rrsa(
        'study-scheduler-no-address',
        'study',
        'bode',
        '--scheduler',
        'foo',
        '--out',
        '{tmp}/study',
        names=('--scheduler', "'foo'"),
    ),
    # --- rrsa param (refused before any ROS participant starts) ---------------------------------------
    rrsa('param-node-name-invalid', 'param', 'get', '/bad~name', 'damping', names="'/bad~name'"),
    rrsa('param-timeout-negative', 'param', 'get', '/bench_plant', 'damping', '--timeout', '-1', names='--timeout'),
    rrsa('param-timeout-not-a-number', 'param', 'get', '/bench_plant', 'damping', '--timeout', 'abc', names='--timeout'),
    rrsa('param-unknown-verb', 'param', 'frob', '/bench_plant', names="'frob'"),
    rrsa(
        'identify-no-excitation',
        'identify',
        '{hil_bag}',
        '--out',
        '{tmp}/ident-none',
        names=('bag {hil_bag}: too little excitation', f'{C.TOPIC_KOLLMORGEN_CURRENT} (koll_current) RMS 0 A', 'at least 0.1 A'),
    ),
    # --- config files: an alias bomb, a road file that is no road ------------------------------------
    rrsa('simulate-params-alias-bomb', *SIM, '--params', '{alias_bomb}', names=('parameter file {alias_bomb}', 'aliases')),
    rrsa('simulate-road-nan', *SIM, *road('nan_road'), names=("road file '{nan_road}'", 'NaN', 'line 3')),
    # --- scripts/run_graph.sh: refused before a graph starts -------------------------------------------
    run_graph(
        'run-graph-params-alias-bomb', 'iso_b_70', '--params', '{alias_bomb}', names=('parameter file {alias_bomb}', 'line 3')
    ),
    run_graph('run-graph-road-nan', 'iso_b_70', *road('nan_road'), names=("road file '{nan_road}'", 'NaN', 'line 3')),
    run_graph(
        'run-graph-road-time-backwards',
        'iso_b_70',
        *road('backwards_road'),
        names=("road file '{backwards_road}'", 'not strictly increasing at line 4'),
    ),
    run_graph(
        'run-graph-road-single-row', 'iso_b_70', *road('single_row_road'), names=("road file '{single_row_road}'", 'line 2')
    ),
    run_graph(
        'run-graph-road-shorter-than-the-run',
        'iso_b_70',
        '--duration',
        '2',
        *road('short_road'),
        names=("road file '{short_road}'", 'ends at t = 1 s (line 4)', '2 s (--duration)'),
    ),
    run_graph('run-graph-set-without-value', 'iso_b_70', '--set', 'bench_plant.damping', names='--set expects NAME=VALUE'),
    run_graph('run-graph-duration-negative', 'iso_b_70', '--duration', '-1', names='parameter duration'),
    run_graph('run-graph-rate-zero', 'iso_b_70', '--rate', '0', names='--rate'),
    run_graph('run-graph-nodes-unknown', 'iso_b_70', '--nodes', 'bogus', names=('--nodes', "'bogus'")),
    run_graph('run-graph-params-is-a-folder', 'iso_b_70', '--params', '{folder}', names='parameter file {folder} is a directory'),
    run_graph('run-graph-params-malformed', 'iso_b_70', '--params', '{malformed_yaml}', names='parameter file {malformed_yaml}'),
    run_graph(
        'run-graph-params-not-utf8', 'iso_b_70', '--params', '{binary_yaml}', names=('parameter file {binary_yaml}', 'UTF-8')
    ),
    run_graph(
        'run-graph-params-wrong-typed-value',
        'iso_b_70',
        '--params',
        '{wrong_type}',
        names='parameter file {wrong_type}: invalid parameter bench_plant.damping',
    ),
    run_graph('run-graph-unknown-scenario', 'no_such_road', names="unknown scenario 'no_such_road'"),
    run_graph('run-graph-scenario-not-utf8', '{binary_yaml}', names='scenario {binary_yaml}'),
    run_graph('run-graph-out-is-a-file', 'iso_b_70', '--out', '{a_file}', names='--out {a_file} is a file'),
    run_graph('run-graph-out-unwritable', 'iso_b_70', '--out', '{a_file}/run', names='--out {a_file}/run cannot be created'),
]

#: More of the same kind (other files, options and paths), marked slow: the table above holds one case of each.
MORE_CASES: list[Case] = [
    # --- rrsa simulate: what the run script's cases check in the same code (scenario.py), argparse's one line
    rrsa(
        'simulate-scenario-malformed',
        'simulate',
        '--scenario',
        '{malformed_yaml}',
        names='scenario {malformed_yaml}: not valid YAML',
    ),
    rrsa('simulate-params-is-a-folder', *SIM, '--params', '{folder}', names='parameter file {folder} is a directory'),
    rrsa('simulate-params-not-utf8', *SIM, '--params', '{binary_yaml}', names=('parameter file {binary_yaml}', 'UTF-8')),
    rrsa('simulate-set-without-value', *SIM, '--set', 'bench_plant.damping', names='--set expects NAME=VALUE'),
    rrsa('simulate-set-wrong-type', *SIM, '--set', 'bench_plant.damping=abc', names='bench_plant.damping: expected a number'),
    rrsa('simulate-duration-not-a-number', 'simulate', '--scenario', 'iso_b_70', '--duration', 'abc', names='--duration'),
    # --- rrsa simulate: scenario ---------------------------------------------------------------------
    rrsa('simulate-scenario-unknown-field', 'simulate', '--scenario', '{unknown_field}', names=('{unknown_field}', "'colour'")),
    rrsa('simulate-scenario-file-missing', 'simulate', '--scenario', '{tmp}/missing.yaml', names='{tmp}/missing.yaml not found'),
    # --- rrsa simulate: --params ----------------------------------------------------------------------
    rrsa('simulate-params-missing', *SIM, '--params', '{tmp}/none.yaml', names='parameter file {tmp}/none.yaml not found'),
    rrsa(
        'simulate-params-malformed', *SIM, '--params', '{malformed_yaml}', names='parameter file {malformed_yaml}: not valid YAML'
    ),
    rrsa(
        'simulate-params-unknown-node', *SIM, '--params', '{unknown_node}', names=('parameter file {unknown_node}', "'gearbox'")
    ),
    # --- rrsa simulate: options -----------------------------------------------------------------------
    rrsa('simulate-set-unknown-parameter', *SIM, '--set', 'quarter_car.wheel=3', names="'quarter_car.wheel'"),
    rrsa('simulate-duration-negative', 'simulate', '--scenario', 'iso_b_70', '--duration', '-1', names='parameter duration'),
    rrsa('simulate-mode-unknown', *SIM, '--mode', 'car', names=('--mode', "'car'")),
    rrsa('simulate-json-is-a-folder', *SIM, '--json', '{folder}', names='--json {folder} is a directory'),
    rrsa('simulate-json-through-a-file', *SIM, '--json', '{a_file}/m.json', names='--json {a_file}/m.json'),
    # --- rrsa stability / spectral --------------------------------------------------------------------
    rrsa('stability-set-out-of-range', 'stability', '--set', 'bench_plant.damping=-5', names='bench_plant.damping: must be >= 0'),
    rrsa('stability-scenario-not-utf8', 'stability', '--scenario', '{binary_yaml}', names='scenario {binary_yaml}'),
    rrsa('spectral-scenario-malformed', 'spectral', '--scenario', '{malformed_yaml}', names='scenario {malformed_yaml}'),
    # --- rrsa analyze ---------------------------------------------------------------------------------
    rrsa('analyze-bag-missing', 'analyze', '{tmp}/no_bag', names='{tmp}/no_bag not found'),
    rrsa('analyze-a-text-file', 'analyze', '{a_file}', names='{a_file} is not a rosbag2 bag'),
    rrsa('analyze-json-is-a-folder', 'analyze', '{hil_bag}', '--json', '{folder}', names='--json {folder} is a directory'),
    rrsa('analyze-unknown-weighting', 'analyze', '{hil_bag}', '--comfort-weighting', 'foo', names=('comfort weighting', "'foo'")),
    # --- rrsa identify --------------------------------------------------------------------------------
    rrsa('identify-out-unwritable', 'identify', '{hil_bag}', '--out', '/proc/nope', names='--out /proc/nope'),
    rrsa('identify-bag-missing', 'identify', '{tmp}/no_bag', names='{tmp}/no_bag not found'),
    rrsa('identify-plain-folder', 'identify', '{folder}', names='{folder} is not a rosbag2 bag'),
    rrsa('identify-unknown-fit-name', 'identify', '{hil_bag}', '--fit', 'nope', names="cannot fit 'nope'"),
    rrsa('identify-set-not-of-the-bench', 'identify', '{hil_bag}', '--set', 'compensator.kp=1', names='--set compensator.kp'),
    # --- scripts/run_graph.sh: refused before a graph starts -------------------------------------------
    run_graph('run-graph-set-wrong-type', 'iso_b_70', '--set', 'bench_plant.damping=abc', names='bench_plant.damping'),
    run_graph('run-graph-duration-nan', 'iso_b_70', '--duration', 'nan', names='parameter duration'),
    run_graph('run-graph-rate-negative', 'iso_b_70', '--rate', '-2', names='--rate'),
    run_graph('run-graph-scenario-bad-value', '{named_scenario}', names='scenario {named_scenario}'),
    run_graph('run-graph-domain-out-of-range', 'iso_b_70', '--domain', '999', names='--domain'),
]

#: The run script's --live refusals: one line from :func:`rrsa_hil.netcheck.check_live_port` once the launcher
#: calls it before anything starts (today the live view finds out itself and the run goes on without it).
#: Not in :data:`CASES`; :func:`test_the_run_script_refuses_a_bad_live_port` runs them when enabled.
LIVE_CASES: list[Case] = [
    run_graph(
        'run-graph-live-port-busy',
        'iso_b_70',
        '--duration',
        '0.01',
        '--live',
        '{busy_port}',
        names='--live {busy_port}: port in use',
    ),
    run_graph(
        'run-graph-live-port-too-big', 'iso_b_70', '--duration', '0.01', '--live', '70000', names='--live 70000: not a port'
    ),
    run_graph('run-graph-live-port-zero', 'iso_b_70', '--duration', '0.01', '--live', '0', names='--live 0: not a port'),
]


def _tiny_bag(path: Path, mode: str) -> Path:
    """A closed bag of ``mode``'s topics: :data:`BAG_STEPS` steps of the contract's per-step messages, all zeros."""
    with BagWriter(path, 'mcap', C.bag_topics(mode), flush_interval=None) as bag:
        for k in range(BAG_STEPS):
            for t in C.topics_for_mode(mode, per_step=True):
                if t.name in C.CODECS:
                    bag.write_raw(t.name, ns_of_step(k), C.CODECS[t.name].encode(k))
    return path


@pytest.fixture(scope='module')
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """The bad (and the good) inputs of the table, by placeholder name."""
    tmp = tmp_path_factory.mktemp('bad_input')
    files = {
        'binary_yaml': b'\xff\xfe\x00\x01binary\x00',
        'binary_csv': b'\xff\xfe,\x00\n',
        'malformed_yaml': b'parameters: [\n',
        'named_scenario': b'name: pretty_name\nduration: -3\n',
        'unknown_field': b'duration: 1.0\ncolour: red\n',
        'wrong_type': b'bench_plant:\n  ros__parameters:\n    damping: abc\n',
        'unknown_node': b'gearbox:\n  ratio: 3\n',
        'a_file': b'not a folder\n',
        # 6 levels of aliases, 9 each, inside a parameter's value: 9**6 strings once composed.
        'alias_bomb': (
            b'bench_plant:\n  damping:\n    a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
            + b''.join(f'    {n}: &{n} [{",".join(["*" + p] * 9)}]\n'.encode() for p, n in zip('abcde', 'bcdef'))
        ),
        'nan_road': b'time_s,z_m\n0,0\nnan,0.01\n2,0\n',
        'backwards_road': b'time_s,z_m\n0,0\n1,0.01\n0.5,0\n',
        'single_row_road': b'time_s,z_m\n0,0.01\n',
        'short_road': b'time_s,z_m\n0,0\n0.5,0.01\n1,0\n',
    }
    names = {
        'binary_csv': 'binary.csv',
        'a_file': 'a_file.txt',
        **{k: f'{k}.csv' for k in ('nan_road', 'backwards_road', 'single_row_road', 'short_road')},
    }
    out = {'tmp': str(tmp)}
    for key, data in files.items():
        p = tmp / names.get(key, f'{key}.yaml')
        p.write_bytes(data)
        out[key] = str(p)
    (tmp / 'folder.yaml').mkdir()  # a folder with a scenario's suffix
    out['folder'] = str(tmp / 'folder.yaml')
    out['hil_bag'] = str(_tiny_bag(tmp / 'hil_bag', 'hil'))
    out['vehicle_bag'] = str(_tiny_bag(tmp / 'vehicle_bag', 'vehicle'))
    return out


def _run(case: Case, inputs: Mapping[str, str]) -> subprocess.CompletedProcess[str]:
    argv = [a.format(**inputs) for a in case.argv]
    cmd = [RRSA, *argv] if case.tool == 'rrsa' else ['bash', RUN_GRAPH, *argv]
    env = dict(os.environ, MPLBACKEND='Agg')
    return subprocess.run(cmd, capture_output=True, text=True, timeout=CASE_TIMEOUT_S, env=env, cwd=inputs['tmp'], check=False)


def _run_all(cases: list[Case], inputs: Mapping[str, str]) -> dict[str, subprocess.CompletedProcess[str]]:
    """Every case's process, all started together (each is mostly start-up time)."""
    with ThreadPoolExecutor(max_workers=2 * (os.cpu_count() or 2)) as pool:
        futures = {c.id: pool.submit(_run, c, inputs) for c in cases}
        return {k: f.result() for k, f in futures.items()}


@pytest.fixture(scope='module')
def results(inputs: dict[str, str]) -> dict[str, subprocess.CompletedProcess[str]]:
    return _run_all(CASES, inputs)


@pytest.fixture(scope='module')
def more_results(inputs: dict[str, str]) -> dict[str, subprocess.CompletedProcess[str]]:
    return _run_all(MORE_CASES, inputs)


def _check(case: Case, proc: subprocess.CompletedProcess[str], inputs: Mapping[str, str]) -> None:
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert 'Traceback' not in proc.stderr, proc.stderr
    assert len(lines) == 1, proc.stderr
    for name in case.names:
        assert name.format(**inputs) in lines[0], lines[0]
    assert proc.returncode == case.code, (proc.returncode, proc.stderr)
    assert proc.stdout == '', proc.stdout
    if case.tool == 'run_graph' and '{a_file}' not in ' '.join(case.argv):
        assert not Path(inputs['tmp'], f'out-{case.id}').exists(), 'the refused run left its --out behind'


def test_the_table_has_at_least_40_cases_with_distinct_names() -> None:
    assert len(CASES) >= 40
    every = [c.id for c in (*CASES, *MORE_CASES, *LIVE_CASES)]
    assert len(set(every)) == len(every)
    assert {c.tool for c in CASES} == {'rrsa', 'run_graph'}


@pytest.mark.parametrize('case', CASES, ids=[c.id for c in CASES])
def test_bad_input_is_refused_in_one_line_naming_the_culprit(
    case: Case, results: dict[str, subprocess.CompletedProcess[str]], inputs: dict[str, str]
) -> None:
    _check(case, results[case.id], inputs)


@pytest.mark.slow
@pytest.mark.parametrize('case', MORE_CASES, ids=[c.id for c in MORE_CASES])
def test_more_bad_input_is_refused_in_one_line_naming_the_culprit(
    case: Case, more_results: dict[str, subprocess.CompletedProcess[str]], inputs: dict[str, str]
) -> None:
    _check(case, more_results[case.id], inputs)


def test_a_bad_scenario_file_is_named_by_its_path_not_by_its_name_field(
    results: dict[str, subprocess.CompletedProcess[str]],
) -> None:
    assert 'pretty_name' not in results['simulate-scenario-bad-value-named-by-its-path'].stderr


@pytest.fixture
def busy_port() -> Iterator[int]:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        s.listen()
        yield int(s.getsockname()[1])


@pytest.mark.parametrize('case', LIVE_CASES, ids=[c.id for c in LIVE_CASES])
def test_the_run_script_refuses_a_bad_live_port(case: Case, inputs: dict[str, str], busy_port: int) -> None:
    values = {**inputs, 'busy_port': str(busy_port)}
    _check(case, _run(case, values), values)


def _excited_csv(path: Path) -> Path:
    """A signals CSV of a 0.1 s engine run (a current that excites the bench: what identify needs)."""
    sig = run(load('sine_1hz_10mm', {'duration': 0.1})).signals
    cols = ('koll_current', 'theta_out', 'load_cell')
    rows = zip(*(sig[c] for c in cols))
    path.write_text(','.join(cols) + '\n' + ''.join(','.join(f'{v:.17g}' for v in r) + '\n' for r in rows))
    return path


@pytest.mark.parametrize('command', ['analyze', 'identify'])
def test_a_json_inside_the_new_out_folder_is_no_bad_input(command: str, inputs: dict[str, str], tmp_path: Path) -> None:
    # --out is created before --json is checked: the JSON may go into it. The all-zero bag excites nothing to
    # identify (refused, a case of the table): identify reads an engine run's CSV.
    out = tmp_path / 'new' / 'out'
    source = inputs['hil_bag'] if command == 'analyze' else str(_excited_csv(tmp_path / 'signals.csv'))
    proc = subprocess.run(
        [RRSA, command, source, '--out', str(out), '--json', str(out / 'r.json')],
        capture_output=True,
        text=True,
        timeout=CASE_TIMEOUT_S,
        env=dict(os.environ, MPLBACKEND='Agg'),
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert (out / 'r.json').stat().st_size > 0
