"""The real node graph: separate processes in lockstep, a real bag, equality with the engine."""

from __future__ import annotations

import json
import re
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import graphkit as gk
import numpy as np
import pytest
from numpy.testing import assert_allclose

from rrsa_hil.bag.reader import metrics_of, read_run, read_trip
from rrsa_hil.config.scenario import load
from rrsa_hil.graph.fastdds import fastdds_profile
from rrsa_hil.graph.run import GraphRun
from rrsa_hil.sim.engine import LOOP_SIGNALS_HIL, ParamChange, run
from rrsa_hil.sim.metrics import METRIC_KEYS
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import ExitCode

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[3]
SCENARIOS = ROOT / 'src' / 'rrsa_hil' / 'rrsa_hil' / 'config' / 'scenarios'
SIGNALS_HIL = LOOP_SIGNALS_HIL
_param = gk.param


def _assert_signals_equal(engine: dict[str, np.ndarray], graph: dict[str, np.ndarray], names: tuple[str, ...]) -> None:
    for name in names:
        a, g = engine[name], graph[name]
        assert len(a) == len(g), name
        # 1e-9 relative to the signal's scale (signals cross zero).
        assert_allclose(g, a, rtol=1e-9, atol=1e-9 * float(np.max(np.abs(a))), err_msg=name)


#: The ways to run the graph: a process per node (the default), the loop nodes composed
#: in one process with the recorder in its own, and everything in one process.
#: rrsa param's waits for the graph and its services on a loaded machine, s.
SLOW = ('--timeout', '30', '--service-timeout', '20')
MODES = pytest.mark.parametrize('compose', [None, 'loop', 'all'], ids=['processes', 'composed', 'composed_with_recorder'])


def _log_of(compose: str | None, node: str) -> str:
    """The log a node writes into: its own, or the composed process's."""
    return node if compose is None else 'graph'


@pytest.mark.smoke
def test_a_one_second_graph_of_a_process_per_node_records_every_step_equal_to_the_engine(
    ros_env: dict[str, str], tmp_path: Path
) -> None:
    """The smoke run of ``scripts/test.sh --quick``: every per-step topic once per step, the signals
    and metrics of the bag those of the engine to 1e-9."""
    cfg = load('iso_b_70', {'duration': 1.0})
    with gk.start_run(cfg, tmp_path / 'run', ros_env) as graph:
        code, message = graph.wait(timeout=300)
    assert code == 0, message
    bag = read_run(graph.bag)
    n = cfg.n_steps
    for spec in C.topics_for_mode('hil', per_step=True):
        assert bag.counts[spec.name] == n, spec.name
    assert bag.duplicates == 0
    engine = run(cfg)
    _assert_signals_equal(engine.signals, bag.signals, SIGNALS_HIL)
    m_bag = metrics_of(bag, cfg.quarter_car.static_load, cfg.controller.current_limit, expected_steps=n)
    _assert_metrics_equal(engine.metrics, m_bag)
    assert m_bag['complete'] is True and m_bag['steps'] == n


@MODES
def test_hil_graph_changes_damping_mid_run_and_matches_the_engine(
    ros_env: dict[str, str], tmp_path: Path, compose: str | None
) -> None:
    # 2 s of simulated time: the parameter calls (~1 s each on a quiet machine, several on a loaded one;
    # the three sets at once, the get after them) must land before the run ends. A process per node
    # takes ~8 s of wall time; the composed loop runs faster than real time, so it is paced at a tenth
    # (20 s). The service timeout is raised for the same reason: a loaded machine, not a slow node.
    cfg = load('iso_b_70', {'duration': 2.0})
    rate = None if compose is None else 0.1
    with GraphRun(cfg, tmp_path / 'run', env=ros_env, quiet=True, compose=compose, rate=rate) as graph:
        gk.wait_started(graph.out / 'logs', C.NODE_BENCH_PLANT, _log_of(compose, C.NODE_BENCH_PLANT), alive=gk.graph_alive(graph))
        gk.wait_step(graph.out, 1, alive=gk.graph_alive(graph))  # under way: the change lands after step 0
        # The refused values may reach the node before or after 1500: either way the value stays 1500.
        with ThreadPoolExecutor(3) as pool:
            ok, bad, nan = pool.map(
                lambda v: _param(ros_env, 'set', '/bench_plant', 'damping', v, *SLOW), ['1500.0', '-5.0', 'nan']
            )
        got = _param(ros_env, 'get', '/bench_plant', 'damping', *SLOW)
        code, message = graph.wait(timeout=300)
    assert code == 0, message
    assert ok.returncode == 0 and 'Set parameter successful' in ok.stdout, ok.stdout + ok.stderr
    assert bad.returncode == 1 and 'damping' in bad.stderr, bad.stdout + bad.stderr
    assert nan.returncode == 1, nan.stdout + nan.stderr
    assert '1500.0' in got.stdout
    bag = read_run(graph.bag)
    n = cfg.n_steps
    for spec in C.topics_for_mode('hil', per_step=True):
        assert bag.counts[spec.name] == n, spec.name
    assert bag.duplicates == 0
    # Initial value at step 0, then the change at the step it took effect (mid-run).
    assert bag.damping_events[0] == (0, 1000.0, 1000.0)
    assert len(bag.damping_events) == 2
    k_change, value, previous = bag.damping_events[1]
    assert (value, previous) == (1500.0, 1000.0)
    assert 0 < k_change < n - 1
    engine = run(cfg, [ParamChange(k_change, 'bench_plant.damping', 1500.0)])
    assert engine.signals['damping'][k_change - 1] == 1000.0 and engine.signals['damping'][k_change] == 1500.0
    _assert_signals_equal(engine.signals, bag.signals, SIGNALS_HIL)
    m_bag = metrics_of(bag, cfg.quarter_car.static_load, cfg.controller.current_limit, expected_steps=n)
    _assert_metrics_equal(engine.metrics, m_bag)
    assert m_bag['complete'] is True and m_bag['trip'] is None and m_bag['steps'] == n


