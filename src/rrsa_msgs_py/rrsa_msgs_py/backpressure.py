"""One backpressure publisher: publish on a reliable keep_all writer, waiting while its history is full.

With reliable keep_all QoS a writer keeps every sample that a matched reader has not
acknowledged yet. When that history is full (a subscriber, usually the recorder, lags behind)
``publish`` fails with an ``RCLError`` (Fast DDS: after its 100 ms blocking write). Dropping the
sample would break the lockstep or the replay, so the publisher waits for the subscriber
instead, within a bound: a subscriber that stopped taking messages must not hang the process.

Both the lockstep nodes (:class:`rrsa_msgs_py.lockstep.LockstepNode`) and the bag player use
:class:`Backpressure`; they differ only in their bound, their back-off and whether they serve
their node while they wait.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rclpy.context import Context
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl

RCLError = _rclpy_impl.RCLError
#: Default pause between two attempts while a history is full, s.
BACKOFF_S = 0.001


class PublishStalled(Exception):
    """A writer's history stayed full for longer than the bound: a subscriber stopped taking messages."""

    def __init__(self, topic: str, waited_s: float) -> None:
        self.topic = topic
        #: How long the publisher waited, s.
        self.waited_s = waited_s
        super().__init__(f'{topic} could not be published for {waited_s:.1f} s (a subscriber stopped taking it)')


class Backpressure:
    """How the publishers of one node wait while a writer's history is full.

    ``timeout_s``: longest wait for one sample, s (then :class:`PublishStalled`).
    ``backoff_s``: pause between two attempts, s.
    ``serve``: called before each pause (e.g. to keep the node's parameter services answering).
    ``context``: when given, a wait ends with ``ExternalShutdownException`` once it is shut down.
    """

    def __init__(
        self,
        timeout_s: float,
        *,
        backoff_s: float = BACKOFF_S,
        serve: Callable[[], None] | None = None,
        context: Context | None = None,
    ) -> None:
        self.timeout_s = timeout_s
        self.backoff_s = backoff_s
        self.serve = serve
        self.context = context
        #: Publishes that had to wait for a lagging subscriber (reported by the node).
        self.waits = 0

    def publish(self, send: Callable[[Any], None], data: Any, topic: str) -> None:
        """``send(data)``; while the history is full, wait (see :meth:`wait`)."""
        try:
            send(data)
        except RCLError:
            self.wait(send, data, topic)

    def wait(self, send: Callable[[Any], None], data: Any, topic: str) -> None:
        """Retry ``send(data)`` after it failed once because the history of ``topic`` was full.

        The hot path calls ``send`` itself and comes here only on failure, so a publish that
        does not wait costs nothing more than the bare ``send``.
        """
        self.waits += 1
        t0 = time.monotonic()
        while True:
            if self.context is not None and not self.context.ok():
                raise ExternalShutdownException()
            if self.serve is not None:
                self.serve()
            time.sleep(self.backoff_s)
            try:
                send(data)
                return
            except RCLError:
                waited = time.monotonic() - t0
                if waited > self.timeout_s:
                    raise PublishStalled(topic, waited) from None
