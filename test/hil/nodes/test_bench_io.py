"""bench_io against the bench emulator: real processes on localhost UDP, the lifecycle through its
standard services (as ``ros2 lifecycle`` calls them), the loop closed by a stand-in compensator in
the test (a PID-like law on the measured rotation), checked against the bench plant stepped in-process.
"""

from __future__ import annotations

import json
import math
import random
import re
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import graphkit as gk
import pytest
from numpy.testing import assert_allclose

from rrsa_bench_sim import benchlink as bl
from rrsa_bench_sim.bench import BenchParams, BenchPlant
from rrsa_bench_sim.emulator import read_log
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.timebase import DT

pytestmark = pytest.mark.ros

BENCH_IO = str(gk.ROOT / 'install' / 'rrsa_bench_sim' / 'lib' / 'rrsa_bench_sim' / 'bench_io')


def law(k: int, theta: float) -> float:
    """The stand-in compensator: a proportional law (error in degrees) on a 5 Hz sine reference, A."""
    ref = 0.02 * math.sin(2 * math.pi * 5.0 * k * DT)
    return max(-90.0, min(90.0, 3.0 * (ref - theta) * 180.0 / math.pi))


@contextmanager
def emulator(
    tmp: Path, rate: float, lockstep: bool = True, fault_ms: float = 4.0
) -> Iterator[tuple[subprocess.Popen[bytes], int, Path]]:
    """``rrsa bench-emulator`` on a free port; (process, port, log path). ``fault_ms``: its drive
    fault time, emulator ms (tests not about the fault take a long one: a loaded machine stalls
    the test's stand-in compensator for tens of ms)."""
    log = tmp / 'emulator.csv'
    err = tmp / 'emulator.err'
    cmd = [gk.PYTHON, '-m', 'rrsa_hil.cli.main', 'bench-emulator', '--port', '0', '--rate', str(rate), '--log', str(log)]
    cmd += ['--fault-time', str(fault_ms)]
    if lockstep:
        cmd.append('--lockstep-check')
    with err.open('wb') as ef:
        p = subprocess.Popen(cmd, stderr=ef, start_new_session=True)
    try:
        gk.wait_log(err, 'listening on', timeout=60.0, alive=gk.procs_alive([p]))
        port = int(re.search(r'listening on 127\.0\.0\.1:(\d+)', err.read_text()).group(1))  # type: ignore[union-attr]
        yield p, port, log
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@contextmanager
def bench_io(tmp: Path, env: dict[str, str], port: int, duration: float, **params: Any) -> Iterator[subprocess.Popen[bytes]]:
    args = {'bench': f'udp://127.0.0.1:{port}', 'duration': duration, 'measured_subscribers': 1, 'load_cell_subscribers': 0}
    args.update(params)
    ros_args = [a for k, v in args.items() for a in ('-p', f'{k}:={json.dumps(v) if isinstance(v, bool) else v}')]
    with (tmp / 'bench_io.err').open('wb') as ef:
        p = subprocess.Popen([BENCH_IO, '--ros-args', *ros_args], stderr=ef, stdout=ef, env=env, start_new_session=True)
    try:
        yield p
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def summary(tmp: Path) -> dict[str, Any]:
    """bench_io's closing line (JSON)."""
    text = (tmp / 'bench_io.err').read_text()
    lines = [ln for ln in text.splitlines() if ln.startswith('bench_io: {')]
    assert lines, f'no summary in the bench_io log:\n{text[-3000:]}'
    return json.loads(lines[-1][len('bench_io: ') :])


