"""The bench emulator: the bench plant (:class:`~rrsa_bench_sim.bench.BenchPlant`, the core that
``bench_plant`` runs) behind the bench link (:mod:`.benchlink`), on its own wall clock. Pure core.

Schedule of tick ``n`` (due at ``t0 + n * period``, ``period = DT / rate`` of wall-clock time, ``t0``
the first handshake): take the last command received; if it is not that of tick ``n - 1`` the
tick is *stale* (:attr:`Status.STALE_COMMAND`; in the lockstep-check mode the emulator waits for it
instead, up to the fault time); advance the plant from ``n - 1`` to ``n`` with its current (zero
when the drive is not enabled); apply a new damping request (it acts from tick ``n``, outputs and
dynamics, as in ``bench_plant``); send the measurement of tick ``n``. It never waits for the graph
otherwise: a tick whose command is missing uses the last one.

The drive, as the Kollmorgen's would: enabled only after a handshake (HELLO) and a command with the
enable bit; disabled by a command without it; while enabled, no command for ``fault_time``
(emulator time, default 4 ms) faults it: current zero, :attr:`Status.FAULT_NO_COMMAND` in every
frame, a line on the terminal, until the next handshake.

The log (:class:`EmulatorLog`, CSV, one row per tick) holds what each tick received and did, for the
tests to compare with the graph's bag.
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from types import TracebackType
from typing import IO, TextIO

from rrsa_msgs_py.timebase import DT, STEP_HZ

from . import benchlink as bl
from .bench import BenchParams, BenchPlant
from .errors import BenchSimError

#: The last this many wall-clock seconds before a due tick are spent polling, not sleeping in
#: select(): the kernel's wake-up lands 50-100 us late, a quarter of a 4 kHz period.
SPIN_S = 150e-6
LOG_COLUMNS = (
    'tick',
    'late_us',
    'cmd_step',
    'cmd_current',
    'cmd_age_us',
    'current',
    'damping',
    'status',
    'w',
    'p',
    'x',
    'v',
    'theta_out',
    'load_cell',
)


class EmulatorError(BenchSimError):
    """A bench-emulator set-up error (bad option, address in use); the message names it."""


@dataclass(frozen=True)
class EmulatorConfig:
    """host/port: where it listens (UDP). rate: its clock rate (1.0 = 4 kHz of wall-clock time).
    fault_time: no command this long (emulator time, s) while enabled faults the drive.
    lockstep_check: tick n waits (up to fault_time) for the command of tick n - 1."""

    host: str = '127.0.0.1'
    port: int = 5005
    rate: float = 1.0
    fault_time: float = 0.004
    lockstep_check: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and 0.0 < self.rate <= 4.0):
            msg = f'bench-emulator rate must be in (0, 4] (1.0 = 4 kHz wall clock), got {self.rate:g}'
            raise EmulatorError(msg)
        if not (math.isfinite(self.fault_time) and DT <= self.fault_time <= 10.0):
            msg = f'bench-emulator fault time must be {DT:g} .. 10 s, got {self.fault_time:g}'
            raise EmulatorError(msg)
        if not 0 <= self.port < 65536:
            msg = f'bench-emulator port must be 0..65535, got {self.port}'
            raise EmulatorError(msg)

    @property
    def period_ns(self) -> int:
        """Wall-clock period, ns."""
        return round(DT * 1e9 / self.rate)

    @property
    def fault_ns(self) -> int:
        """Fault time in wall-clock ns."""
        return round(self.fault_time * 1e9 / self.rate)


class EmulatorLog:
    """CSV log, one row per tick (:data:`LOG_COLUMNS`); a context manager."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._f: IO[str] = path.open('w', encoding='utf-8')
        self._f.write(','.join(LOG_COLUMNS) + '\n')
        self._last_flush = time.monotonic()

    def row(self, values: tuple[float | int, ...]) -> None:
        self._f.write(','.join(repr(v) if isinstance(v, float) else str(v) for v in values) + '\n')
        now = time.monotonic()
        if now - self._last_flush > 0.2:
            self._f.flush()
            self._last_flush = now

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> EmulatorLog:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def read_log(path: Path) -> dict[str, list[float]]:
    """The columns of an emulator log (``{column: values}``, floats)."""
    with path.open(encoding='utf-8') as f:
        names = f.readline().strip().split(',')
        cols: dict[str, list[float]] = {n: [] for n in names}
        for line in f:
            parts = line.strip().split(',')
            if len(parts) != len(names):
                continue  # a last row cut by a kill
            for n, v in zip(names, parts, strict=True):
                cols[n].append(float(v))
    return cols


