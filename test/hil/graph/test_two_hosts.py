"""The graph across two hosts: two network namespaces joined by a veth pair, one launcher in each.

The bench side (``run_graph.sh --nodes bench_plant``) runs in one namespace, the vehicle side and
the recorder in the other, each with ``--peers`` naming the other's address and the same
``--domain``. The namespaces have their own network stacks: 127.0.0.1 of one is not the other's,
and their private addresses (10.213.13.1 and .2) exist only inside them, so nothing of the test
leaves this machine and the two launchers can only meet over the veth, through ROS_STATIC_PEERS.

Shared memory: both namespaces see the same /dev/shm, and Fast DDS uses shared memory between
participants on one host, so the run could pass without a byte on the network. What keeps the
test honest, checked in Fast DDS 2.14.5 (the Jazzy wheels') and rmw_fastrtps (jazzy):

* ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4`` would not force UDP here: Fast DDS reads it only when the
  participant uses its builtin transports (RTPSParticipantImpl.cpp), and rmw_fastrtps with
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (what ``--peers`` keeps) turns those off and installs
  shared memory + UDPv4 itself (rmw_fastrtps_shared_cpp/src/participant.cpp). Seen on this machine:
  with it and LOCALHOST a node still opens its shared-memory port (``/dev/shm/fastrtps_port*``); with
  SUBNET it does not. So it is not set.
* Fast DDS uses a peer's shared-memory locators only when they carry this host's id
  (``SHMLocator::is_shm_and_from_this_host``), and the host id is a hash of the host's IPv4
  interface addresses, loopback excluded (``utils/Host.hpp``): 10.213.13.1 in one namespace,
  10.213.13.2 in the other, so the two sides are two hosts to it and talk UDP over the veth.
* The test checks that they did: the veth carried more bytes than the run's loop messages need
  (discovery alone is a few tens of kB), see :func:`_veth_bytes`.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import graphkit as gk
import pytest
from test_graph import SIGNALS_HIL, _assert_metrics_equal, _assert_signals_equal  # this folder (pytest's rootdir-relative import)

from rrsa_hil.bag.reader import metrics_of, read_run, read_trip
from rrsa_hil.config.scenario import load
from rrsa_hil.graph.run import GraphRun
from rrsa_hil.sim.engine import ParamChange, run
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import ExitCode

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[3]
RUN_GRAPH, RRSA = gk.RUN_GRAPH, gk.RRSA
#: The vehicle side of a HIL run: everything but the bench, the recorder included.
VEHICLE_SIDE = ','.join(
    n for n in (C.NODE_ROAD_PROFILE, C.NODE_QUARTER_CAR, C.NODE_COMPENSATOR, C.NODE_POWER_MONITOR, C.NODE_RECORDER)
)
#: Bytes of one step's loop messages at least (13 per-step topics of > 60 bytes of CDR each): the
#: veth must carry far more than discovery does (participant announcements every 100 ms: ~20 kB/s).
MIN_BYTES_PER_STEP = 100


@dataclass(frozen=True)
class Hosts:
    """Two network namespaces joined by a veth pair (each end ``veth0``)."""

    bench: str
    vehicle: str
    bench_addr: str = '10.213.13.1'
    vehicle_addr: str = '10.213.13.2'

    def exec(self, ns: str) -> list[str]:
        """The command prefix that runs a command inside namespace ``ns``."""
        return ['ip', 'netns', 'exec', ns]


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(['ip', *args], capture_output=True, text=True, timeout=30, check=False)


def _namespaces() -> list[str]:
    return [line.split()[0] for line in _ip('netns', 'list').stdout.splitlines() if line.strip()]


def _kill_inside(ns: str) -> None:
    """SIGKILL whatever still runs in ``ns`` (only processes this test started can be there)."""
    for pid in _ip('netns', 'pids', ns).stdout.split():
        with contextlib.suppress(ProcessLookupError, ValueError):
            os.kill(int(pid), signal.SIGKILL)


@pytest.fixture
def hosts() -> Iterator[Hosts]:
    """Two namespaces with unique names, removed afterwards (also when the test fails), checked gone."""
    if shutil.which('ip') is None:
        pytest.skip('no iproute2 (ip): cannot make network namespaces')
    tag = f'{os.getpid()}_{uuid.uuid4().hex[:6]}'
    h = Hosts(f'rrsa_a_{tag}', f'rrsa_b_{tag}')
    made = _ip('netns', 'add', h.bench)
    if made.returncode != 0:
        pytest.skip(f'cannot make a network namespace (needs root and iproute2): {made.stderr.strip() or made.returncode}')
    try:
        steps = [
            ('netns', 'add', h.vehicle),
            # Both ends made inside the namespaces: their names need not be unique on this machine.
            ('-n', h.bench, 'link', 'add', 'veth0', 'type', 'veth', 'peer', 'name', 'veth0', 'netns', h.vehicle),
            ('-n', h.bench, 'addr', 'add', f'{h.bench_addr}/24', 'dev', 'veth0'),
            ('-n', h.vehicle, 'addr', 'add', f'{h.vehicle_addr}/24', 'dev', 'veth0'),
            ('-n', h.bench, 'link', 'set', 'lo', 'up'),
            ('-n', h.vehicle, 'link', 'set', 'lo', 'up'),
            ('-n', h.bench, 'link', 'set', 'veth0', 'up'),
            ('-n', h.vehicle, 'link', 'set', 'veth0', 'up'),
        ]
        for args in steps:
            r = _ip(*args)
            assert r.returncode == 0, f'ip {" ".join(args)}: {r.stderr}'
        ping = subprocess.run(
            [*h.exec(h.bench), 'ping', '-c', '1', '-W', '5', h.vehicle_addr], capture_output=True, text=True, timeout=30
        )
        if ping.returncode != 0 and shutil.which('ping') is not None:
            pytest.fail(f'the veth pair does not carry packets: {ping.stdout}{ping.stderr}')
        yield h
    finally:
        for ns in (h.bench, h.vehicle):
            if ns in _namespaces():
                _kill_inside(ns)
                _ip('netns', 'del', ns)
        left = [ns for ns in (h.bench, h.vehicle) if ns in _namespaces()]
        assert not left, f'network namespaces left behind: {left}'


def _cmdline(pid: int) -> list[str]:
    """The command line of ``pid`` ([] if it is gone)."""
    try:
        return Path(f'/proc/{pid}/cmdline').read_bytes().decode(errors='replace').split('\0')
    except OSError:
        return []


def _start_times(logs: list[Path]) -> dict[str, float]:
    """node -> wall time (s, the ROS log stamp) of its 'starting' line (its start gate opened)."""
    found: dict[str, float] = {}
    for log in logs:
        for line in log.read_text(errors='replace').splitlines():
            m = re.match(r'\[INFO\] \[(\d+\.\d+)\] \[(\w+)\]: .* steps: starting', line)
            if m:
                found[m.group(2)] = float(m.group(1))
    return found


def _veth_bytes(ns: str) -> int:
    """Bytes sent plus received on ``veth0`` of namespace ``ns`` so far."""
    stats = json.loads(_ip('-n', ns, '-s', '-j', 'link', 'show', 'veth0').stdout)[0]['stats64']
    return int(stats['rx']['bytes']) + int(stats['tx']['bytes'])


def _side(
    hosts: Hosts, ns: str, nodes: str, peer: str, out: Path, env: dict[str, str], duration: float, extra: Sequence[str] = ()
) -> subprocess.Popen[str]:
    """One host's launcher, inside namespace ``ns``, discovering ``peer`` only."""
    cmd = [
        *hosts.exec(ns),
        'bash',
        RUN_GRAPH,
        'iso_b_70',
        '--duration',
        str(duration),
        '--nodes',
        nodes,
        '--peers',
        peer,
        '--domain',
        env['ROS_DOMAIN_ID'],
        '--out',
        str(out),
        '--no-plots',
        *extra,
    ]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(procs: list[subprocess.Popen[str]], timeout: float) -> list[tuple[int, str, str]]:
    """(exit code, stdout, stderr) of each launcher; any still running after ``timeout`` is killed."""
    out: list[tuple[int, str, str]] = []
    deadline = time.monotonic() + timeout
    for p in procs:
        try:
            so, se = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.send_signal(signal.SIGTERM)
            so, se = p.communicate(timeout=60)
        out.append((p.returncode, so, se))
    return out


