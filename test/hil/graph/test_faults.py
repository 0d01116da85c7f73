"""Fault injection on the real node graph: every fault ends with a clear message, no orphan
process, and a readable bag that holds what was recorded up to the fault.

Each group of ROS tests has a ROS domain of its own in 248..254, localhost only, held by a lock
file while a test runs (two runs of the suite wait for each other instead of joining one graph).
The Fast DDS profile of :func:`faultkit.suite_env` makes Fast DDS accept those IDs (port base) and
shortens the writers' heartbeat (see ``faultkit.FASTDDS_XML``). Every process a test starts is
stopped, and looked for afterwards with ``ps`` by the test's own tmp path.

The faults are injected by the test process itself (signals, ``rrsa param``, corrupt files) or
by the ``fault_injector`` node of :mod:`faultkit` (raw CDR on the loop topics).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from functools import cache
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import faultkit as fk

from rrsa_bench_sim.bench import BenchParams
from rrsa_bench_sim.interlock import Interlock
from rrsa_hil.bag.reader import read_run
from rrsa_hil.bag.runfiles import STATS_FILE
from rrsa_hil.config.scenario import load
from rrsa_hil.graph.domain import held_domain
from rrsa_hil.graph.progress import recorder_progress
from rrsa_hil.graph.run import GraphRun
from rrsa_hil.nodes.recorder import CHECKPOINT_S
from rrsa_hil.sim.engine import RunResult, run
from rrsa_msgs_py import contract as C

# Timing-sensitive multi-process tests on 2 shared cores (see the closing note): a failed
# test is run again up to twice before it counts as failed.
pytestmark = [pytest.mark.ros, pytest.mark.slow]
# The tests of one fault domain (fk.DOMAIN_*: held by one test at a time anyway) form a pytest-xdist group:
# the groups run side by side on the workers, the injected run once for its tests (test/conftest.py).

LOOP_NODES = (C.NODE_ROAD_PROFILE, C.NODE_QUARTER_CAR, C.NODE_COMPENSATOR, C.NODE_BENCH_PLANT, C.NODE_POWER_MONITOR)


@cache
def engine(duration: float) -> RunResult:
    return run(load('iso_b_70', {'duration': duration}))


@pytest.fixture(autouse=True)
def _reap(tmp_path: Path) -> Iterator[None]:
    """Safety net when a test fails half-way: no process of the test outlives it."""
    yield
    fk.kill_all(str(tmp_path))


@pytest.fixture
def ros(tmp_path: Path) -> Iterator[Callable[[int], dict[str, str]]]:
    """``ros(domain)``: the environment of the test's ROS processes on ``domain``, held for the test."""
    with ExitStack() as stack:

        def make(domain: int) -> dict[str, str]:
            stack.enter_context(held_domain([domain], wait=fk.DOMAIN_WAIT))
            return fk.suite_env(domain, tmp_path)

        yield make
        fk.kill_all(str(tmp_path))  # before the domain is released


@contextmanager
def monitored(tmp: Path, env: dict[str, str], plan: dict[str, Any] | None = None) -> Iterator[fk.Monitor]:
    mon = fk.Monitor(tmp / 'monitor', env, plan)
    try:
        fk.wait_for(mon.ready, 60, 'the monitor node')
        yield mon
    finally:
        mon.stop()


def assert_no_orphan(marker: Path) -> None:
    """No live process mentions the test's tmp path (params file, bag, monitor)."""
    left = fk.processes_with(str(marker))
    assert not left, f'processes left running: {left}'


def launch_script(out: Path, env: dict[str, str], *args: str) -> subprocess.Popen[str]:
    """The run script (``python -m rrsa_hil.graph.cli``, what scripts/run_graph.sh execs)."""
    return subprocess.Popen(
        [fk.PYTHON, '-m', 'rrsa_hil.graph.cli', *args, '--out', str(out), '--no-plots'],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def finish(proc: subprocess.Popen[str], timeout: float) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f'the run script did not end within {timeout:.0f} s: {err}')
    return proc.returncode, out, err


