"""The graph's side of the bench link (pure core of the ``bench_io`` node): the socket, the handshake,
the commands, and the deadline of every period. Standard library only (and the parameter dataclass).

Graph step ``j`` is the bench's tick ``n0 + j`` (``n0``: the tick whose measurement started the run).
Each period: the measurement of tick ``n0 + j`` is published as step ``j``; the graph answers with
the current of step ``j``, sent at once as the command of tick ``n0 + j`` (the bench applies it over
the step to its next tick). The measurement of step ``j`` is due one bench period after that of
``j - 1`` (or after the command of ``j - 1``, if that went out later), and missed one period later:
then the last good values are held for step ``j`` (a *miss*); ``miss_limit`` consecutive misses trip
the link. A datagram that is malformed, duplicated, reordered or late (a step already held) is
discarded and counted by reason.
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from rrsa_msgs_py.params import ParamSet, param
from rrsa_msgs_py.timebase import DT, STEP_HZ

from . import benchlink as bl
from .errors import BenchSimError, BenchSimParameterError

#: A wait for a measurement looks at its deadline again at least this often, s (it moves when the
#: graph's command goes out).
RECHECK_S = 0.0005


#: bench_plant's interlock parameters (their home) that bench_io takes too: it checks the same
#: interlocks (:class:`~rrsa_bench_sim.interlock.Interlock`) on the real readings.
INTERLOCK_PARAMS = ('interlocks', 'saturation_trip_time', 'tracking_limit', 'load_cell_full_scale', 'warn_fraction')
#: The message of a step asked for before the run started (a programming error of the caller).
NOT_STARTED = 'the run has not started on the bench link'


class BenchIoError(BenchSimError):
    """The bench link cannot be set up (no answer to the handshake, version mismatch, address)."""


@dataclass(frozen=True)
class BenchIoParams(ParamSet):
    """Parameters of ``bench_io``."""

    error = BenchSimParameterError
    prefix = 'bench_io'

    bench: str = param('udp://127.0.0.1:5005', "the bench's I/O unit, udp://HOST:PORT", read_only=True)
    miss_limit: int = param(4, 'consecutive missed measurements that trip the link (4 = 1 ms)', '', lo=1, hi=4000, read_only=True)
    handshake_timeout: float = param(
        1.0, 'wait this long for the bench to answer the handshake', 's', lo=0.01, hi=60.0, read_only=True
    )
    deadline_periods: float = param(
        1.0, 'a measurement is missed this many bench periods after it was due', '', lo=0.1, hi=1000.0, read_only=True
    )
    damping: float = param(1000.0, 'RRSA damping requested from the MPPM, at the suspension', 'Ns/m', lo=0.0, hi=20000.0)
    measured_subscribers: int = param(
        3, 'step 0 waits for this many /rrsa/measured subscribers', '', lo=0, hi=100, read_only=True
    )
    load_cell_subscribers: int = param(
        2, 'step 0 waits for this many /bench/load_cell subscribers', '', lo=0, hi=100, read_only=True
    )
    exit_when_done: bool = param(True, 'leave (exit 0) once the run is complete, the drive disabled', read_only=True)
    exit_on_trip: bool = param(False, 'leave (exit 4) after a trip, once deactivated', read_only=True)

    def _check(self) -> None:
        try:
            bl.parse_address(self.bench)
        except bl.BenchLinkError as exc:
            raise self.fail('bench', str(exc)) from None


@dataclass(frozen=True)
class StepOut:
    """What the node publishes for graph step ``step``: the bench readings (held when ``held``),
    ``round_trip`` s (command sent -> the measurement that applied it; NaN when unknown), ``misses``
    so far, ``status`` bits of the bench, and ``trip`` (the cause) when this miss tripped the link."""

    step: int
    m: bl.Measurement
    held: bool
    round_trip: float
    misses: int
    status: int
    trip: str | None = None


@dataclass
class Counters:
    misses: int = 0
    consecutive: int = 0
    refused: dict[str, int] = field(default_factory=dict)
    stale: int = 0


class BenchLink:
    """The UDP link to the bench. ``open()``, ``handshake()``, then per period ``next_step()`` and
    ``command()``; ``close()``."""

    def __init__(self, params: BenchIoParams) -> None:
        self.params = params
        self.host, self.port = bl.parse_address(params.bench)
        self.name = f'{self.host}:{self.port}'
        self.sock: socket.socket | None = None
        self.peer: tuple[str, int] = (self.host, self.port)
        self.seq = 0
        self.guard = bl.SequenceGuard()
        self.period_ns = round(DT * 1e9)
        self.bench_status = 0
        self.counters = Counters()
        #: Tick of graph step 0 (None before the run starts).
        self.n0: int | None = None
        #: Next graph step to publish.
        self.j = 0
        self.last: bl.Measurement | None = None
        #: Wall clock (monotonic ns) at which the measurement of step j is expected.
        self.expected_ns = 0
        #: Graph step -> wall clock its command went out (the last few).
        self.sent_ns: dict[int, int] = {}
        self.latest_tick: int | None = None
        #: Whether the node commands the drive enabled (a fault the bench reports then trips the link).
        self.enabled = False
        self._send_lock = threading.Lock()
        self._hold_sent = 0

    # ------------------------------------------------------------------------------ set-up
    def _socket(self) -> socket.socket:
        if self.sock is None:
            msg = f'the link to the bench at {self.name} is closed'
            raise BenchIoError(msg)
        return self.sock

    def open(self) -> None:
        try:
            addr = socket.getaddrinfo(self.host, self.port, socket.AF_INET, socket.SOCK_DGRAM)[0][4]
        except OSError as exc:
            msg = f'bench {self.name}: cannot resolve {self.host!r}: {exc}'
            raise BenchIoError(msg) from None
        self.peer = (str(addr[0]), int(addr[1]))
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind(('0.0.0.0', 0))  # noqa: S104 - the I/O unit is on another host's network; the kernel picks the route
        s.setblocking(False)
        self.sock = s

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def _send(self, data: bytes) -> None:
        if self.sock is None:
            return
        with contextlib.suppress(OSError):  # ICMP unreachable of an earlier datagram: the deadline tells
            self.sock.sendto(data, self.peer)

    def _next_seq(self) -> int:
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        return self.seq

    def handshake(self) -> bl.HelloAck:
        """Version handshake; :class:`BenchIoError` naming the bench and why when it fails."""
        if self.sock is None:
            self.open()
        sock = self._socket()
        timeout = self.params.handshake_timeout
        end = time.monotonic() + timeout
        next_hello = 0.0
        while True:
            now = time.monotonic()
            if now >= end:
                msg = f'no answer from the bench at {self.name} to the handshake within {timeout:g} s'
                raise BenchIoError(msg)
            if now >= next_hello:
                self._send(bl.encode_hello(self._next_seq(), time.monotonic_ns(), STEP_HZ))
                next_hello = now + 0.1
            r, _, _ = select.select([sock], [], [], min(end, next_hello) - now)
            if not r:
                continue
            try:
                data, addr = sock.recvfrom(2048)
            except OSError:
                continue  # ICMP port unreachable: nobody there yet
            if addr != self.peer:
                self._refuse('foreign sender')
                continue
            try:
                frame = bl.decode(data)
            except bl.FrameError as exc:
                if exc.reason == 'version':
                    msg = f'bench at {self.name} refused: {exc}'
                    raise BenchIoError(msg) from None
                self._refuse(exc.reason)
                continue
            if isinstance(frame, bl.HelloAck):
                if frame.step_hz != STEP_HZ:
                    msg = f'bench at {self.name} runs at {frame.step_hz} Hz, the loop at {STEP_HZ} Hz'
                    raise BenchIoError(msg)
                self.period_ns = frame.period_ns
                self.bench_status = frame.status
                self.guard.reset()
                return frame

    # ------------------------------------------------------------------------------ I/O
    def _refuse(self, reason: str) -> None:
        c = self.counters.refused
        c[reason] = c.get(reason, 0) + 1

    def _take(self) -> tuple[bl.Measurement, int] | None:
        """One valid, new measurement waiting on the socket (and its arrival time), or None."""
        sock = self._socket()
        while True:
            try:
                data, addr = sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return None
            except OSError:
                continue
            now = time.monotonic_ns()
            if addr != self.peer:
                self._refuse('foreign sender')
                continue
            try:
                frame = bl.decode(data)
            except bl.FrameError as exc:
                self._refuse(exc.reason)
                continue
            if not isinstance(frame, bl.Measurement):
                self._refuse('unexpected kind')
                continue
            why = self.guard.check(frame.header.seq)
            if why is not None:
                self._refuse(why)
                continue
            if self.latest_tick is not None and frame.step <= self.latest_tick:
                self._refuse('reordered')
                continue
            self.latest_tick = frame.step
            self.bench_status = frame.status
            return frame, now

    def _wait(self, deadline_ns: int | Callable[[], int]) -> tuple[bl.Measurement, int] | None:
        """The next valid measurement, waiting until ``deadline_ns`` at most (a function: evaluated
        again after each datagram and every :data:`RECHECK_S`, the deadline may move)."""
        sock = self._socket()
        while True:
            got = self._take()
            if got is not None:
                return got
            deadline = deadline_ns() if callable(deadline_ns) else deadline_ns
            left = deadline - time.monotonic_ns()
            if left <= 0:
                return None
            select.select([sock], [], [], min(left * 1e-9, RECHECK_S))

    def idle(self, enable: bool, damping: float, timeout: float = 0.05) -> bl.Measurement | None:
        """Before the run: wait for one measurement and answer it with a zero-current command
        (``enable`` while the node is active: the drive is enabled, at rest)."""
        got = self._wait(time.monotonic_ns() + int(timeout * 1e9))
        if got is None:
            return None
        m, _ = got
        # Only the newest: a backlog (the node was busy starting) must not be answered one by one.
        while (more := self._take()) is not None:
            m = more[0]
        self._command_tick(m.step, 0.0, damping, enable)
        return m

    def _command_tick(self, tick: int, current: float, damping: float, enable: bool, hold: bool = False) -> None:
        # One lock for the sequence number and the send: the node's executor thread sends the graph's
        # commands, the link's thread the idle ones.
        with self._send_lock:
            self.enabled = enable
            self._send(bl.encode_command(self._next_seq(), time.monotonic_ns(), tick, current, damping, enable, hold))

    def hold_start(self, enable: bool, damping: float, timeout: float = 0.05) -> None:
        """The run has started, the graph has not answered step 0 yet: keep the drive at rest (zero
        current) and move step 0 to the newest tick (at rest, the readings are those published).
        Called under the node's lock against :meth:`command`."""
        if self.n0 is None:
            raise BenchIoError(NOT_STARTED)
        got = self._wait(time.monotonic_ns() + int(timeout * 1e9))
        now = time.monotonic_ns()
        if got is not None:
            while (more := self._take()) is not None:
                got = more
            m, at = got
            self.n0, self.last = m.step, m
            self.expected_ns = at + self.period_ns
        elif now - self._hold_sent < self.period_ns:
            return
        # Also without a new tick (an emulator in its lockstep check waits): the drive's watchdog is fed.
        self._hold_sent = now
        self._command_tick(self.n0, 0.0, damping, enable, hold=True)

    def start(self, timeout: float = 0.05) -> StepOut | None:
        """Start the run at the next measurement: it is step 0."""
        got = self._wait(time.monotonic_ns() + int(timeout * 1e9))
        if got is None:
            return None
        m, at = got
        self.n0, self.j, self.last = m.step, 1, m
        self.expected_ns = at + self.period_ns
        self.counters.consecutive = 0
        return StepOut(0, m, False, math.nan, 0, m.status)

    def command(self, j: int, current: float, damping: float, enable: bool) -> None:
        """Send the command of graph step ``j`` (zero current when not ``enable``)."""
        if self.n0 is None:
            raise BenchIoError(NOT_STARTED)
        self.sent_ns[j] = time.monotonic_ns()
        self.sent_ns.pop(j - 64, None)
        self._command_tick(self.n0 + j, current if enable else 0.0, damping, enable)

    def disable(self, damping: float) -> None:
        """Zero current, drive disabled, now (a command of the latest tick seen)."""
        step = self.latest_tick if self.latest_tick is not None else 0
        self._command_tick(step, 0.0, damping, False)

    def next_step(self) -> list[StepOut]:
        """Wait for the measurement of step ``j`` until its deadline; the steps to publish (several
        when earlier ones were lost: they are held), the last one a trip when the misses reach the limit."""
        if self.n0 is None or self.last is None:
            raise BenchIoError(NOT_STARTED)
        period = self.period_ns
        slack = int(period * self.params.deadline_periods)
        j = self.j
        expected = self.expected_ns
        lockstep = bool(self.bench_status & bl.Status.LOCKSTEP_CHECK)

        def deadline() -> int:
            sent = self.sent_ns.get(j - 1)
            if sent is None:
                # A bench in its lockstep check ticks only on the command: none sent, none due.
                return time.monotonic_ns() + period if lockstep else expected + slack
            return max(expected, sent) + slack

        got = self._wait(deadline)
        out: list[StepOut] = []
        if got is None:
            self.expected_ns = deadline() - slack + period
            return [self._held(j)]
        m, at = got
        if m.step < self.n0 + j:
            self._refuse('late')
            return []
        while m.step > self.n0 + self.j:  # ticks lost in between: held
            out.append(self._held(self.j))
            if out[-1].trip is not None:
                return out
        j = self.j
        tick = self.n0 + j
        if m.status & bl.Status.FAULT_NO_COMMAND and self.enabled:
            self.last = m
            self.j = j + 1
            out.append(
                StepOut(
                    j,
                    m,
                    False,
                    math.nan,
                    self.counters.misses,
                    m.status,
                    f'the drive at the bench {self.name} faulted (no command in time)',
                )
            )
            return out
        if m.answers != tick - 1:
            self.counters.stale += 1
        self.counters.consecutive = 0
        rtt = (at - m.echo_ns) * 1e-9 if m.answers == tick - 1 and m.echo_ns else math.nan
        self.last = m
        self.expected_ns = at + period
        self.j = j + 1
        out.append(StepOut(j, m, False, rtt, self.counters.misses, m.status))
        return out

    def _held(self, j: int) -> StepOut:
        if self.last is None:
            raise BenchIoError(NOT_STARTED)
        c = self.counters
        c.misses += 1
        c.consecutive += 1
        self.j = j + 1
        trip = None
        if c.consecutive >= self.params.miss_limit:
            ms = c.consecutive * self.period_ns * 1e-6
            trip = f'no measurement from the bench at {self.name} for {ms:.1f} ms ({c.consecutive} periods)'
        return StepOut(j, self.last, True, math.nan, c.misses, self.bench_status, trip)
