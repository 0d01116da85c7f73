"""In-process hand-off of loop messages between the nodes of one process (rclcpp's IntraProcessManager).

A composed process (``rrsa_hil``'s ``graph``) holds the whole loop; without this every loop message
went through rmw and Fast DDS (into the writer's history, to the local reader, out of its history
by ``take_message``): ~180 us of a step's 500. With it, a loop publisher
(:meth:`LockstepNode.loop_publisher`) hands each message, the very bytes it would publish, to the
loop subscriptions of its own process:

* through one process-wide FIFO (:data:`HANDOFF`), drained by the spin loop
  (:func:`~rrsa_msgs_py.lockstep.spin.spin_nodes`), never by recursion: a node's step publishes, the
  next node's step runs from the FIFO, not inside the publish;
* to the subscribers of a topic in the wait-set loop's order (the recorder last), so a step is
  taken in the same order as over DDS, and the bag is the same message for message;
* over DDS too, only while a reader outside the process is matched
  (``get_subscription_count()`` above the local subscriptions), checked at each publish: a tool that
  subscribes mid-run (``ros2 topic echo``, the live view, a recorder of its own) gets every message
  from its match on.

The local subscriptions stay DDS subscriptions (``ros2 topic info`` and the start gate count them);
every loop topic has one publisher node (the contract's), so when it is in this process a DDS sample
on a local subscription is a copy of one handed over already: the spin loop takes it (a keep-all
history must not fill) and drops it.

Off with :data:`~rrsa_msgs_py.envvars.INTRA_PROCESS_ENV` ``=0`` (to compare) and with the events
executor (which has no FIFO drain).
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable
from typing import Any

from .. import contract as C
from ..envvars import EXECUTOR_ENV, INTRA_PROCESS_ENV

#: A loop subscription's callback (CDR bytes of one message).
Callback = Callable[[bytes], None]

#: The process's messages handed over and not yet delivered: (callback, bytes), in publish order.
HANDOFF: deque[tuple[Callback, bytes]] = deque()

#: Loop topics in the order a step produces them (README "The loop schedule").
SCHEDULE = (
    C.TOPIC_CLOCK,
    C.TOPIC_ROAD,
    C.TOPIC_REFERENCE,
    C.TOPIC_MEASURED,
    C.TOPIC_LOAD_CELL,
    C.TOPIC_KOLLMORGEN_CURRENT,
    C.TOPIC_DAMPER_FORCE,
    C.TOPIC_QC_STATE,
    C.TOPIC_RRSA_CURRENT,
)


def schedule_rank(node: str, topic: str) -> tuple[int, int]:
    """The wait-set loop's order of a subscription: the recorder's after every other node's, then by
    :data:`SCHEDULE` (topics not in it last)."""
    return (int(node == C.NODE_RECORDER), SCHEDULE.index(topic) if topic in SCHEDULE else len(SCHEDULE))


def intra_process_enabled(env: dict[str, str] | None = None) -> bool:
    """Whether the environment leaves the hand-off on (default on; ``0`` off; off with the events executor)."""
    e = os.environ if env is None else env
    return e.get(INTRA_PROCESS_ENV, '1') != '0' and (e.get(EXECUTOR_ENV, '') or 'waitset') == 'waitset'


class IntraProcess:
    """The process's registry: per loop topic, its local publishers and subscriptions (in loop order)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        #: topic -> [(rank, node name, callback)], sorted by rank (a stable sort: build order after).
        self._rows: dict[str, list[tuple[tuple[int, int], str, Callback]]] = {}
        #: topic -> the callbacks of :attr:`_rows`, the same list object for the topic's lifetime
        #: (a publisher holds it).
        self._cbs: dict[str, list[Callback]] = {}
        #: topic -> node names of this process with a loop publisher of it.
        self._pubs: dict[str, set[str]] = {}

    def add_publisher(self, topic: str, node: str) -> None:
        self._pubs.setdefault(topic, set()).add(node)

    def add_subscription(self, topic: str, node: str, cb: Callback) -> None:
        rows = self._rows.setdefault(topic, [])
        rows.append((schedule_rank(node, topic), node, cb))
        rows.sort(key=lambda r: r[0])
        self.callbacks(topic)[:] = [r[2] for r in rows]

    def remove_node(self, node: str) -> None:
        """A node of the process is destroyed: it neither publishes nor receives any more."""
        for topic, rows in self._rows.items():
            rows[:] = [r for r in rows if r[1] != node]
            self.callbacks(topic)[:] = [r[2] for r in rows]
        for names in self._pubs.values():
            names.discard(node)

    def local_source(self, topic: str) -> bool:
        """Whether the publisher of ``topic`` is in this process (its DDS samples here are copies)."""
        return self.enabled and bool(self._pubs.get(topic))

    def callbacks(self, topic: str) -> list[Callback]:
        """The local subscriptions' callbacks of ``topic`` in loop order (a live list)."""
        return self._cbs.setdefault(topic, [])


#: This process's registry.
INTRA = IntraProcess(intra_process_enabled())


def intra_publisher(pub: Any, topic: str, node: str, publish: Callable[[bytes], None]) -> Callable[[bytes], None]:
    """``publish`` with the hand-off: ``data`` to the local subscriptions of ``topic`` (queued on
    :data:`HANDOFF`), and over DDS only while a reader outside the process is matched. ``publish``
    itself when the hand-off is off."""
    if not INTRA.enabled:
        return publish
    INTRA.add_publisher(topic, node)
    cbs = INTRA.callbacks(topic)
    queue = HANDOFF.append
    count = pub.get_subscription_count

    def send(data: bytes) -> None:
        if cbs:
            for cb in cbs:
                queue((cb, data))
            if count() <= len(cbs):
                return
        publish(data)

    return send