def test_bench_and_vehicle_on_two_hosts_record_the_single_host_run(hosts: Hosts, ros_env: dict[str, str], tmp_path: Path) -> None:
    """Bench on host A, the rest and the recorder on host B; a damping change from a third process
    on host B (the bench is across the split) mid-run: the bag equals the engine with that change
    at the recorded step (= the single-host run, test_graph.py) to 1e-9."""
    duration = 2.0
    cfg = load('iso_b_70', {'duration': duration})
    veth0 = _veth_bytes(hosts.vehicle)
    t0 = time.monotonic()
    bench = _side(hosts, hosts.bench, C.NODE_BENCH_PLANT, hosts.vehicle_addr, tmp_path / 'a', ros_env, duration)
    vehicle = _side(hosts, hosts.vehicle, VEHICLE_SIDE, hosts.bench_addr, tmp_path / 'b', ros_env, duration)
    procs = [bench, vehicle]
    try:
        gk.wait_started(tmp_path / 'a' / 'logs', C.NODE_BENCH_PLANT, alive=gk.procs_alive(procs))
        gk.wait_step(tmp_path / 'b', 1, alive=gk.procs_alive(procs))  # under way: the change lands after step 0
        # `ros2 param set` from a third process on the vehicle's host: it reaches the bench over the veth.
        third = {**ros_env, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_STATIC_PEERS': hosts.bench_addr}
        ok = subprocess.run(
            [*hosts.exec(hosts.vehicle), RRSA, 'param', 'set', '/bench_plant', 'damping', '1500.0'],
            env=third,
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        (rc_a, _, err_a), (rc_b, so_b, err_b) = _finish(procs, timeout=150)
    wall = time.monotonic() - t0
    assert ok.returncode == 0 and 'Set parameter successful' in ok.stdout, ok.stdout + ok.stderr
    assert rc_b == 0, err_b
    assert rc_a == 0, err_a
    assert 'ran part of the graph on this host (bench_plant)' in err_a and 'the bag is on the other host' in err_a, err_a
    assert not (tmp_path / 'a' / 'bag').exists()
    assert 'static peers 10.213.13.1' in err_b and 'discovery LOCALHOST' in err_b, err_b
    # The loop went over the network, not through the shared /dev/shm (see the module docstring).
    carried = _veth_bytes(hosts.vehicle) - veth0
    assert carried > MIN_BYTES_PER_STEP * cfg.n_steps, carried

    bag = read_run(tmp_path / 'b' / 'bag')
    n = cfg.n_steps
    for spec in C.topics_for_mode('hil', per_step=True):
        assert bag.counts[spec.name] == n, spec.name
    assert bag.duplicates == 0
    assert bag.damping_events[0] == (0, 1000.0, 1000.0)
    assert len(bag.damping_events) == 2, bag.damping_events
    k_change, value, previous = bag.damping_events[1]
    assert (value, previous) == (1500.0, 1000.0)
    assert 0 < k_change < n - 1
    engine = run(cfg, [ParamChange(k_change, 'bench_plant.damping', 1500.0)])
    _assert_signals_equal(engine.signals, bag.signals, SIGNALS_HIL)
    m_bag = metrics_of(bag, cfg.quarter_car.static_load, cfg.controller.current_limit, expected_steps=n)
    _assert_metrics_equal(engine.metrics, m_bag)
    metrics = json.loads(so_b.strip().splitlines()[-1])
    assert metrics['complete'] is True and metrics['steps'] == n
    # The start gates (remote subscribers count as local ones): every loop node of both hosts started,
    # and step 0 of every topic is in the bag (the counts above).
    started = _start_times([*(tmp_path / 'a' / 'logs').glob('*.log'), *(tmp_path / 'b' / 'logs').glob('*.log')])
    loop = [x for x in VEHICLE_SIDE.split(',') if x != C.NODE_RECORDER] + [C.NODE_BENCH_PLANT]
    assert sorted(started) == sorted(loop), started
    spread = max(started.values()) - min(started.values())
    assert spread < 10.0, started

    # Speed (reported, not asserted): the same run on one host.
    two = json.loads(gk.stats_file(tmp_path / 'b').read_text())
    with GraphRun(cfg, tmp_path / 'one', env=ros_env, quiet=True) as single:
        code, message = single.wait(timeout=300)
    assert code == 0, message
    one = json.loads(gk.stats_file(tmp_path / 'one').read_text())
    print(f'\n[two hosts] start gates opened within {spread:.2f} s of each other on the two hosts')
    print(
        f'[two hosts] {two["steps_per_second"]:.0f} steps/s over the veth ({carried / 1e6:.1f} MB; '
        f'launchers {wall:.1f} s wall) vs {one["steps_per_second"]:.0f} steps/s on one host ({n} steps)'
    )


def test_the_vehicle_side_names_the_bench_that_vanished_and_exits_non_zero(
    hosts: Hosts, ros_env: dict[str, str], tmp_path: Path
) -> None:
    """SIGKILL of the bench's node on host A mid-run: host B's launcher names it and exits 1 within
    seconds (its nodes' watchdog, 2 s, then a look at the domain), with the bag closed."""
    duration = 30.0  # longer than the test waits: the run must end because of the kill
    bench = _side(hosts, hosts.bench, C.NODE_BENCH_PLANT, hosts.vehicle_addr, tmp_path / 'a', ros_env, duration)
    vehicle = _side(hosts, hosts.vehicle, VEHICLE_SIDE, hosts.bench_addr, tmp_path / 'b', ros_env, duration)
    procs = [bench, vehicle]
    try:
        gk.wait_started(tmp_path / 'a' / 'logs', C.NODE_BENCH_PLANT, alive=gk.procs_alive(procs))
        gk.wait_step(tmp_path / 'b', 501, alive=gk.procs_alive(procs))
        victim = [
            int(pid)
            for pid in _ip('netns', 'pids', hosts.bench).stdout.split()
            if any(a.endswith('/bench_plant') for a in _cmdline(int(pid)))
        ]
        assert len(victim) == 1, victim
        os.kill(victim[0], signal.SIGKILL)
        t_kill = time.monotonic()
        rc_b = vehicle.wait(timeout=60)
        took = time.monotonic() - t_kill
    finally:
        (rc_a, _, err_a), (_, _, err_b) = _finish(procs, timeout=60)
    print(f'\n[two hosts] bench killed; the vehicle side ended {took:.1f} s later (exit {rc_b}):')
    print('\n'.join(line for line in err_b.splitlines() if 'vanished' in line or 'steps of' in line))
    assert rc_b == 1, err_b
    assert '[graph] remote node bench_plant (other host) vanished at step ' in err_b, err_b
    assert took < 20.0, took
    assert rc_a == 1 and 'node bench_plant was killed (SIGKILL)' in err_a, err_a
    bag = read_run(tmp_path / 'b' / 'bag')  # closed by the recorder: readable
    assert 500 < bag.steps < cfg_steps(duration)


def cfg_steps(duration: float) -> int:
    return load('iso_b_70', {'duration': duration}).n_steps


def test_run_script_refuses_bad_node_names_and_a_split_run_without_a_domain(tmp_path: Path) -> None:
    """No namespaces needed: refused before anything starts (exit 2, nothing created)."""
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}

    def run_script(*args: str) -> subprocess.CompletedProcess[str]:
        cmd = ['bash', RUN_GRAPH, 'iso_b_70', '--out', str(tmp_path / 'x'), *args]
        return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60, check=False)

    bad = run_script('--nodes', 'bench_plant,bench', '--domain', '7')
    assert bad.returncode == 2, bad.stderr
    assert "unknown node 'bench'" in bad.stderr and 'bench_plant, compensator, quarter_car, road_profile' in bad.stderr
    vehicle_only = run_script('--nodes', 'compensator', '--mode', 'vehicle', '--domain', '7')
    assert vehicle_only.returncode == 2 and "unknown node 'compensator'" in vehicle_only.stderr, vehicle_only.stderr
    assert 'rrsa_controller' in vehicle_only.stderr
    no_domain = run_script('--nodes', 'bench_plant', '--peers', '10.213.13.2')
    assert no_domain.returncode == 2 and '--domain N' in no_domain.stderr and 'ROS_DOMAIN_ID' in no_domain.stderr
    peers_only = run_script('--peers', '10.213.13.2')
    assert peers_only.returncode == 2 and '--domain N' in peers_only.stderr, peers_only.stderr
    composed = run_script('--nodes', 'bench_plant', '--compose', '--domain', '7')
    assert composed.returncode == 2 and '--compose cannot be combined with --nodes' in composed.stderr
    unknown_peer = run_script('--peers', 'no-such-host.invalid', '--domain', '7')
    assert unknown_peer.returncode == 2 and "cannot resolve 'no-such-host.invalid'" in unknown_peer.stderr
    assert not (tmp_path / 'x').exists()