@dataclass(frozen=True)
class EmulatorResult:
    """ticks: ticks made; stale: ticks whose command was not that of the previous tick (while
    enabled); faults: drive faults; max_late_us: the latest tick after its due time, us."""

    ticks: int
    stale: int
    faults: int
    max_late_us: float


class BenchEmulator:
    """The emulated bench on a UDP socket. ``serve()`` runs it until ``stop()`` is true."""

    def __init__(
        self,
        config: EmulatorConfig,
        params: BenchParams,
        log: EmulatorLog | None = None,
        say: Callable[[str], None] | None = None,
    ) -> None:
        self.config = config
        self.plant = BenchPlant(params, DT)
        self.log = log
        self._say = say or (lambda line: print(f'bench-emulator: {line}', file=sys.stderr, flush=True))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((config.host, config.port))
        except OSError as exc:
            self.sock.close()
            msg = f'bench-emulator cannot listen on {config.host}:{config.port}: {exc.strerror or exc}'
            raise EmulatorError(msg) from None
        self.sock.setblocking(False)
        self.address: tuple[str, int] = self.sock.getsockname()
        self.peer: tuple[str, int] | None = None
        self.guard = bl.SequenceGuard()
        self.seq = 0
        self.t0: int | None = None
        self.n = 0
        self.enabled = False
        self.fault: str | None = None
        self.cmd: bl.Command | None = None
        self.cmd_at = 0
        self.refused: dict[str, int] = {}
        self.stale = 0
        self.faults = 0
        self.max_late_ns = 0

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> BenchEmulator:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    # ------------------------------------------------------------------------------ link
    @property
    def status(self) -> int:
        s = bl.Status.EMULATED
        if self.config.lockstep_check:
            s |= bl.Status.LOCKSTEP_CHECK
        if self.peer is not None:
            s |= bl.Status.LINKED
        if self.enabled:
            s |= bl.Status.ENABLED
        if self.fault is not None:
            s |= bl.Status.FAULT_NO_COMMAND
        return int(s)

    def _send(self, data: bytes) -> None:
        if self.peer is None:
            return
        with contextlib.suppress(OSError):  # the peer's port closed (ICMP): the watchdog faults the drive
            self.sock.sendto(data, self.peer)

    def _next_seq(self) -> int:
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        return self.seq

    def _refuse(self, reason: str) -> None:
        self.refused[reason] = self.refused.get(reason, 0) + 1

    def _receive(self) -> None:
        """Take every datagram waiting on the socket."""
        while True:
            try:
                data, addr = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue  # ICMP port unreachable of an earlier send
            now = time.monotonic_ns()
            try:
                frame = bl.decode(data)
            except bl.FrameError as exc:
                self._refuse(exc.reason)
                if exc.reason == 'version':
                    # Tell the peer which version this side speaks: its decode names the mismatch.
                    self.sock.sendto(
                        bl.encode_hello_ack(self._next_seq(), now, STEP_HZ, self.config.period_ns, self.status, self.n), addr
                    )
                continue
            if isinstance(frame, bl.Hello):
                self._handshake(frame, addr, now)
            elif isinstance(frame, bl.Command):
                if addr != self.peer:
                    self._refuse('not the linked peer')
                    continue
                why = self.guard.check(frame.header.seq)
                if why is not None:
                    self._refuse(why)
                    continue
                if self.cmd is not None and frame.step < self.cmd.step:
                    self._refuse('older step')
                    continue
                self.cmd, self.cmd_at = frame, now
                if self.fault is None:
                    if frame.enable and not self.enabled:
                        self._say(f'drive enabled by {addr[0]}:{addr[1]} at tick {self.n}')
                    elif not frame.enable and self.enabled:
                        self._say(f'drive disabled at tick {self.n}')
                    self.enabled = frame.enable
            else:
                self._refuse('unexpected kind')

    def _handshake(self, hello: bl.Hello, addr: tuple[str, int], now: int) -> None:
        if hello.step_hz != STEP_HZ:
            self._refuse('step rate')
            self._say(f'refused handshake from {addr[0]}:{addr[1]}: loop at {hello.step_hz} Hz, the bench runs {STEP_HZ}')
            return
        if addr != self.peer or self.fault is not None:
            self._say(f'handshake from {addr[0]}:{addr[1]} (protocol {bl.VERSION})')
        self.peer = addr
        self.guard.reset()
        self.cmd = None
        self.enabled = False
        self.fault = None
        if self.t0 is None:
            self.t0 = now + self.config.period_ns
        self._send(bl.encode_hello_ack(self._next_seq(), now, STEP_HZ, self.config.period_ns, self.status, self.n))

    # ------------------------------------------------------------------------------ clock
    def _wait_until(self, due: int, stop: Callable[[], bool], until: Callable[[], bool] | None = None) -> bool:
        """Serve the socket until wall-clock ``due`` (ns) or ``until()``; False when ``stop()``."""
        while True:
            now = time.monotonic_ns()
            if now >= due or (until is not None and until()):
                return True
            left = (due - now) * 1e-9
            if left > SPIN_S:
                r, _, _ = select.select([self.sock], [], [], min(left - SPIN_S, 0.1))
                if stop():
                    return False
                if r:
                    self._receive()
            else:
                self._receive()

    def serve(self, stop: Callable[[], bool], max_ticks: int | None = None) -> EmulatorResult:
        """Run the bench until ``stop()`` (or ``max_ticks`` ticks after the first handshake)."""
        cfg = self.config
        while self.t0 is None:
            if stop():
                return self.result()
            r, _, _ = select.select([self.sock], [], [], 0.05)
            if r:
                self._receive()
        while max_ticks is None or self.n < max_ticks:
            due = self.t0 + self.n * cfg.period_ns
            if not self._wait_until(due, stop):
                break
            if cfg.lockstep_check and self.n > 0:
                want = self.n - 1

                def ready(want: int = want) -> bool:
                    c = self.cmd
                    return not self.enabled or (c is not None and c.step >= want and not c.hold)

                # Up to the fault time after the last command (a hold refreshes it: the graph is starting).
                while not ready() and time.monotonic_ns() < self.cmd_at + cfg.fault_ns:
                    if not self._wait_until(self.cmd_at + cfg.fault_ns, stop, ready):
                        return self.result()
            self.tick(time.monotonic_ns(), due)
        return self.result()

    def tick(self, now: int, due: int) -> None:
        """Tick ``self.n`` at wall-clock ``now`` (due at ``due``)."""
        cfg = self.config
        n = self.n
        late = now - due
        self.max_late_ns = max(self.max_late_ns, late)
        if self.enabled and self.fault is None and now - self.cmd_at > cfg.fault_ns:
            self.fault = f'no command for {(now - self.cmd_at) * 1e-6 * cfg.rate:.1f} ms (emulator time)'
            self.enabled = False
            self.faults += 1
            self._say(f'DRIVE FAULT at tick {n}: {self.fault}; current zero until a new handshake')
        cmd = self.cmd
        current = cmd.current if (self.enabled and cmd is not None) else 0.0
        if n > 0:
            if self.enabled and (cmd is None or cmd.step != n - 1) and not (cmd is not None and cmd.hold):
                self.stale += 1
            self.plant.advance(current)
        if cmd is not None and cmd.damping != self.plant.params.damping and math.isfinite(cmd.damping):
            try:
                self.plant.set_params(replace(self.plant.params, damping=cmd.damping))
            except BenchSimError as exc:  # out of the parameter's range: refused, the old damping kept
                self._refuse('damping out of range')
                self._say(f'damping request refused: {exc}')
        s = self.plant.output()
        status = self.status
        if n > 0 and self.enabled and (cmd is None or cmd.step != n - 1):
            status |= bl.Status.STALE_COMMAND
        x = self.plant.state
        values = (s.theta_out, s.omega_out, s.load_cell, s.piston, x[1], 0.0, s.rrsa_current)
        answers = cmd.step if cmd is not None else bl.NO_STEP
        echo = cmd.header.stamp_ns if cmd is not None else 0
        self._send(bl.encode_measurement(self._next_seq(), time.monotonic_ns(), n, answers, status, echo, values))
        if self.log is not None:
            self.log.row(
                (
                    n,
                    late * 1e-3,
                    cmd.step if cmd is not None else -1,
                    cmd.current if cmd is not None else 0.0,
                    (now - self.cmd_at) * 1e-3 if cmd is not None else -1.0,
                    current,
                    self.plant.params.damping,
                    status,
                    *x,
                    s.theta_out,
                    s.load_cell,
                )
            )
        self.n += 1

    def result(self) -> EmulatorResult:
        return EmulatorResult(self.n, self.stale, self.faults, self.max_late_ns * 1e-3)


def write_summary(out: TextIO, r: EmulatorResult, refused: dict[str, int]) -> None:
    """One closing line on the terminal."""
    ref = ', '.join(f'{k} {v}' for k, v in sorted(refused.items())) or 'none'
    out.write(
        f'bench-emulator: {r.ticks} ticks, {r.stale} stale, {r.faults} drive fault(s), '
        f'latest tick {r.max_late_us:.0f} us late; refused datagrams: {ref}\n'
    )