def reap(proc: subprocess.Popen[str]) -> None:
    """The run script of a failed test: kill it (its nodes are reaped by ``_reap``)."""
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


def pid_of(out: Path, node: str) -> int:
    """Pid of ``node`` of the run writing to ``out`` (its params file is on its command line)."""
    marker = str(out / 'params.yaml')
    for row in fk.processes_with(marker):
        pid, _, args = row.split(None, 2)
        if f'/lib/{C.NODE_PACKAGES[node]}/{node} ' in args:
            return int(pid)
    raise AssertionError(f'no {node} process for {marker}')


# ---------------------------------------------------------------------------------- 1. node killed
@pytest.mark.xdist_group('faults-kill')
@pytest.mark.parametrize('victim', LOOP_NODES)
def test_a_node_killed_mid_run_ends_the_run_naming_it_and_the_bag_keeps_every_step_reached(
    victim: str, tmp_path: Path, ros: Callable[[int], dict[str, str]]
) -> None:
    cfg = load('iso_b_70', {'duration': 1.0})
    env = ros(fk.DOMAIN_KILL)
    with monitored(tmp_path, env) as mon, GraphRun(cfg, tmp_path / 'run', env=env, quiet=True) as graph:
        mon.wait_step(400)
        proc = next(p.popen for p in graph.procs if p.name == victim)
        proc.send_signal(signal.SIGKILL)
        code, message = graph.wait(timeout=60)
    assert code == 1
    assert message.startswith(f'node {victim} was killed (SIGKILL)'), message
    assert all(p.popen.poll() is not None for p in graph.procs), [(p.name, p.popen.poll()) for p in graph.procs]
    assert_no_orphan(tmp_path)
    assert (graph.bag / 'metadata.yaml').is_file() and (graph.bag / 'rrsa_params.yaml').is_file()
    bag = read_run(graph.bag)
    assert bag.duplicates == 0 and bag.refused == 0
    steps = fk.check_counts(bag.counts, cfg.n_steps, killed=victim)
    assert 0 < steps < cfg.n_steps
    # Every step of every decoded topic is there up to the slowest one (/clock is not decoded).
    assert bag.steps == min(c for t, c in fk.loop_counts(bag.counts).items() if t != C.TOPIC_CLOCK and c)
    fk.assert_signals_match(engine(1.0).signals, bag.signals, bag.steps)


@pytest.mark.xdist_group('faults-kill')
def test_the_composed_process_killed_mid_run_ends_the_run_naming_its_nodes_and_the_bag_keeps_every_step_reached(
    tmp_path: Path, ros: Callable[[int], dict[str, str]]
) -> None:
    # Composed, a node's death is its process's: the run names the process and the nodes it held. The loop
    # runs about as fast as real time: paced at a quarter (4 s of wall time), so that it cannot end before
    # the kill (the run must be cut mid-way). The recorder (its own process with --compose loop) lags the
    # loop's /clock by the steps still in the composed process's outboxes and in flight (350 seen), which
    # the kill loses: the kill waits until the recorder reports 400 steps taken, the bag keeps those.
    cfg = load('iso_b_70', {'duration': 1.0})
    env = ros(fk.DOMAIN_KILL)
    run_ = GraphRun(cfg, tmp_path / 'run', env=env, quiet=True, compose='loop', rate=0.25)
    with monitored(tmp_path, env) as mon, run_ as graph:
        mon.wait_step(400)
        fk.wait_for(lambda: (recorder_progress(graph.out) or 0) >= 400, 30.0, 'the recorder to take 400 steps')
        proc = next(p.popen for p in graph.procs if p.name == 'graph')
        proc.send_signal(signal.SIGKILL)
        code, message = graph.wait(timeout=60)
    assert code == 1
    assert message.startswith(
        'composed process graph (power_monitor, bench_plant, compensator, quarter_car, road_profile) was killed (SIGKILL)'
    ), message
    assert all(p.popen.poll() is not None for p in graph.procs), [(p.name, p.popen.poll()) for p in graph.procs]
    assert_no_orphan(tmp_path)
    assert (graph.bag / 'metadata.yaml').is_file() and (graph.bag / 'rrsa_params.yaml').is_file()
    bag = read_run(graph.bag)
    assert bag.duplicates == 0 and bag.refused == 0
    assert 400 <= bag.steps < cfg.n_steps
    fk.assert_signals_match(engine(1.0).signals, bag.signals, bag.steps)


