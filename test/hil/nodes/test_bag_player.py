"""bag_player: a recorded HIL run replayed onto its topics, recorded again, gives the same bag.

Every ROS test runs on a ROS_DOMAIN_ID of its own (conftest's ``ros_env``; the recorded run on the
module's, ``module_ros_env``) with localhost discovery, and stops every process it started.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import subprocess
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml
from rosbags.rosbag2 import Reader

from rrsa_hil.config.scenario import load
from rrsa_hil.graph.plan import ROOT
from rrsa_hil.graph.progress import bag_metrics
from rrsa_hil.graph.run import GraphRun
from rrsa_msgs_py import contract as C

# Multi-process timing on 2 shared cores, as in the fault suite: a failed test is run again up to twice.
pytestmark = [pytest.mark.ros, pytest.mark.slow]

LIB = ROOT / 'install' / 'rrsa_hil' / 'lib' / 'rrsa_hil'
PLAYER = LIB / 'bag_player'
RECORDER = LIB / 'recorder'
DURATION = 0.25
N = round(DURATION * C.STEP_HZ) + 1
PER_STEP = [t.name for t in C.topics_for_mode('hil', per_step=True)]


# ------------------------------------------------------------------------------------ helpers
class Procs:
    """Processes of one test, each in its own session; :meth:`stop` ends them all."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        logs.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, tuple[subprocess.Popen[bytes], Any]] = {}

    def start(self, name: str, cmd: list[str], env: dict[str, str]) -> subprocess.Popen[bytes]:
        log = open(self.logs / f'{name}.log', 'wb')  # noqa: SIM115 - closed in stop()
        p = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        self.procs[name] = (p, log)
        return p

    def log(self, name: str) -> str:
        self.procs[name][1].flush()
        return (self.logs / f'{name}.log').read_text(errors='replace')

    def wait(self, name: str, timeout: float) -> int:
        try:
            return self.procs[name][0].wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f'{name} did not exit within {timeout:g} s:\n{self.log(name)}')

    def interrupt(self, name: str) -> None:
        p = self.procs[name][0]
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)

    def stop(self) -> None:
        for p, _ in self.procs.values():
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGINT)
        deadline = time.monotonic() + 5.0
        for p, log in self.procs.values():
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait()
            log.close()


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    ps = Procs(tmp_path / 'logs')
    try:
        yield ps
    finally:
        ps.stop()


def player_cmd(tmp_path: Path, bag: Path, **params: Any) -> list[str]:
    """bag_player command line with its parameters in a params file (arrays stay typed)."""
    f = tmp_path / 'bag_player.yaml'
    f.write_text(yaml.safe_dump({'bag_player': {'ros__parameters': {'bag': str(bag), **params}}}))
    return [str(PLAYER), '--ros-args', '--params-file', str(f)]


