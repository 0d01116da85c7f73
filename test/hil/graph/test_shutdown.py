"""The launcher's shutdown ladder (SIGINT -> SIGTERM -> SIGKILL, as ros2/launch), its stop signals and the domain lock."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from rrsa_hil.errors import HilError
from rrsa_hil.graph.domain import held_domain, pick_domain
from rrsa_hil.graph.processes import SIGKILL_TIMEOUT, SIGTERM_TIMEOUT, Interrupted, StopSignals, stop_processes

# A process that reports each signal it gets on stdout and ignores those in IGNORE.
CHILD = r"""
import signal, sys, time
ignore = set(sys.argv[1].split(',')) if sys.argv[1] else set()
def on(sig, frame):
    print(signal.Signals(sig).name, flush=True)
    if signal.Signals(sig).name not in ignore:
        sys.exit(0)
signal.signal(signal.SIGINT, on)
signal.signal(signal.SIGTERM, on)
print('READY', flush=True)
while True:
    time.sleep(0.01)
"""


def _child(ignore: str) -> subprocess.Popen[str]:
    p = subprocess.Popen([sys.executable, '-c', CHILD, ignore], stdout=subprocess.PIPE, text=True, start_new_session=True)
    assert p.stdout is not None and p.stdout.readline().strip() == 'READY'
    return p


def test_defaults_are_ros2_launch_s() -> None:
    assert SIGTERM_TIMEOUT == SIGKILL_TIMEOUT == 5.0


@pytest.mark.parametrize(
    ('ignore', 'seen', 'code'),
    [
        ('', ['SIGINT'], 0),
        ('SIGINT', ['SIGINT', 'SIGTERM'], 0),
        ('SIGINT,SIGTERM', ['SIGINT', 'SIGTERM'], -signal.SIGKILL),
    ],
    ids=['sigint', 'sigterm', 'sigkill'],
)
def test_stop_escalates_only_as_far_as_needed(ignore: str, seen: list[str], code: int) -> None:
    procs = [_child(ignore), _child(ignore)]
    t0 = time.monotonic()
    stop_processes(procs, sigterm_timeout=0.5, sigkill_timeout=0.5)
    elapsed = time.monotonic() - t0
    for p in procs:
        out, _ = p.communicate(timeout=5)
        assert p.returncode == code
        assert out.split() == seen
    # Both processes share each timeout (not one after the other).
    assert elapsed < 0.5 * (len(seen) if code < 0 else len(seen) - 1) + 1.0


def test_a_held_domain_is_not_picked_again() -> None:
    ids = [990, 991]  # lock files only: no DDS participant here, and no other test uses these
    with held_domain(ids) as a:
        b, fh = pick_domain(ids)
        try:
            assert {a, b} == set(ids)
            with pytest.raises(HilError, match='no free ROS domain ID'):
                pick_domain(ids)
            t0 = time.monotonic()
            with pytest.raises(HilError, match=r'waited 0.6 s'):
                pick_domain(ids, wait=0.6)
            assert time.monotonic() - t0 >= 0.6
        finally:
            fh.close()
    with held_domain([a]) as again:  # released with the block
        assert again == a


def test_a_process_not_yet_handling_stop_signals_gets_sigterm_and_leaves_no_traceback() -> None:
    # Still importing (no SIGTERM handler yet): SIGINT would raise a KeyboardInterrupt traceback in its log.
    p = subprocess.Popen(
        [sys.executable, '-c', "import time; print('READY', flush=True); time.sleep(30)"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    assert p.stdout is not None and p.stdout.readline().strip() == 'READY'
    stop_processes([p], sigterm_timeout=5.0, sigkill_timeout=5.0)
    _, err = p.communicate(timeout=5)
    assert p.returncode == -signal.SIGTERM
    assert 'Traceback' not in err and 'KeyboardInterrupt' not in err, err


def _raise_pending() -> None:
    """Let a signal sent to this process run its handler (the main thread, between bytecodes)."""
    for _ in range(200):
        time.sleep(0.005)


def test_the_first_stop_signal_interrupts_once_and_later_ones_are_only_counted() -> None:
    signals = StopSignals().install()
    try:
        signals.arm()
        with pytest.raises(Interrupted) as caught:  # noqa: PT012 - the signal must arrive inside the block
            os.kill(os.getpid(), signal.SIGTERM)
            _raise_pending()
        assert caught.value.signame == 'SIGTERM'
        os.kill(os.getpid(), signal.SIGTERM)  # a second one: counted, not raised
        _raise_pending()
        assert signals.received == ['SIGTERM', 'SIGTERM'] and signals.first == 'SIGTERM'
    finally:
        signals.restore()


def test_a_stop_signal_while_a_process_starts_interrupts_at_the_end_of_the_start() -> None:
    signals = StopSignals().install()
    reached = []
    try:
        signals.arm()
        with pytest.raises(Interrupted), signals.deferred():  # noqa: PT012 - the signal must arrive inside the block
            os.kill(os.getpid(), signal.SIGTERM)
            _raise_pending()
            reached.append('end of the block')
        assert reached == ['end of the block']
    finally:
        signals.restore()


def test_a_stop_signal_before_the_run_arms_interrupts_when_it_does() -> None:
    signals = StopSignals().install()
    try:
        os.kill(os.getpid(), signal.SIGTERM)  # while the launcher's modules load
        _raise_pending()
        with pytest.raises(Interrupted):
            signals.arm()
    finally:
        signals.restore()
