"""The loop's in-memory interfaces (ros2_control's state and command interfaces): one preallocated
float slot per field of every loop topic, in one flat list, the step's values passed by value.

Each node's step (:mod:`rrsa_qcm.road_profile_node` etc., the ``*Step`` components) reads its inputs
from and writes its outputs to these slots, whoever calls it:

* a node in its own process copies each decoded input message into its topic's slots, calls the
  step, and encodes its outputs from their slots (:meth:`LockstepNode.send`);
* the composed loop (:mod:`.loop`) calls the steps in the loop's schedule order on one shared
  :class:`Frame`: the slots an upstream step wrote are the inputs of the next; no message, no CDR.

The slots hold exactly the fields of the topic's message, in its layout's order
(``C.CODECS[topic].fields``), so the bytes encoded from them are the bytes a node publishes: a
field a step does not set stays 0.0 (what the message carries there). Pure Python, no rclpy.
"""

from __future__ import annotations

from .. import contract as C

#: Loop topics in the order a step produces them (docs/architecture.md "The loop schedule").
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
    C.TOPIC_POWER_MECH,
    C.TOPIC_POWER_ELEC,
    C.TOPIC_POWER_LOSS,
)


def schedule_rank(node: str, topic: str) -> tuple[int, int]:
    """The wait-set loop's order of a subscription: the recorder's after every other node's, then by
    :data:`SCHEDULE` (topics not in it last)."""
    return (int(node == C.NODE_RECORDER), SCHEDULE.index(topic) if topic in SCHEDULE else len(SCHEDULE))


class Frame:
    """The slots of every loop topic: ``values[offset(topic) + field index]``, float64 each.

    ``values`` is one flat list, preallocated once; a step stores floats into it (no allocation
    that grows). :attr:`spans` gives each topic's ``(start, stop)`` in it, :attr:`width` its length.
    """

    def __init__(self, topics: tuple[str, ...] = SCHEDULE) -> None:
        self.topics = tuple(t for t in topics if t in C.CODECS)
        self.spans: dict[str, tuple[int, int]] = {}
        at = 0
        for t in self.topics:
            n = len(C.CODECS[t].fields)
            self.spans[t] = (at, at + n)
            at += n
        self.width = at
        self.values: list[float] = [0.0] * at

    def offset(self, topic: str) -> int:
        """Index of the first field of ``topic`` in :attr:`values`."""
        return self.spans[topic][0]

    def index(self, topic: str, field: str) -> int:
        """Index of ``topic``'s ``field`` in :attr:`values` (``LayoutError`` for a field it does not have)."""
        return self.spans[topic][0] + C.CODECS[topic].index(field)

    def put(self, topic: str, values: tuple[float, ...]) -> None:
        """Copy one message's decoded values (``decode(buf)[1:]``) into ``topic``'s slots."""
        a, b = self.spans[topic]
        self.values[a:b] = values

    def get(self, topic: str) -> list[float]:
        """``topic``'s values, in its layout's order (a copy)."""
        a, b = self.spans[topic]
        return self.values[a:b]

    def encode(self, topic: str, k: int) -> bytes:
        """CDR bytes of ``topic`` at step ``k`` from its slots (what its publisher sends)."""
        a, b = self.spans[topic]
        return C.CODECS[topic].encode_values(k, *self.values[a:b])


class ProcessInterfaces:
    """The process's one :class:`Frame`, whether the composed loop steps its nodes (``in_loop``, set
    before the nodes are built), and the loop publishers of its nodes (topic -> rclpy publisher)."""

    def __init__(self) -> None:
        self.frame = Frame()
        self.in_loop = False
        self.publishers: dict[str, object] = {}


#: This process's interfaces.
PROCESS = ProcessInterfaces()