def raw_messages(bag: Path) -> dict[str, list[tuple[int, bytes]]]:
    """topic -> [(bag time ns, CDR bytes)] in bag order."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with Reader(bag) as reader:
        for conn in reader.connections:
            out.setdefault(conn.topic, [])
        for conn, t, raw in reader.messages():
            out[conn.topic].append((t, bytes(raw)))
    return out


def parameter_event_node(buf: bytes) -> str:
    from rcl_interfaces.msg import ParameterEvent
    from rclpy.serialization import deserialize_message

    return str(deserialize_message(buf, ParameterEvent).node)


@dataclass
class Received:
    t: float  # wall time of arrival (monotonic s)
    buf: bytes


class Probe:
    """An in-process rclpy node (own context) subscribed raw to ``topics`` with the contract's QoS."""

    def __init__(self, env: dict[str, str], topics: list[str], monkeypatch: pytest.MonkeyPatch) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        self.ctx = Context()
        rclpy.init(args=[], context=self.ctx, domain_id=int(env['ROS_DOMAIN_ID']))
        self.node = rclpy.create_node('bag_player_probe', context=self.ctx)
        self.got: dict[str, list[Received]] = {t: [] for t in topics}
        for topic in topics:
            spec = C.topic(topic)
            self.node.create_subscription(spec.msg_class, topic, self._on(topic), C.qos_profile(spec.qos_spec), raw=True)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        #: topics the player was seen publishing (graph introspection while it runs).
        self.player_topics: set[str] = set()

    def _on(self, topic: str) -> Callable[[bytes], None]:
        box = self.got[topic]
        return lambda buf: box.append(Received(time.monotonic(), buf))

    def spin_until(self, done: Callable[[], bool], timeout: float, what: str) -> None:
        t0 = time.monotonic()
        while not done():
            if time.monotonic() - t0 > timeout:
                counts = {t: len(v) for t, v in self.got.items()}
                pytest.fail(f'probe: {what} not reached within {timeout:g} s; received {counts}')
            self.ex.spin_once(timeout_sec=0.01)
            self._introspect()

    def take_all(self, expected: dict[str, int], timeout: float = 60.0) -> None:
        """Spin until ``expected`` counts arrived (delivered is not yet taken), then 0.3 s more."""
        self.spin_until(lambda: all(len(self.got[t]) >= n for t, n in expected.items()), timeout, f'counts {expected}')
        self.spin_for(0.3)

    def spin_for(self, seconds: float) -> None:
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            self.ex.spin_once(timeout_sec=0.01)

    def _introspect(self) -> None:
        try:
            pubs = self.node.get_publisher_names_and_types_by_node('bag_player', '/')
        except Exception:  # noqa: BLE001 - the player is not discovered yet (or gone)
            return
        self.player_topics.update(name for name, _ in pubs)

    def steps(self, topic: str) -> list[int]:
        dec = C.CODECS[topic].decode
        return [dec(r.buf)[0] for r in self.got[topic]]

    def close(self) -> None:
        self.ex.shutdown(timeout_sec=0.0)
        self.node.destroy_node()
        self.ctx.try_shutdown()


@pytest.fixture
def probe_factory(monkeypatch: pytest.MonkeyPatch) -> Iterator[Callable[[dict[str, str], list[str]], Probe]]:
    made: list[Probe] = []

    def make(env: dict[str, str], topics: list[str]) -> Probe:
        p = Probe(env, topics, monkeypatch)
        made.append(p)
        return p

    try:
        yield make
    finally:
        for p in made:
            p.close()