def _assert_metrics_equal(engine: dict[str, object], bag: dict[str, object]) -> None:
    for key in METRIC_KEYS:
        if isinstance(engine[key], float):
            assert_allclose(bag[key], engine[key], rtol=1e-9, err_msg=key)
        else:
            assert bag[key] == engine[key], key


@MODES
def test_a_tripped_hil_graph_stops_at_the_engines_step_and_matches_it(
    ros_env: dict[str, str], tmp_path: Path, compose: str | None
) -> None:
    # Uncompensated at 4000 Ns/m the bench trips (tracking) at 0.83 s: the trip step is the last
    # step of both, with the same signals, and no commanded current after the trip in the bag.
    cfg = load('iso_b_70', {'duration': 1.5, 'compensator.kind': 'none', 'bench_plant.damping': 4000.0})
    engine = run(cfg)
    trip = engine.trip
    assert trip is not None and trip.step < cfg.n_steps - 1
    with GraphRun(cfg, tmp_path / 'run', env=ros_env, quiet=True, compose=compose) as graph:
        code, message = graph.wait(timeout=300)
    assert code == ExitCode.TRIPPED, message
    assert 'node bench_plant tripped: TRIP: ' + trip.message in message, message
    bag = read_run(graph.bag)
    assert bag.steps == engine.steps == trip.step + 1
    for spec in C.topics_for_mode('hil', per_step=True):
        # No node computes a step after the trip (road_profile and quarter_car publish ahead).
        if spec.name in (C.TOPIC_KOLLMORGEN_CURRENT, C.TOPIC_MEASURED, C.TOPIC_LOAD_CELL):
            assert bag.counts[spec.name] == trip.step + 1, spec.name
    _assert_signals_equal(engine.signals, bag.signals, SIGNALS_HIL)
    found = read_trip(graph.bag)
    assert found == {'cause': trip.cause, 'step': trip.step, 'time': trip.time}
    m_bag = metrics_of(bag, cfg.quarter_car.static_load, cfg.controller.current_limit, 'thesis', cfg.n_steps, found)
    _assert_metrics_equal(engine.metrics, m_bag)
    assert m_bag['complete'] is False and m_bag['diverged'] is False and m_bag['trip'] == found
    assert m_bag['steps'] == trip.step + 1 and m_bag['duration_reached'] == pytest.approx(trip.time, rel=1e-12)


@pytest.mark.parametrize('compose', [None, 'all'], ids=['processes', 'composed_with_recorder'])
def test_vehicle_graph_with_skyhook_matches_the_engine(ros_env: dict[str, str], tmp_path: Path, compose: str | None) -> None:
    cfg = load('vehicle_iso_b_70', {'duration': 0.5, 'rrsa_controller.strategy': 'skyhook', 'rrsa_controller.c': 1200.0})
    with GraphRun(cfg, tmp_path / 'run', env=ros_env, quiet=True, compose=compose) as graph:
        code, message = graph.wait(timeout=300)
    assert code == 0, message
    bag = read_run(graph.bag)
    for spec in C.topics_for_mode('vehicle', per_step=True):
        assert bag.counts[spec.name] == cfg.n_steps, spec.name
    engine = run(cfg)
    _assert_signals_equal(
        engine.signals, bag.signals, ('acc_s', 'acc_u', 'tyre_force', 'force', 'p_mech', 'rrsa_current', 'zs', 'zu')
    )


def test_run_script_prints_the_bag_metrics_as_its_last_line(ros_env: dict[str, str], tmp_path: Path) -> None:
    """Called from another folder with a scenario file and --out relative to that folder."""
    out = tmp_path / 'run'
    scen = tmp_path / 'mine.yaml'
    scen.write_text((SCENARIOS / 'bump_30mm_50.yaml').read_text())
    proc = subprocess.run(
        ['bash', gk.RUN_GRAPH, 'mine.yaml', '--duration', '0.3', '--out', 'run'],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout.strip().splitlines()[-1])
    assert set(metrics) == set(METRIC_KEYS)
    cfg = load('bump_30mm_50', {'duration': 0.3})
    again = metrics_of(read_run(out / 'bag'), cfg.quarter_car.static_load, cfg.controller.current_limit)
    for key in METRIC_KEYS:
        if isinstance(again[key], float):
            assert_allclose(metrics[key], again[key], rtol=1e-12, err_msg=key)
    assert 'ROS_DOMAIN_ID=' in proc.stderr
    assert 'writer heartbeat 50 ms' in proc.stderr
    assert '<nanosec>50000000</nanosec>' in (out / 'logs' / 'fastdds.xml').read_text()