# ---------------------------------------------------------------------------------- 2. recorder killed
@pytest.mark.xdist_group('faults-recorder')
def test_a_recorder_killed_mid_run_fails_the_run_and_the_rebuilt_bag_keeps_all_but_the_last_checkpoint(
    tmp_path: Path, ros: Callable[[int], dict[str, str]]
) -> None:
    env = ros(fk.DOMAIN_RECORDER)
    out = tmp_path / 'run'
    with monitored(tmp_path, env) as mon:
        proc = launch_script(out, env, 'iso_b_70', '--duration', '2')
        try:
            mon.wait_step(1000)
            t_kill = time.monotonic()
            os.kill(pid_of(out, C.NODE_RECORDER), signal.SIGKILL)
            # Its last progress report (every 0.5 s): the steps it had taken of every topic by then.
            taken = json.loads((out / STATS_FILE).read_text())['steps']
            code, _, err = finish(proc, 90)
        finally:
            reap(proc)
        clock = mon.clock()
    assert code == 1, err
    assert 'node recorder was killed (SIGKILL)' in err, err
    assert 'rebuilt it from what was on disk' in err, err
    assert_no_orphan(tmp_path)
    bag = out / 'bag'
    assert (bag / 'metadata.yaml').is_file() and (bag / 'rrsa_params.yaml').is_file()
    assert (out / 'bag.partial').is_dir()  # the original file is kept too
    run_ = read_run(bag)  # raises on a gap: every topic holds steps 0..count-1
    cfg = load('iso_b_70', {'duration': 2.0})
    counts = fk.loop_counts(run_.counts)
    assert run_.duplicates == 0 and max(counts.values()) <= cfg.n_steps
    kept = min(counts.values())
    # Steps the loop had reached when the recorder died, and the loop's speed just before.
    k_kill = max(k for t, k in clock if t <= t_kill)
    recent = [(t, k) for t, k in clock if t_kill - 1.0 <= t <= t_kill]
    rate = (recent[-1][1] - recent[0][1]) / max(recent[-1][0] - recent[0][0], 1e-3)
    # Everything the recorder had taken up to one checkpoint period (0.25 s) before it died is
    # on disk. (What it had not taken yet, its intake lag behind the loop, is not in the bag:
    # `taken` vs `k_kill` in the message.)
    assert kept >= taken - rate * CHECKPOINT_S - 10, (counts, taken, k_kill, rate)
    fk.assert_signals_match(engine(2.0).signals, run_.signals, run_.steps)
    ana = subprocess.run([fk.RRSA, 'analyze', str(bag), '--json', '-'], capture_output=True, text=True, timeout=120)
    assert ana.returncode == 0, ana.stderr
    metrics = json.loads(ana.stdout.strip().splitlines()[-1])
    assert 'comfort_rms' in metrics
    assert 'run incomplete: reached t =' in ana.stderr and 'of 2 s' in ana.stderr, ana.stderr


# ---------------------------------------------------------------------------------- 3-4. bad input
INJECT_TRIGGER = 800
NAN_AHEAD, STALE_BEHIND, LAYOUT_AHEAD = 500, -200, 600
#: Foreign messages with another layout: (topic, kind, replace old/new or off-grid stamp, receivers).
LAYOUT_FAULTS = (
    (C.TOPIC_LOAD_CELL, 'wrong frame id', {'replace': [C.FRAME_LOAD_CELL, 'load_cxll']}),
    (C.TOPIC_MEASURED, 'wrong joint name', {'replace': [C.JOINT_RRSA, 'rrsb']}),
    (C.TOPIC_KOLLMORGEN_CURRENT, 'off-grid stamp', {'off_grid': True}),
)