@pytest.fixture(scope='module')
def original(module_ros_env: dict[str, str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 0.25 s iso_b_70 HIL run recorded by the graph (the bag, with rrsa_params.yaml inside)."""
    out = tmp_path_factory.mktemp('original')
    cfg = load('iso_b_70', {'duration': DURATION})
    with GraphRun(cfg, out, env=module_ros_env, quiet=True) as run:
        code, message = run.wait(300)
    assert code == 0, message
    assert (out / 'bag' / 'rrsa_params.yaml').is_file()
    return out / 'bag'


# -------------------------------------------------------------------------------------- tests
def test_a_recording_of_the_replay_has_the_same_messages_and_metrics_as_the_original(
    ros_env: dict[str, str], original: Path, tmp_path: Path, procs: Procs
) -> None:
    new = tmp_path / 'replayed'
    env = ros_env
    procs.start(
        'recorder',
        [
            str(RECORDER),
            '--ros-args',
            '-p',
            'mode:=hil',
            '-p',
            f'duration:={DURATION}',
            '-p',
            f'bag:={new}',
            '-p',
            'stall_timeout:=20.0',
        ],
        env,
    )
    procs.start('bag_player', player_cmd(tmp_path, original, rate=0.0, wait_for_subscribers=1), env)
    rc = procs.wait('recorder', 120)
    assert rc == 0, procs.log('recorder')
    assert procs.wait('bag_player', 60) == 0, procs.log('bag_player')
    shutil.copy(original / 'rrsa_params.yaml', new / 'rrsa_params.yaml')

    before, after = raw_messages(original), raw_messages(new)
    assert set(after) == set(before)
    # Per-step topics and the latched damping: exactly the original messages, bytes and bag times.
    for topic in [*PER_STEP, C.TOPIC_DAMPING]:
        assert len(after[topic]) == len(before[topic]), topic
        assert after[topic] == before[topic], topic
    assert all(len(before[t]) == N for t in PER_STEP)
    # /diagnostics and /parameter_events also carry the live recorder's and player's own messages,
    # and the recorder stops at the last step: every original one stamped before it is there
    # (up to the transport's padding of the CDR payload to 4 bytes).
    last = before[C.TOPIC_CLOCK][-1][0]
    for topic in (C.TOPIC_DIAGNOSTICS, C.TOPIC_PARAMETER_EVENTS):
        early = Counter((t, b.rstrip(b'\0')) for t, b in before[topic] if t < last)
        assert not early - Counter((t, b.rstrip(b'\0')) for t, b in after[topic]), topic
    assert before[C.TOPIC_DIAGNOSTICS]

    cfg = load('iso_b_70', {'duration': DURATION})
    m0, m1 = bag_metrics(original, cfg), bag_metrics(new, cfg)
    assert set(m1) == set(m0)
    for key, v0 in m0.items():
        v1 = m1[key]
        if isinstance(v0, float) and math.isfinite(v0):
            assert v1 == pytest.approx(v0, rel=1e-12, abs=1e-300), key
        else:
            assert v1 == v0, key
    log = procs.log('bag_player')
    assert 'pass 1: ' in log and 'end of bag' in log


@pytest.mark.parametrize('clock', [False, True], ids=['without_clock', 'with_clock'])
def test_a_replay_restricted_to_two_topics_publishes_only_those(
    ros_env: dict[str, str], original: Path, tmp_path: Path, procs: Procs, probe_factory: Callable[..., Probe], clock: bool
) -> None:
    chosen = [C.TOPIC_MEASURED, C.TOPIC_LOAD_CELL]
    before = raw_messages(original)
    env = ros_env
    probe = probe_factory(env, list(before))
    player = procs.start(
        'bag_player', player_cmd(tmp_path, original, rate=0.0, topics=chosen, clock=clock, wait_for_subscribers=1), env
    )
    probe.spin_until(lambda: player.poll() is not None, 60, 'end of the player')
    assert player.returncode == 0, procs.log('bag_player')
    probe.take_all({t: N for t in chosen} | ({C.TOPIC_CLOCK: N} if clock else {}))
    for topic in chosen:
        assert [r.buf for r in probe.got[topic]] == [b for _, b in before[topic]], topic
    expected = set(chosen) | ({C.TOPIC_CLOCK} if clock else set())
    events = probe.got.pop(C.TOPIC_PARAMETER_EVENTS)
    silent = {t: len(v) for t, v in probe.got.items() if v and t not in expected}
    assert silent == {}, silent
    # Parameter events: only the player's own (its declarations), none replayed from the bag.
    assert {parameter_event_node(r.buf) for r in events} <= {'/bag_player'}
    assert {parameter_event_node(b) for _, b in before[C.TOPIC_PARAMETER_EVENTS]}.isdisjoint({'/bag_player'})
    # The player's only other publishers are rclpy's own (parameter events, rosout).
    assert probe.player_topics - expected <= {C.TOPIC_PARAMETER_EVENTS, '/rosout'}
    assert expected <= probe.player_topics
    if clock:
        # /clock from the bag time: one per step, the step's time, in order.
        assert probe.steps(C.TOPIC_CLOCK) == list(range(N))
    else:
        assert probe.got[C.TOPIC_CLOCK] == []


def test_start_offset_skips_the_steps_before_it(
    ros_env: dict[str, str], original: Path, tmp_path: Path, procs: Procs, probe_factory: Callable[..., Probe]
) -> None:
    offset = 0.1  # s of bag time: steps 0..399 skipped
    skip = round(offset * C.STEP_HZ)
    env = ros_env
    probe = probe_factory(env, list(raw_messages(original)))  # every replayed topic has a subscriber
    player = procs.start('bag_player', player_cmd(tmp_path, original, rate=0.0, start_offset=offset, wait_for_subscribers=1), env)
    probe.spin_until(lambda: player.poll() is not None, 60, 'end of the player')
    assert player.returncode == 0, procs.log('bag_player')
    probe.take_all({t: N - skip for t in PER_STEP})
    for topic in PER_STEP:
        assert probe.steps(topic) == list(range(skip, N)), topic
    assert probe.got[C.TOPIC_DAMPING] == []  # its only event acts from step 0


def test_rate_paces_the_replay_on_bag_time(
    ros_env: dict[str, str], original: Path, tmp_path: Path, procs: Procs, probe_factory: Callable[..., Probe]
) -> None:
    rate = 0.25  # 0.25 s of bag time in 1 s of wall time
    env = ros_env
    probe = probe_factory(env, [C.TOPIC_MEASURED])
    player = procs.start(
        'bag_player', player_cmd(tmp_path, original, rate=rate, topics=[C.TOPIC_MEASURED], wait_for_subscribers=1), env
    )
    probe.spin_until(lambda: player.poll() is not None, 60, 'end of the player')
    assert player.returncode == 0, procs.log('bag_player')
    probe.take_all({C.TOPIC_MEASURED: N})
    got = probe.got[C.TOPIC_MEASURED]
    assert probe.steps(C.TOPIC_MEASURED) == list(range(N))
    span = got[-1].t - got[0].t
    assert 0.9 * DURATION / rate < span < 2.0 * DURATION / rate, span
    for k in (N // 4, N // 2, 3 * N // 4):  # spread over the bag's time, not a burst
        assert got[k].t - got[0].t == pytest.approx(k / C.STEP_HZ / rate, abs=0.25), k
    # The player's own account: 0.25 x real time, on schedule.
    line = next(x for x in procs.log('bag_player').splitlines() if 'pass 1: ' in x)
    speed = float(line.split(' wall: ')[1].split(' x real time')[0])
    assert speed == pytest.approx(rate, rel=0.05), line


def test_loop_replays_the_bag_again_from_the_start_until_stopped(
    ros_env: dict[str, str], original: Path, tmp_path: Path, procs: Procs, probe_factory: Callable[..., Probe]
) -> None:
    env = ros_env
    probe = probe_factory(env, [C.TOPIC_MEASURED])
    player = procs.start(
        'bag_player',
        player_cmd(tmp_path, original, rate=0.0, loop=True, topics=[C.TOPIC_MEASURED], wait_for_subscribers=1),
        env,
    )
    probe.spin_until(lambda: len(probe.got[C.TOPIC_MEASURED]) >= 2 * N + 10, 60, 'two passes')
    assert player.poll() is None, procs.log('bag_player')  # still looping
    procs.interrupt('bag_player')
    assert procs.wait('bag_player', 15) == 130, procs.log('bag_player')
    steps = probe.steps(C.TOPIC_MEASURED)
    assert steps[: 2 * N + 10] == [*range(N), *range(N), *range(10)]
    assert 'pass 2: ' in procs.log('bag_player')


def test_bad_parameters_exit_with_code_2_and_say_why(ros_env: dict[str, str], original: Path, tmp_path: Path) -> None:
    cases = [
        ({'topics': ['/no/such/topic']}, '/no/such/topic not in'),
        ({'rate': -1.0}, 'rate'),
        ({'bag': str(tmp_path / 'missing')}, 'no rosbag2 bag'),
    ]
    env = ros_env
    for params, text in cases:
        bag = Path(params.pop('bag', original))
        proc = subprocess.run(player_cmd(tmp_path, bag, **params), env=env, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, (params, proc.stdout, proc.stderr)
        assert text in proc.stderr, (params, proc.stderr)
    proc = subprocess.run(
        [str(PLAYER), '--ros-args', '-p', f'bag:={original}', '-p', 'rate:=0'],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and 'rate:=0.0' in proc.stderr, proc.stderr