def test_run_gets_the_heartbeat_profile_only_when_the_environment_names_none(tmp_path: Path) -> None:
    env: dict[str, str] = {}
    path = fastdds_profile(env, tmp_path)
    assert path == tmp_path / 'fastdds.xml' and path.exists()
    assert env['FASTDDS_DEFAULT_PROFILES_FILE'] == env['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(path)
    own = {'FASTRTPS_DEFAULT_PROFILES_FILE': '/etc/lab.xml'}
    assert fastdds_profile(own, tmp_path / 'x') is None and own == {'FASTRTPS_DEFAULT_PROFILES_FILE': '/etc/lab.xml'}
    cyclone = {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}
    assert fastdds_profile(cyclone, tmp_path / 'y') is None and 'FASTDDS_DEFAULT_PROFILES_FILE' not in cyclone


def test_run_script_refuses_an_unknown_parameter_with_exit_code_2(tmp_path: Path) -> None:
    proc = subprocess.run(
        [
            'bash',
            gk.RUN_GRAPH,
            'iso_b_70',
            '--set',
            'bench_plant.dampin=3',
            '--out',
            str(tmp_path / 'x'),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert 'bench_plant.dampin' in proc.stderr and 'Traceback' not in proc.stderr


def test_a_node_whose_subscribers_never_come_says_which_ones_it_waits_for(ros_env: dict[str, str], tmp_path: Path) -> None:
    """road_profile with no reliable subscriber: a node named recorder that only has its sim-time
    TimeSource (best effort) on /clock does not count, nor does road_profile's own. It never
    starts and, after 5 s, logs the topics and subscriber counts it is missing."""
    exe = ROOT / 'install' / 'rrsa_qcm' / 'lib' / 'rrsa_qcm' / 'road_profile'
    fake = (
        'import rclpy; from rclpy.parameter import Parameter; rclpy.init(); '
        "n = rclpy.create_node('recorder', parameter_overrides=[Parameter('use_sim_time', value=True)]); "
        'rclpy.spin(n)'
    )
    log = tmp_path / 'road.log'
    with open(log, 'w') as fh:
        other = subprocess.Popen(
            [str(ROOT / '.venv' / 'bin' / 'python'), '-c', fake],
            env=ros_env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        proc = subprocess.Popen(
            [str(exe), '--ros-args', '-p', 'duration:=1.0'], env=ros_env, stdout=fh, stderr=subprocess.STDOUT, text=True
        )
        try:
            deadline = time.monotonic() + 40.0
            while 'waiting to start for' not in log.read_text() and time.monotonic() < deadline:
                time.sleep(0.2)
        finally:
            other.kill()  # a bare helper node: how it stops is not under test
            proc.terminate()
            for p in (proc, other):
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(timeout=10)
    out = log.read_text()
    assert re.search(r'waiting to start for \d+ s: ', out), out
    assert '/clock has 0 of 1 subscriber(s) (not yet: recorder)' in out, out
    assert '/road/profile has 0 of 2 subscriber(s)' in out, out
    assert 'starting' not in out, out


def test_recorder_ends_a_run_that_never_starts_although_diagnostics_keep_coming(ros_env: dict[str, str], tmp_path: Path) -> None:
    """road_profile without a quarter car never starts but sends /diagnostics every second; the
    recorder counts loop messages only, so it ends the run after its start timeout (exit 3)."""
    lib = ROOT / 'install'
    road = subprocess.Popen(
        [str(lib / 'rrsa_qcm' / 'lib' / 'rrsa_qcm' / 'road_profile'), '--ros-args', '-p', 'duration:=1.0'],
        env=ros_env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        t0 = time.monotonic()
        rec = subprocess.run(
            [
                str(lib / 'rrsa_hil' / 'lib' / 'rrsa_hil' / 'recorder'),
                '--ros-args',
                '-p',
                'duration:=1.0',
                '-p',
                f'bag:={tmp_path / "bag"}',
                '-p',
                'start_timeout:=4.0',
            ],
            env=ros_env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        wall = time.monotonic() - t0
    finally:
        road.terminate()
        road.wait(timeout=30)
    assert rec.returncode == 3, rec.stderr
    assert 'the run did not start: no loop message for 4.' in rec.stderr, rec.stderr
    assert 4.0 < wall < 20.0
    bag = read_run(tmp_path / 'bag')
    assert bag.counts.get('/diagnostics', 0) >= 2  # they arrived, and did not count as progress