@dataclass
class Loop:
    """The test's ROS side: the stand-in compensator and the lifecycle clients of /bench_io."""

    node: Any
    executor: Any
    measured: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    link: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    diag: list[Any] = field(default_factory=list)
    answer: bool = True
    #: theta_ref (rad) the stand-in quarter car publishes on /rrsa/reference each step (None: none).
    reference: float | None = None

    def spin_until(self, cond: Callable[[], bool], timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                pytest.fail(f'timed out after {timeout:g} s waiting for {what}')
            self.executor.spin_once(timeout_sec=0.01)

    def call(self, client: Any, request: Any, timeout: float = 20.0) -> Any:
        assert client.wait_for_service(timeout_sec=timeout), f'no service {client.srv_name}'
        fut = client.call_async(request)
        self.spin_until(fut.done, timeout, f'the answer of {client.srv_name}')
        return fut.result()

    def state(self) -> str:
        from lifecycle_msgs.srv import GetState

        return str(self.call(self.get_state, GetState.Request()).current_state.label)

    def transition(self, label: str) -> bool:
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        req = ChangeState.Request()
        req.transition = Transition(id=getattr(Transition, f'TRANSITION_{label.upper()}'))
        return bool(self.call(self.change_state, req).success)


@contextmanager
def loop_node() -> Iterator[Loop]:
    import rclpy
    from lifecycle_msgs.srv import ChangeState, GetState
    from rclpy.executors import SingleThreadedExecutor

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('compensator', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    lp = Loop(node, ex)
    meas, cur, lnk = (C.topic(t) for t in (C.TOPIC_MEASURED, C.TOPIC_KOLLMORGEN_CURRENT, C.TOPIC_BENCH_LINK))
    pub = node.create_publisher(cur.msg_class, cur.name, C.qos_profile(cur.qos_spec))
    dec_m, enc_c, dec_l = C.CODECS[meas.name].decode, C.CODECS[cur.name].encode, C.CODECS[lnk.name].decode
    ref = C.topic(C.TOPIC_REFERENCE)
    pub_ref = node.create_publisher(ref.msg_class, ref.name, C.qos_profile(ref.qos_spec))
    enc_r = C.CODECS[ref.name].encode

    def on_measured(buf: bytes) -> None:
        k, theta, omega, torque = dec_m(buf)
        lp.measured[k] = (theta, omega, torque)
        if lp.reference is not None:
            pub_ref.publish(enc_r(k, theta_ref=lp.reference))
        if lp.answer:
            i = law(k, theta)
            pub.publish(enc_c(k, current=i, current_request=i))

    def on_link(buf: bytes) -> None:
        k, *vals = dec_l(buf)
        lp.link[k] = tuple(vals[:3])  # type: ignore[assignment]

    node.create_subscription(meas.msg_class, meas.name, on_measured, C.qos_profile(meas.qos_spec), raw=True)
    node.create_subscription(lnk.msg_class, lnk.name, on_link, C.qos_profile(lnk.qos_spec), raw=True)
    dg = C.topic(C.TOPIC_DIAGNOSTICS)
    node.create_subscription(dg.msg_class, dg.name, lp.diag.append, C.qos_profile(dg.qos_spec))
    lp.change_state = node.create_client(ChangeState, f'/{C.NODE_BENCH_IO}/change_state')  # type: ignore[attr-defined]
    lp.get_state = node.create_client(GetState, f'/{C.NODE_BENCH_IO}/get_state')  # type: ignore[attr-defined]
    try:
        yield lp
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def engine_values(n: int, params: BenchParams | None = None) -> list[tuple[float, float, float]]:
    """(theta_out, omega_out, torque) of steps 0..n-1: the bench plant stepped in-process with :func:`law`."""
    plant = BenchPlant(params or BenchParams(), DT)
    out = []
    for k in range(n):
        s = plant.output()
        out.append((s.theta_out, s.omega_out, s.rrsa_torque))
        plant.advance(law(k, s.theta_out))
    return out


def test_configure_activate_run_equals_the_plant_in_lockstep_and_the_drive_is_enabled_only_when_active(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    duration = 0.1  # 401 steps, 2 s at the emulator's rate 0.05
    # The bench in its lockstep check waits for each command: a deadline of 50 periods (250 ms) after
    # the command is missed only by a stalled emulator or bench_io (the machine's load), not the graph.
    with (
        emulator(tmp_path, 0.05) as (emu, port, log),
        bench_io(tmp_path, ros_env, port, duration, deadline_periods=50.0) as bio,
        loop_node() as lp,
    ):
        assert lp.state() == 'unconfigured'
        assert lp.transition('configure')
        assert lp.state() == 'inactive'
        # Linked, not enabled: the emulator ticks with the drive disabled.
        lp.spin_until(lambda: log.exists() and log.stat().st_size > 2000, 30.0, 'the emulator log')
        assert lp.transition('activate')
        assert lp.state() == 'active'
        n = int(round(duration / DT)) + 1
        lp.spin_until(lambda: len(lp.measured) >= n, 60.0, f'{n} measured steps')
        lp.spin_until(lambda: bio.poll() is not None, 30.0, 'bench_io to leave after its run')
        assert bio.returncode == 0
    s = summary(tmp_path)
    assert s['misses'] == 0 and s['stale_commands'] == 0 and s['refused'] == {}, s
    got = [lp.measured[k] for k in range(n)]
    want = engine_values(n)
    assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    assert max(abs(v[0]) for v in got) > 0.005  # the loop moved the bench
    assert all(lp.link[k][1] == 0.0 for k in range(n))  # no miss at any step
    assert all(int(lp.link[k][2]) & bl.Status.ENABLED for k in range(1, n))
    # The emulator's log: disabled (current zero) until activate, enabled after; each enabled tick
    # applied the command of the tick before (lockstep check).
    cols = read_log(log)
    status = [int(v) for v in cols['status']]
    first_on = next(i for i, st in enumerate(status) if st & bl.Status.ENABLED)
    assert first_on > 20
    assert all(cols['current'][i] == 0.0 for i in range(first_on))
    rtt = [lp.link[k][0] for k in range(1, n)]
    assert all(0.0 < r < 0.05 for r in rtt), 'a round trip is missing or longer than 10 periods'


def test_configure_fails_naming_the_bench_when_nobody_answers(tmp_path: Path, ros_env: dict[str, str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]  # bound, silent: nobody answers the handshake
        with bench_io(tmp_path, ros_env, port, 1.0, handshake_timeout=0.5), loop_node() as lp:
            assert lp.state() == 'unconfigured'
            assert not lp.transition('configure')
            assert lp.state() == 'unconfigured'
            assert not lp.transition('activate')  # never enabled outside configure/activate
    text = (tmp_path / 'bench_io.err').read_text()
    assert f'no answer from the bench at 127.0.0.1:{port} to the handshake within 0.5 s' in text


class Proxy:
    """A bad network between bench_io and the emulator: forwards both ways and, bench -> bench_io,
    injects garbage, short and corrupted datagrams, duplicates some measurements and swaps others."""

    def __init__(self, bench_port: int) -> None:
        self.bench = ('127.0.0.1', bench_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(('127.0.0.1', 0))
        self.sock.settimeout(0.05)
        self.up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.up.bind(('127.0.0.1', 0))
        self.up.connect(self.bench)
        self.up.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self.sent = {'magic': 0, 'short': 0, 'crc': 0, 'duplicate': 0, 'reordered': 0}
        #: The bench tick of each measurement sent second of a swapped pair.
        self.swapped: list[int] = []
        self.rng = random.Random(11)
        self.stop = threading.Event()
        self.threads = [threading.Thread(target=f, daemon=True) for f in (self._down, self._upward)]
        self.measurements = 0
        for t in self.threads:
            t.start()

    def _upward(self) -> None:
        while not self.stop.is_set():
            with suppress(TimeoutError, OSError):
                data, addr = self.sock.recvfrom(2048)
                self.client = addr
                self.up.send(data)

    def _down(self) -> None:
        held: bytes | None = None
        while not self.stop.is_set():
            try:
                data = self.up.recv(2048)
            except (TimeoutError, OSError):
                continue
            if self.client is None:
                continue
            send = self.sock.sendto
            if bl.decode(data).header.kind != bl.Kind.MEASUREMENT:
                send(data, self.client)
                continue
            self.measurements += 1
            if held is not None:  # swapped: the later one first, the earlier one is then reordered
                send(data, self.client)
                send(held, self.client)
                self.sent['reordered'] += 1
                self.swapped.append(bl.decode(held).step)  # type: ignore[union-attr]
                held = None
                continue
            r = self.rng.random()
            # Only within the run (ticks 100..900 of its 1201 + start-up): bench_io counts every one.
            if not 100 <= bl.decode(data).step <= 900 or r > 0.10:  # type: ignore[union-attr]
                send(data, self.client)
            elif r < 0.02:
                send(bytes(self.rng.getrandbits(8) for _ in range(100)), self.client)
                self.sent['magic'] += 1
                send(data, self.client)
            elif r < 0.04:
                send(data[:37], self.client)
                self.sent['short'] += 1
                send(data, self.client)
            elif r < 0.06:
                bad = bytearray(data)
                bad[50] ^= 0x5A
                send(bytes(bad), self.client)
                self.sent['crc'] += 1
                send(data, self.client)
            elif r < 0.08:
                send(data, self.client)
                send(data, self.client)
                self.sent['duplicate'] += 1
            else:
                held = data

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(2.0)
        self.sock.close()
        self.up.close()


def test_garbage_short_corrupted_duplicated_and_reordered_datagrams_are_counted_and_discarded(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    duration = 0.3  # 1201 steps, 6 s at rate 0.05
    n = int(round(duration / DT)) + 1
    with emulator(tmp_path, 0.05, lockstep=False, fault_ms=200.0) as (emu, port, log):
        proxy = Proxy(port)
        try:
            # The proxy's threads share the test's interpreter with its executor: on a loaded machine they
            # forward in bursts. A deadline of 20 periods keeps this test on counting, not timing.
            with (
                bench_io(tmp_path, ros_env, proxy.port, duration, miss_limit=40, deadline_periods=20.0) as bio,
                loop_node() as lp,
            ):
                assert lp.transition('configure') and lp.transition('activate')
                lp.spin_until(lambda: len(lp.measured) >= n, 90.0, f'{n} measured steps')
                lp.spin_until(lambda: bio.poll() is not None, 90.0, 'bench_io to complete its run')
                assert bio.returncode == 0
        finally:
            proxy.close()
    s = summary(tmp_path)
    sent = proxy.sent
    assert min(sent.values()) >= 3, sent  # each kind was injected
    assert s['step'] == n - 1
    refused = s['refused']
    assert refused.get('magic', 0) == sent['magic']
    assert refused.get('short', 0) == sent['short']
    assert refused.get('crc', 0) == sent['crc']
    assert refused.get('duplicate', 0) == sent['duplicate']
    # A swapped pair: the earlier datagram comes second and is refused; when it is of a step of the run
    # (from the tick of step 0 on, once the graph answered; before it no step waits for it) that step was held as a miss
    # meanwhile (a measurement later than its deadline on the loaded machine is a miss too, refused as 'late').
    assert refused.get('reordered', 0) == sent['reordered']
    start = re.search(r'step k is bench tick (\d+) \+ k', (tmp_path / 'bench_io.err').read_text())
    assert start is not None
    n0 = int(start.group(1))
    in_run = [t for t in proxy.swapped if n0 <= t < n0 + n]
    assert s['misses'] >= len(in_run), (s['misses'], n0, proxy.swapped)
    assert sorted(lp.measured) == list(range(n))


def test_the_emulator_killed_trips_bench_io_after_4_misses_naming_the_bench(tmp_path: Path, ros_env: dict[str, str]) -> None:
    with emulator(tmp_path, 0.05, lockstep=False) as (emu, port, log), bench_io(tmp_path, ros_env, port, 10.0) as bio:
        with loop_node() as lp:
            assert lp.transition('configure') and lp.transition('activate')
            lp.spin_until(lambda: len(lp.measured) > 200, 60.0, '200 measured steps')
            emu.send_signal(signal.SIGKILL)
            emu.wait()
            # 4 periods of 5 ms at the emulator's rate 0.05.
            cause = f'no measurement from the bench at 127.0.0.1:{port} for 20.0 ms (4 periods)'

            def trip_step() -> int | None:
                for d in lp.diag:
                    for st in d.status:
                        if st.message == f'TRIP: {cause}':
                            return int(next(kv.value for kv in st.values if kv.key == 'trip_step'))
                return None

            lp.spin_until(lambda: trip_step() is not None, 30.0, 'the TRIP diagnostics')
            last = trip_step()
            assert last is not None
            lp.spin_until(lambda: last in lp.link and last in lp.measured, 10.0, f'step {last}')
            lp.spin_until(lambda: lp.state() == 'inactive', 10.0, 'bench_io inactive after the trip')
            # The four held steps are the last published; each counted a miss.
            assert max(lp.measured) == last
            misses = [lp.link[k][1] for k in range(last - 4, last + 1)]
            assert [b - a for a, b in zip(misses, misses[1:], strict=False)] == [1.0, 1.0, 1.0, 1.0]
            assert lp.measured[last] == lp.measured[last - 4]
        assert bio.poll() is None  # exit_on_trip false: it waits, inactive, to be cleaned up
    assert 'TRIP: ' + cause in (tmp_path / 'bench_io.err').read_text()


def test_bench_io_stopped_for_50_ms_faults_the_drive_within_4_ms_and_trips_after_it_resumes(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    """SIGSTOP of the graph's side of the link (bench_io) for 50 ms of emulator time: no command comes,
    the emulator faults the drive within its fault time (4 ms, plus the tick it is seen on), and bench_io,
    resumed, trips naming the bench and goes inactive. At the emulator's rate 0.02 (12.5 ms of wall time
    a period): 4 ms is 200 ms of wall time, far above a loaded machine's stalls of bench_io before the stop."""
    rate, fault_ms, stop_ms = 0.02, 4.0, 50.0
    with (
        emulator(tmp_path, rate, lockstep=False, fault_ms=fault_ms) as (emu, port, log),
        bench_io(tmp_path, ros_env, port, 10.0) as bio,
        loop_node() as lp,
    ):
        assert lp.transition('configure') and lp.transition('activate')
        lp.spin_until(lambda: len(lp.measured) > 100, 60.0, '100 measured steps')
        bio.send_signal(signal.SIGSTOP)
        try:
            time.sleep(stop_ms * 1e-3 / rate)
        finally:
            bio.send_signal(signal.SIGCONT)

        def trip() -> str | None:
            for d in lp.diag:
                for st in d.status:
                    if st.name == C.NODE_BENCH_IO and st.message.startswith('TRIP: '):
                        return str(st.message)
            return None

        lp.spin_until(lambda: trip() is not None, 30.0, 'the TRIP diagnostics of bench_io')
        lp.spin_until(lambda: lp.state() == 'inactive', 20.0, 'bench_io inactive after the trip')
        message = trip()
        assert message is not None and f'127.0.0.1:{port}' in message, message
    cols = read_log(log)
    faulted = [i for i, st in enumerate(cols['status']) if int(st) & bl.Status.FAULT_NO_COMMAND]
    assert faulted, 'the emulator never faulted the drive'
    first = faulted[0]
    assert int(cols['status'][first - 1]) & bl.Status.ENABLED  # enabled up to the stop: no fault before it
    # The command's age at the fault, in emulator time: past the fault time, by at most the period in which
    # the tick saw it (and that tick's own lateness).
    age_us = cols['cmd_age_us'][first] * rate
    late_us = max(cols['late_us'][first], 0.0) * rate
    assert fault_ms * 1e3 < age_us <= fault_ms * 1e3 + DT * 1e6 + late_us, (age_us, late_us)
    assert 'DRIVE FAULT' in (tmp_path / 'emulator.err').read_text()


def test_bench_plants_tracking_interlock_trips_bench_io_on_the_real_readings(tmp_path: Path, ros_env: dict[str, str]) -> None:
    with (
        emulator(tmp_path, 0.05, lockstep=False, fault_ms=200.0) as (emu, port, log),
        bench_io(tmp_path, ros_env, port, 5.0) as bio,
        loop_node() as lp,
    ):
        lp.reference = 1.0  # rad: 1 rad from the bench at rest, beyond the 0.35 rad tracking limit
        assert lp.transition('configure') and lp.transition('activate')
        lp.spin_until(
            lambda: any('TRIP: bench interlock trip' in st.message for d in lp.diag for st in d.status),
            60.0,
            'the tracking trip',
        )
        lp.spin_until(lambda: lp.state() == 'inactive', 10.0, 'bench_io inactive after the trip')
        assert bio.poll() is None

        def ticks_disabled() -> int:
            on = [bool(int(st) & bl.Status.ENABLED) for st in read_log(log)['status']]
            return len(on) - 1 - max((i for i, v in enumerate(on) if v), default=-1)

        # The emulator keeps its own clock: let it tick 100 times (0.5 s) with the drive off before it ends
        # (the test used to end it as soon as bench_io was inactive: 75 ticks on a loaded machine).
        lp.spin_until(lambda: ticks_disabled() >= 100, 30.0, '100 emulator ticks with the drive disabled')
    text = (tmp_path / 'bench_io.err').read_text()
    assert re.search(r'TRIP: bench interlock trip: tracking error .* at step \d+', text), text[-2000:]
    # The drive got zero current from the trip on and stayed disabled (it may have tripped at step 0,
    # before the drive ever applied a current).
    cols = read_log(log)
    on = [bool(int(st) & bl.Status.ENABLED) for st in cols['status']]
    last_on = max((i for i, v in enumerate(on) if v), default=-1)
    assert last_on < len(on) - 100  # disabled for the last 100 ticks at least, to the end
    assert all(c == 0.0 for c in cols['current'][last_on + 1 :])


@pytest.mark.slow
def test_deactivate_mid_run_zeroes_the_current_at_the_next_period_and_activate_resumes(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    duration = 2.0  # 8001 steps, 40 s at rate 0.05: room for both transitions on a loaded machine
    with (
        emulator(tmp_path, 0.05, lockstep=False, fault_ms=200.0) as (emu, port, log),
        bench_io(tmp_path, ros_env, port, duration) as bio,
        loop_node() as lp,
    ):
        assert lp.transition('configure') and lp.transition('activate')
        lp.spin_until(lambda: len(lp.measured) > 600, 60.0, '600 measured steps')
        assert lp.transition('deactivate')
        k_seen = max(lp.measured)
        assert lp.state() == 'inactive'
        lp.spin_until(lambda: max(lp.measured) > k_seen + 600, 60.0, '600 more steps')
        assert lp.transition('activate')
        lp.spin_until(lambda: bio.poll() is not None, 120.0, 'bench_io to complete its run')
    cols = read_log(log)
    text = (tmp_path / 'bench_io.err').read_text()
    tick0 = int(re.search(r'step k is bench tick (\d+) \+ k', text).group(1))  # type: ignore[union-attr]
    # The last step whose command went out before each transition (bench_io's log; the test's own
    # view of the steps lags on a loaded machine).
    k_off = int(re.search(r'drive disabled \(after step (\d+)\)', text).group(1))  # type: ignore[union-attr]
    k_on = int(re.findall(r'drive enabled \(after step (\d+)\)', text)[-1])
    n0 = cols['tick'].index(float(tick0))
    enabled = [bool(int(v) & bl.Status.ENABLED) for v in cols['status']]
    cur = cols['current']
    # The first disabled tick after the run started: the next period after the last command sent
    # enabled (its tick + 1; + 1 more when that tick's measurement was in already); current zero from
    # there until activate, the law's after.
    off = next((i for i in range(n0 + 10, len(enabled)) if not enabled[i]), None)
    assert off is not None, 'the drive was never disabled'
    on = next((i for i in range(off, len(enabled)) if enabled[i]), None)
    assert on is not None, 'the drive was never enabled again'
    # The zero-current frame deactivate sent at once reached the bench within the period before the
    # tick that applied it (its age at that tick: at most a period of 5 ms, and the tick's lateness).
    assert cols['cmd_age_us'][off] <= 5000.0 + cols['late_us'][off]
    assert cols['cmd_step'][off - 1] <= tick0 + k_off + 1  # the last enabled command: the graph's before the transition
    assert cur[off - 1] != 0.0
    assert all(c == 0.0 for c in cur[off:on])
    # Enabled again by the graph's first command after activate.
    assert cols['cmd_step'][on] - tick0 >= k_on + 1
    assert sum(1 for c in cur[on : on + 300] if c != 0.0) > 290
