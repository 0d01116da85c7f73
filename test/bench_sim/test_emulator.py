"""The bench emulator on localhost UDP: handshake, enable, the drive fault on a missing command, the
lockstep check equal to the plant stepped in-process, and the log."""

from __future__ import annotations

import random
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from numpy.testing import assert_allclose

from rrsa_bench_sim import benchlink as bl
from rrsa_bench_sim.bench import BenchParams, BenchPlant
from rrsa_bench_sim.emulator import BenchEmulator, EmulatorConfig, EmulatorError, EmulatorLog, read_log
from rrsa_msgs_py.timebase import DT


@contextmanager
def running(config: EmulatorConfig, log: Path | None = None, params: BenchParams | None = None) -> Iterator[BenchEmulator]:
    """An emulator serving on its own thread (port chosen by the system), stopped and closed after."""
    lines: list[str] = []
    with EmulatorLog(log) if log else _nolog() as lg:
        emu = BenchEmulator(config, params or BenchParams(), lg, say=lines.append)
        emu.lines = lines  # type: ignore[attr-defined]
        stop = threading.Event()
        th = threading.Thread(target=emu.serve, args=(stop.is_set,), daemon=True)
        th.start()
        try:
            yield emu
        finally:
            stop.set()
            th.join(5.0)
            emu.close()
    assert not th.is_alive()


@contextmanager
def _nolog() -> Iterator[None]:
    yield None


class Client:
    """The graph's side, by hand."""

    def __init__(self, addr: tuple[str, int]) -> None:
        self.addr = addr
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(('127.0.0.1', 0))
        self.sock.settimeout(2.0)
        self.seq = 0

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def hello(self) -> bl.HelloAck:
        self.seq += 1
        self.send(bl.encode_hello(self.seq, time.monotonic_ns()))
        while True:
            f = bl.decode(self.sock.recv(2048))
            if isinstance(f, bl.HelloAck):
                return f

    def command(self, step: int, current: float, enable: bool = True, damping: float = 1000.0) -> None:
        self.seq += 1
        self.send(bl.encode_command(self.seq, time.monotonic_ns(), step, current, damping, enable))

    def measurement(self) -> bl.Measurement:
        while True:
            f = bl.decode(self.sock.recv(2048))
            if isinstance(f, bl.Measurement):
                return f

    def close(self) -> None:
        self.sock.close()


def test_the_handshake_gives_the_period_of_the_clock_rate() -> None:
    with running(EmulatorConfig(port=0, rate=0.25)) as emu:
        c = Client(emu.address)
        ack = c.hello()
        assert ack.period_ns == 1_000_000
        assert ack.status & bl.Status.EMULATED and ack.status & bl.Status.LINKED
        assert not ack.status & bl.Status.ENABLED
        m = c.measurement()
        assert m.answers == bl.NO_STEP and not m.status & bl.Status.ENABLED
        c.close()


def test_a_command_from_a_sender_without_handshake_never_enables_the_drive() -> None:
    with running(EmulatorConfig(port=0, rate=0.25)) as emu:
        linked = Client(emu.address)
        linked.hello()
        intruder = Client(emu.address)
        for k in range(20):
            intruder.command(k, 50.0)
            m = linked.measurement()
            assert not m.status & bl.Status.ENABLED
            # The linked peer keeps the link, disabled: the drive has no watchdog to fault.
            linked.command(m.step, 0.0, enable=False)
        end = time.monotonic() + 2.0
        while emu.refused.get('not the linked peer', 0) < 20 and time.monotonic() < end:
            time.sleep(0.005)  # the emulator's thread reads them between its ticks
        assert emu.refused.get('not the linked peer', 0) == 20
        assert emu.faults == 0
        linked.close()
        intruder.close()