def _plan() -> dict[str, Any]:
    inj: list[dict[str, Any]] = []
    for topic in fk.HIL_INPUTS:
        n = C.CODECS[topic].n_values
        inj.append({'topic': topic, 'offset': NAN_AHEAD, 'values': [math.nan] + [0.0] * (n - 1), 'kind': 'nan'})
        inj.append({'topic': topic, 'offset': STALE_BEHIND, 'values': [0.5] * n, 'kind': 'stale'})
    # The very road sample of a step the quarter car holds already: a duplicate (same values).
    inj.append({'topic': C.TOPIC_ROAD, 'offset': fk.ROAD_LEAD - 2, 'values': 'road', 'kind': 'duplicate'})
    for topic, kind, how in LAYOUT_FAULTS:
        inj.append({'topic': topic, 'offset': LAYOUT_AHEAD, 'values': [1.0] * C.CODECS[topic].n_values, 'kind': kind, **how})
    for item in inj:  # the receivers and the recorder
        item['subscribers'] = len(fk.HIL_INPUTS[item['topic']]) + 1
    return {'trigger': INJECT_TRIGGER, 'injections': inj, 'scenario': 'iso_b_70', 'overrides': {'duration': 1.0}}


@pytest.fixture(scope='module')
def injected(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One HIL run (1 s) with a foreign node ``fault_injector`` publishing, once the loop is at
    step 800, a NaN for a step ahead, a stale step and a wrong layout on the loop inputs."""
    tmp = tmp_path_factory.mktemp('injected')
    env = fk.suite_env(fk.DOMAIN_INJECT, tmp)
    cfg = load('iso_b_70', {'duration': 1.0})
    try:
        with (
            held_domain([fk.DOMAIN_INJECT], wait=fk.DOMAIN_WAIT),
            monitored(tmp, env, _plan()) as mon,
            GraphRun(cfg, tmp / 'run', env=env, quiet=True) as graph,
        ):
            code, message = graph.wait(timeout=180)
            # Diagnostics go out once a second: wait for those that report every refused message
            # (/rrsa/reference and /rrsa/measured have two receivers each).
            expected = len(_plan()['injections']) + 4
            fk.wait_for(
                lambda: (
                    sum(
                        sum(fk.refused(mon.diagnostics(), node, t).values())
                        for t, nodes in fk.HIL_INPUTS.items()
                        for node in nodes
                    )
                    >= expected
                ),
                15,
                'the diagnostics to report every refused message',
            )
            injected = mon.injected()
            diagnostics = mon.diagnostics()
        assert_no_orphan(tmp)
    finally:
        fk.kill_all(str(tmp))
    return {
        'cfg': cfg,
        'code': code,
        'message': message,
        'bag': graph.bag,
        'injected': injected,
        'diag': diagnostics,
        'bag_diag': fk.bag_diagnostics(graph.bag),
        'stats': json.loads((tmp / 'run' / STATS_FILE).read_text()),
    }


@pytest.mark.xdist_group('faults-inject')
def test_the_run_with_injected_messages_completes_with_the_engine_data(injected: dict[str, Any]) -> None:
    assert injected['code'] == 0, injected['message']
    inj = injected['injected']
    assert len(inj) == len(_plan()['injections'])
    assert all(i['subscribers'] == len(fk.HIL_INPUTS[i['topic']]) + 1 for i in inj)  # receivers + recorder
    assert all(i['clock'] >= INJECT_TRIGGER for i in inj)
    n = injected['cfg'].n_steps
    # Nothing to skip: the bag holds the loop's own messages only, one valid message per step (loop_view
    # asserts it), so none of the injected ones (a NaN, a stale or duplicate stamp, a foreign layout).
    sig, found = fk.loop_view(injected['bag'], [])
    fk.assert_signals_match(engine(1.0).signals, sig, n)
    # The bag holds the loop's own messages only: the recorder drops the foreign node's (by its
    # writer's GID) and counts them in its stats.
    bag = read_run(injected['bag'])
    for topic in fk.HIL_INPUTS:
        assert found[topic] == 0 and bag.counts[topic] == n, (topic, found[topic], bag.counts[topic])
    assert bag.refused == 0
    assert bag.steps == n
    stats = injected['stats']
    assert stats['foreign_messages'] >= len(inj), stats
    for topic in {i['topic'] for i in inj}:
        assert f'/fault_injector on {topic}' in stats['foreign_publishers'], stats


@pytest.mark.xdist_group('faults-inject')
@pytest.mark.parametrize('topic', list(fk.HIL_INPUTS))
def test_a_nan_on_a_loop_input_is_refused_by_each_receiver_and_reported(injected: dict[str, Any], topic: str) -> None:
    for node in fk.HIL_INPUTS[topic]:
        for source in ('diag', 'bag_diag'):  # live /diagnostics and the bag's
            got = fk.refused(injected[source], node, topic)
            assert got.get('non-finite value') == 1, (source, node, got)
        last = [s for s in injected['diag'] if s['name'] == node][-1]
        assert last['level'] == 1 and 'input messages refused' in last['message'], last


@pytest.mark.xdist_group('faults-inject')
@pytest.mark.parametrize('topic', list(fk.HIL_INPUTS))
def test_a_stale_step_on_a_loop_input_is_refused_by_each_receiver_and_reported(injected: dict[str, Any], topic: str) -> None:
    for node in fk.HIL_INPUTS[topic]:
        got = fk.refused(injected['diag'], node, topic)
        # A step 200 behind the clock: stale, or a duplicate for a receiver that lags the loop by
        # more than that (power_monitor: nothing waits for it). The road also got a duplicate.
        lockstep = got.get('stale step', 0) + got.get('duplicate step', 0)
        assert lockstep == (2 if topic == C.TOPIC_ROAD else 1), (node, got)
        assert got.get('stale step', 0) >= 1 or node == C.NODE_POWER_MONITOR, (node, got)


@pytest.mark.xdist_group('faults-inject')
def test_a_duplicate_road_sample_is_refused_by_the_quarter_car(injected: dict[str, Any]) -> None:
    got = fk.refused(injected['diag'], C.NODE_QUARTER_CAR, C.TOPIC_ROAD)
    # The sample of a step 62 ahead of the clock the monitor saw: normally still held by the
    # quarter car (a duplicate), or already taken when the monitor lagged the loop (stale).
    assert got.get('duplicate step', 0) + got.get('stale step', 0) == 2, got  # + the stale injection


@pytest.mark.xdist_group('faults-inject')
@pytest.mark.parametrize(('topic', 'kind'), [(t, k) for t, k, _ in LAYOUT_FAULTS])
def test_a_foreign_publisher_with_another_layout_is_refused_counted_and_reported(
    injected: dict[str, Any], topic: str, kind: str
) -> None:
    for node in fk.HIL_INPUTS[topic]:
        assert fk.refused(injected['diag'], node, topic).get('layout or stamp') == 1, (node, kind)
        assert fk.refused(injected['bag_diag'], node, topic).get('layout or stamp') == 1, (node, kind)


@pytest.mark.xdist_group('faults-inject')
@pytest.mark.parametrize('topic', list(fk.HIL_INPUTS))
def test_a_foreign_publisher_on_a_loop_input_is_reported_by_each_receiver(injected: dict[str, Any], topic: str) -> None:
    for node in fk.HIL_INPUTS[topic]:
        # While discovery is still in progress a publisher may show up as _NODE_NAME_UNKNOWN_ first.
        assert 'fault_injector' in fk.foreign_reported(injected['diag'], node, topic), node
        last = [s for s in injected['diag'] if s['name'] == node][-1]
        assert last['values'].get(f'foreign publishers on {topic}') == 'fault_injector', (node, last)


def test_the_interlock_trips_on_a_non_finite_input_and_names_it() -> None:
    lock = Interlock(BenchParams(), 1.0 / C.STEP_HZ)
    assert lock.check(10, 1.0, 1.0, 0.0, 0.0, 0.0) is None
    trip = lock.check(11, math.nan, 1.0, 0.0, 0.0, 0.0)
    assert trip is not None and trip.cause == 'non_finite' and trip.step == 11
    assert 'non-finite Kollmorgen current' in trip.message and f'at step 11 (t = {11 / C.STEP_HZ:.4f} s)' in trip.message


# ---------------------------------------------------------------------------------- 5. bad parameters
#: (what, parameter, value as typed, words of the reason). '.nan' is YAML's NaN (a double).
BAD_PARAMETERS = (
    ('negative damping', 'damping', '-5.0', ('damping out of range', 'Max: 20000.0', '-5.0')),
    ('NaN damping', 'damping', '.nan', ('damping out of range', 'nan')),
    ('wrong type', 'damping', 'abc', ('Wrong parameter type', 'DOUBLE', 'STRING')),
    ('out of range', 'damping', '1000000000.0', ('damping out of range', '1000000000.0')),
    ('read-only parameter', 'piston_mass', '20.0', ('read-only parameter: piston_mass',)),
)


@pytest.mark.xdist_group('faults-params')
def test_invalid_parameters_set_during_a_run_are_refused_and_the_old_values_stay(
    tmp_path: Path, ros: Callable[[int], dict[str, str]]
) -> None:
    cfg = load('iso_b_70', {'duration': 5.0})
    env = ros(fk.DOMAIN_PARAMS)

    def param(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([fk.RRSA, 'param', *args, '--timeout', '20'], env=env, capture_output=True, text=True, timeout=90)

    with monitored(tmp_path, env) as mon, GraphRun(cfg, tmp_path / 'run', env=env, quiet=True) as graph:
        mon.wait_step(200)
        with ThreadPoolExecutor(len(BAD_PARAMETERS)) as pool:
            sets = list(pool.map(lambda b: param('set', '/bench_plant', b[1], b[2]), BAD_PARAMETERS))
        damping = param('get', '/bench_plant', 'damping')
        mass = param('get', '/bench_plant', 'piston_mass')
        alive = [(p.name, p.popen.poll()) for p in graph.procs]
    assert_no_orphan(tmp_path)
    for (what, _, _, words), res in zip(BAD_PARAMETERS, sets):
        assert res.returncode == 1, (what, res.stdout, res.stderr)
        assert res.stderr.startswith('Setting parameter failed: '), (what, res.stderr)
        for w in words:
            assert w in res.stderr, (what, w, res.stderr)
    assert damping.stdout.strip() == 'Double value is: 1000.0', damping.stdout + damping.stderr
    assert mass.stdout.strip() == 'Double value is: 12.76', mass.stdout + mass.stderr
    assert all(rc is None for _, rc in alive), alive  # no node suffered from the attempts
    bag = read_run(graph.bag)
    assert bag.damping_events == [(0, 1000.0, 1000.0)]
    fk.check_counts(bag.counts, cfg.n_steps)
    fk.assert_signals_match(engine(5.0).signals, bag.signals, bag.steps)


# ---------------------------------------------------------------------------------- 6. bad scenario files
BAD_SCENARIOS = {
    'unknown field': ('mode: hil\nduration: 1.0\ndration: 3\n', "unknown field 'dration'"),
    'wrong type': ('mode: hil\nduration: abc\n', 'duration'),
    'invalid YAML': ('mode: [hil\nduration: 1.0\n', 'not valid YAML'),
    'unknown node': ('parameters:\n  bench_plnt: {damping: 1500.0}\n', 'parameters.bench_plnt'),
    'unknown parameter': ('parameters:\n  bench_plant: {dampin: 1500.0}\n', 'bench_plant.dampin'),
    'out-of-range value': ('parameters:\n  bench_plant: {damping: -5.0}\n', 'bench_plant.damping'),
    'parameters not a mapping': ('parameters:\n  bench_plant: [1, 2]\n', 'parameters.bench_plant'),
}


def test_corrupt_scenario_files_are_refused_with_one_line_and_exit_code_2_by_both_commands(tmp_path: Path) -> None:
    jobs = []
    for i, (what, (text, field)) in enumerate(BAD_SCENARIOS.items()):
        f = tmp_path / f'bad_{i}.yaml'
        f.write_text(text)
        jobs.append((what, field, 'rrsa: error: ', [fk.RRSA, 'simulate', '--scenario', str(f), '--json', '-'], None))
        out = tmp_path / f'out_{i}'
        jobs.append((what, field, 'run_graph: error: ', ['bash', fk.RUN_GRAPH, str(f), '--out', str(out)], out))

    def go(job: tuple[Any, ...]) -> subprocess.CompletedProcess[str]:
        return subprocess.run(job[3], capture_output=True, text=True, timeout=120)

    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(go, jobs))
    for (what, field, prefix, cmd, out), res in zip(jobs, results):
        lines = res.stderr.splitlines()
        assert res.returncode == 2, (what, cmd[:2], res.stderr)
        assert len(lines) == 1 and lines[0].startswith(prefix), (what, res.stderr)
        assert field in lines[0] and 'Traceback' not in res.stderr, (what, lines)
        assert res.stdout == '', (what, res.stdout)
        if out is not None:
            assert not out.exists(), what  # nothing started: no run folder, no params file
    assert_no_orphan(tmp_path)


# ---------------------------------------------------------------------------------- 7. Ctrl-C / SIGTERM
@pytest.mark.xdist_group('faults-signals')
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_ctrl_c_or_sigterm_to_the_run_script_stops_every_node_and_closes_the_bag(
    sig: signal.Signals, tmp_path: Path, ros: Callable[[int], dict[str, str]]
) -> None:
    env = ros(fk.DOMAIN_SIGNALS)
    out = tmp_path / 'run'
    with monitored(tmp_path, env) as mon:
        proc = launch_script(out, env, 'iso_b_70', '--duration', '3')
        try:
            mon.wait_step(800)
            proc.send_signal(sig)  # the run script only, as a terminal's Ctrl-C would (nodes have their own sessions)
            code, stdout, err = finish(proc, 60)
        finally:
            reap(proc)
    assert code == 130, err
    assert 'interrupted' in err and 'Traceback' not in err, err
    assert_no_orphan(tmp_path)
    bag = out / 'bag'
    assert (bag / 'metadata.yaml').is_file() and (bag / 'rrsa_params.yaml').is_file()
    assert not (out / 'bag.partial').exists()  # closed by the recorder itself, not rebuilt
    run_ = read_run(bag)
    cfg = load('iso_b_70', {'duration': 3.0})
    steps = fk.check_counts(run_.counts, cfg.n_steps)
    assert 0 < steps < cfg.n_steps and run_.duplicates == 0
    fk.assert_signals_match(engine(3.0).signals, run_.signals, run_.steps)


# ---------------------------------------------------------------------------------- 8. interlock trip
TRIP_WORDS = {
    'saturation': 'Kollmorgen current saturated',
    'load_cell': 'load cell',
    'tracking': 'tracking error',
    'non_finite': 'non-finite',
}


@pytest.mark.xdist_group('faults-trip')
def test_the_uncompensated_iso_b_run_at_2000_ns_per_m_trips_like_the_engine_and_the_compensated_one_does_not(
    tmp_path: Path, ros: Callable[[int], dict[str, str]]
) -> None:
    sets = {'compensator.kind': 'none', 'bench_plant.damping': 2000.0}
    cfg = load('iso_b_70', {'duration': 15.0, **sets})
    eng = run(cfg)
    expected = eng.trip
    assert expected is not None and expected.step < cfg.n_steps - 1
    compensated = run(load('iso_b_70', {'duration': 15.0, 'bench_plant.damping': 2000.0}))
    assert compensated.trip is None and compensated.steps == cfg.n_steps and not compensated.diverged
    env = ros(fk.DOMAIN_TRIP)
    out = tmp_path / 'run'
    proc = launch_script(
        out, env, 'iso_b_70', '--duration', '15', '--set', 'compensator.kind=none', '--set', 'bench_plant.damping=2000'
    )
    try:
        code, stdout, err = finish(proc, 300)
    finally:
        reap(proc)
    assert code == 4, err  # ExitCode.TRIPPED, as rrsa simulate for the same trip
    assert_no_orphan(tmp_path)
    line = next(x for x in err.splitlines() if 'TRIP:' in x)
    assert 'node bench_plant tripped: TRIP: bench interlock trip: ' in line, line
    assert TRIP_WORDS[expected.cause] in line, (expected, line)
    assert f'at step {expected.step} (t = {expected.time:.4f} s)' in line, (expected, line)
    assert expected.detail in line, (expected, line)
    bag = out / 'bag'
    trips = [s for s in fk.bag_diagnostics(bag) if s['name'] == C.NODE_BENCH_PLANT and s['level'] == 2]
    assert trips and 'TRIP: ' + expected.message in trips[-1]['message'], trips
    run_ = read_run(bag)
    fk.check_counts(run_.counts, cfg.n_steps)
    assert run_.steps >= expected.step + 1
    fk.assert_signals_match(eng.signals, run_.signals, expected.step + 1)
    # The trip step is the run's last, as in the engine: no commanded current after it.
    assert run_.steps == eng.steps == expected.step + 1, run_.steps
    assert run_.counts['/kollmorgen/current'] == expected.step + 1
    # The metrics JSON still comes out (last line), from what was recorded, and says why it stopped.
    metrics = json.loads(stdout.strip().splitlines()[-1])
    assert metrics['comfort_rms'] is not None
    assert metrics['complete'] is False and metrics['diverged'] is False and metrics['steps'] == expected.step + 1
    assert metrics['trip'] == {'cause': expected.cause, 'step': expected.step, 'time': expected.time}


# ---------------------------------------------------------------------------------- 9. watchdog
STALLED_INPUT = {
    C.NODE_BENCH_PLANT: C.TOPIC_KOLLMORGEN_CURRENT,
    C.NODE_QUARTER_CAR: C.TOPIC_LOAD_CELL,
    C.NODE_ROAD_PROFILE: C.TOPIC_QC_STATE,
    C.NODE_POWER_MONITOR: C.TOPIC_MEASURED,
}


@pytest.mark.xdist_group('faults-watchdog')
def test_a_stalled_node_fires_the_watchdogs_of_the_others_which_name_the_missing_input(
    tmp_path: Path, ros: Callable[[int], dict[str, str]]
) -> None:
    cfg = load('iso_b_70', {'duration': 2.0})
    env = ros(fk.DOMAIN_WATCHDOG)
    with monitored(tmp_path, env) as mon, GraphRun(cfg, tmp_path / 'run', env=env, quiet=True) as graph:
        comp = next(p.popen for p in graph.procs if p.name == C.NODE_COMPENSATOR)
        mon.wait_step(400)
        comp.send_signal(signal.SIGSTOP)
        t0 = time.monotonic()
        try:
            code, message = graph.wait(timeout=30)
            waited = time.monotonic() - t0
        finally:
            comp.send_signal(signal.SIGCONT)
    assert_no_orphan(tmp_path)
    assert code == 1
    node = message.split()[1]
    assert node in STALLED_INPUT, message
    assert message.startswith(f'node {node} stopped by its watchdog: WATCHDOG: no {STALLED_INPUT[node]} step '), message
    # Whichever watchdog fires first, it names the node that stopped, not the one it waits on.
    assert f'; the node that stopped: {C.NODE_COMPENSATOR} (' in message, message
    assert 1.9 <= waited <= 5.0, (waited, message)
    bag = read_run(graph.bag)
    fk.check_counts(bag.counts, cfg.n_steps)
    assert bag.duplicates == 0
    fk.assert_signals_match(engine(2.0).signals, bag.signals, bag.steps)
