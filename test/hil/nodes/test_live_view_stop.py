"""The live view stops cleanly: a stop signal inside rclpy's message deserialization stays a KeyboardInterrupt."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from types import FrameType

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.serialization import serialize_message

from rrsa_hil.nodes.live_view import deserialize

#: Stop signals sent while deserializing; without the fix most of them (9 in 10 here) came out as a TypeError.
TRIALS = 200


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt  # what rrsa_msgs_py.lockstep's stop handler does


@pytest.fixture
def alarm() -> Iterator[None]:
    old = signal.signal(signal.SIGALRM, _interrupt)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)


def _diagnostics() -> bytes:
    # Large enough that the signal usually lands in the Python constructors rclpy calls.
    status = [DiagnosticStatus(name=f'node{i}', message='x' * 50, values=[KeyValue(key='k', value='v')] * 5) for i in range(20)]
    return bytes(serialize_message(DiagnosticArray(status=status)))


def test_a_stop_signal_while_a_diagnostics_message_is_decoded_is_a_keyboard_interrupt(alarm: None) -> None:
    buf = _diagnostics()
    ends: dict[str, int] = {}
    for trial in range(TRIALS):
        signal.setitimer(signal.ITIMER_REAL, 0.0002 + (trial % 8) * 0.0001)
        try:
            while True:
                deserialize(buf, DiagnosticArray)
        except KeyboardInterrupt:
            ends['interrupt'] = ends.get('interrupt', 0) + 1
        except TypeError as exc:  # the bug: the node ended with this traceback
            ends[repr(exc)] = ends.get(repr(exc), 0) + 1
    assert ends == {'interrupt': TRIALS}


def test_a_message_that_is_no_message_is_still_a_type_error() -> None:
    with pytest.raises(TypeError):
        deserialize('not bytes', DiagnosticArray)  # type: ignore[arg-type]


def test_the_decoded_message_is_the_one_sent() -> None:
    msg = deserialize(_diagnostics(), DiagnosticArray)
    assert [s.name for s in msg.status] == [f'node{i}' for i in range(20)]
