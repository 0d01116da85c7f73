"""The composed loop's publisher thread (rrsa_msgs_py.lockstep.loop.TopicPublisher) for readers outside
the process: at full speed every step the loop offered; paced and behind, each topic thinned to an even
200 Hz (the live view's steps), every other step dropped and counted, never waited for."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import pytest

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.lockstep.loop import THIN_BACKLOG, THIN_EVERY, RealtimeTopic, TopicPublisher


class _Pub:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def publish(self, data: bytes) -> None:
        self.sent.append(data)


def _outbox(n_steps: int) -> tuple[RealtimeTopic, _Pub]:
    codec = C.CODECS[C.TOPIC_MEASURED]
    frame: Any = SimpleNamespace(spans={C.TOPIC_MEASURED: (0, codec.n_values)}, values=[0.5] * codec.n_values)
    pub = _Pub()
    box = RealtimeTopic(C.TOPIC_MEASURED, frame, pub, depth=4096)
    box.matched = True
    for k in range(n_steps):
        box.offer(k)
    return box, pub


def _steps(pub: _Pub) -> list[int]:
    """The steps of the messages published (each message's stamp)."""
    return [int(C.CODECS[C.TOPIC_MEASURED].decode(b)[0]) for b in pub.sent]


@pytest.mark.parametrize('rate', [0.0, 1.0], ids=['full_speed', 'paced'])
def test_every_step_offered_is_published_or_dropped_and_counted_once(rate: float) -> None:
    box, pub = _outbox(1000)
    TopicPublisher([box], SimpleNamespace(rate=rate))._publish()  # type: ignore[arg-type]
    assert box.published + box.dropped == 1000
    steps = _steps(pub)
    assert len(steps) == box.published and steps == sorted(set(steps))
    if rate == 0.0:  # full speed: no deadline, every step goes out
        assert steps == list(range(1000))


def test_a_paced_publisher_behind_thins_to_the_live_views_steps_and_publishes_the_last_ones_whole() -> None:
    box, pub = _outbox(1000)
    TopicPublisher([box], SimpleNamespace(rate=1.0))._publish()  # type: ignore[arg-type]
    behind = 1000 - THIN_BACKLOG
    want = [k for k in range(behind) if k % THIN_EVERY == 0] + list(range(behind, 1000))
    assert _steps(pub) == want
    assert box.published == len(want) and box.dropped == 1000 - len(want)


def test_the_thinned_rate_is_the_live_views_default_rate() -> None:
    from rrsa_hil.nodes.live_view import DEFAULT_RATE_HZ
    from rrsa_msgs_py.lockstep.loop import THIN_HZ

    assert THIN_HZ == DEFAULT_RATE_HZ and THIN_EVERY * DEFAULT_RATE_HZ == C.STEP_HZ