def test_a_trip_of_the_bench_on_the_other_host_ends_both_sides_with_the_trip_code(
    hosts: Hosts, ros_env: dict[str, str], tmp_path: Path
) -> None:
    """Uncompensated at 4000 Ns/m the bench trips at 0.83 s (test_graph.py's tripped run): the bench
    side exits 4 naming the trip; the vehicle side names the remote bench, finds its trip in the
    bag and exits 4 too; the bag equals the engine's tripped run to 1e-9."""
    sets = ['--set', 'compensator.kind=none', '--set', 'bench_plant.damping=4000.0']
    cfg = load('iso_b_70', {'duration': 1.5, 'compensator.kind': 'none', 'bench_plant.damping': 4000.0})
    engine = run(cfg)
    trip = engine.trip
    assert trip is not None
    bench = _side(hosts, hosts.bench, C.NODE_BENCH_PLANT, hosts.vehicle_addr, tmp_path / 'a', ros_env, 1.5, sets)
    vehicle = _side(hosts, hosts.vehicle, VEHICLE_SIDE, hosts.bench_addr, tmp_path / 'b', ros_env, 1.5, sets)
    (rc_a, _, err_a), (rc_b, _, err_b) = _finish([bench, vehicle], timeout=150)
    assert rc_a == ExitCode.TRIPPED and 'node bench_plant tripped: TRIP: ' + trip.message in err_a, err_a
    assert rc_b == ExitCode.TRIPPED, err_b
    assert 'remote node bench_plant (other host) vanished at step ' in err_b, err_b
    assert f'remote node bench_plant (other host) tripped at step {trip.step}: {trip.cause}' in err_b, err_b
    bag = read_run(tmp_path / 'b' / 'bag')
    assert bag.steps == engine.steps == trip.step + 1
    _assert_signals_equal(engine.signals, bag.signals, SIGNALS_HIL)
    assert read_trip(tmp_path / 'b' / 'bag') == {'cause': trip.cause, 'step': trip.step, 'time': trip.time}


def test_discovery_stays_local_unless_asked_and_an_explicit_localhost_wins_over_the_environment() -> None:
    from rrsa_hil.graph.domain import set_discovery

    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    set_discovery(env)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'  # as the environment has it
    set_discovery(env, discovery='localhost')
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    env2: dict[str, str] = {}
    set_discovery(env2, peers=('10.0.0.2', '10.0.0.3'))
    assert env2 == {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_STATIC_PEERS': '10.0.0.2;10.0.0.3'}