def test_no_command_for_4_ms_of_emulator_time_faults_the_drive_with_current_zero(tmp_path: Path) -> None:
    log = tmp_path / 'emu.csv'
    with running(EmulatorConfig(port=0, rate=0.25), log) as emu:
        c = Client(emu.address)
        c.hello()
        seen: dict[int, int] = {}
        for _ in range(40):
            m = c.measurement()
            seen[m.step] = m.status
            c.command(m.step, 5.0)
        # Silence (or, on a loaded machine, a late answer above already): the drive faults.
        while not m.status & bl.Status.FAULT_NO_COMMAND:
            m = c.measurement()
            seen[m.step] = m.status
        assert not m.status & bl.Status.ENABLED
        assert any('DRIVE FAULT' in line and 'no command for' in line for line in emu.lines)  # type: ignore[attr-defined]
        # A command now does not re-enable it: only a new handshake does.
        c.command(m.step, 5.0)
        for _ in range(5):
            assert c.measurement().status & bl.Status.FAULT_NO_COMMAND
        ack = c.hello()
        assert not ack.status & bl.Status.FAULT_NO_COMMAND
        c.close()
    cols = read_log(log)
    ticks = cols['tick']
    i_fault = next(i for i, st in enumerate(cols['status']) if int(st) & bl.Status.FAULT_NO_COMMAND)
    # The frames said so from that tick on.
    fault_tick = int(ticks[i_fault])
    assert seen[fault_tick] & bl.Status.FAULT_NO_COMMAND
    assert not seen[fault_tick - 1] & bl.Status.FAULT_NO_COMMAND
    # Faulted at the first tick at which the last command was more than 4 ms of emulator time (16 ms
    # of wall-clock time at rate 0.25) old, not later: the tick before it was within the 4 ms.
    age, late = cols['cmd_age_us'], cols['late_us']
    assert age[i_fault - 1] <= 16000.0 < age[i_fault] <= 16000.0 + 1000.0 + late[i_fault] + late[i_fault - 1]
    assert all(i == 0.0 for i in cols['current'][i_fault : i_fault + 5])
    assert cols['current'][i_fault - 1] == 5.0
    assert int(cols['status'][i_fault]) & bl.Status.FAULT_NO_COMMAND


def test_the_lockstep_check_equals_the_plant_stepped_in_process_to_1e_12(tmp_path: Path) -> None:
    """The client answers each measurement after a random delay (up to 3 periods): the emulator's
    tick n waits for the command of tick n-1, so every tick uses the command of its step."""
    log = tmp_path / 'emu.csv'
    params = BenchParams(damping=1500.0)
    rng = random.Random(3)
    n_steps = 300

    def law(k: int, theta: float) -> float:
        return 40.0 * (0.02 * (1.0 if k > 20 else 0.0) - theta) * 180.0 / 3.141592653589793

    got: dict[int, bl.Measurement] = {}
    with running(EmulatorConfig(port=0, rate=1.0, fault_time=0.1, lockstep_check=True), log, params) as emu:
        c = Client(emu.address)
        c.hello()
        m = c.measurement()
        n0 = m.step
        c.command(n0, 0.0, enable=True)
        # Ticks before the drive is enabled are at rest; from the first enabled tick on, step j is tick n0 + j.
        while True:
            m = c.measurement()
            if m.status & bl.Status.ENABLED and m.answers == m.step - 1:
                break
            c.command(m.step, 0.0)
        n0 = m.step
        for j in range(n_steps):
            assert m.step == n0 + j, 'a tick skipped a command'
            got[j] = m
            time.sleep(rng.choice((0.0, 0.0, 0.0002, 0.0007)))
            c.command(m.step, law(j, m.theta_out), damping=1500.0)
            m = c.measurement()
        assert emu.stale == 0
        c.close()
    plant = BenchPlant(params, DT)
    for j in range(n_steps):
        s = plant.output()
        assert_allclose(
            [got[j].theta_out, got[j].load_cell, got[j].piston, got[j].rrsa_current],
            [s.theta_out, s.load_cell, s.piston, s.rrsa_current],
            rtol=1e-12,
            atol=1e-15,
            err_msg=f'step {j}',
        )
        plant.advance(law(j, s.theta_out))
    cols = read_log(log)
    j0 = cols['tick'].index(float(n0))
    # The log holds the command each tick applied: that of the tick before.
    assert cols['cmd_step'][j0 + 1 : j0 + n_steps] == [float(n0 + j) for j in range(n_steps - 1)]


def test_bad_options_are_refused_with_one_line() -> None:
    with pytest.raises(EmulatorError, match='rate must be in'):
        EmulatorConfig(rate=0.0)
    with pytest.raises(EmulatorError, match='fault time'):
        EmulatorConfig(fault_time=0.0)
    with running(EmulatorConfig(port=0)) as emu, pytest.raises(EmulatorError, match='cannot listen on 127.0.0.1'):
        BenchEmulator(EmulatorConfig(port=emu.address[1]), BenchParams())


def test_a_wrong_version_hello_gets_an_answer_that_names_both_versions() -> None:
    with running(EmulatorConfig(port=0, rate=0.25)) as emu:
        c = Client(emu.address)
        data = bytearray(bl.encode_hello(1, 1))
        data[4:6] = (9).to_bytes(2, 'little')
        c.send(bytes(data))
        reply = c.sock.recv(2048)
        assert bl.decode(reply).kind == bl.Kind.HELLO_ACK  # type: ignore[union-attr]
        assert emu.refused == {'version': 1}
        c.close()
