"""Which node stopped a stalled loop: follow a waiting node's missing input to its publisher, and on.

When a loop node stops (killed, crashed, hung), the nodes that wait on its outputs stall, and
so do the nodes that wait on theirs: every one of them ends on its watchdog, and the first
watchdog to fire may be any of them. The node that stopped is the one at the end of the chain
"X misses topic T -> T's publisher (the topic table) -> what that publisher misses -> ...":
the first node on it that waits on nothing (a live node reports what it waits on; a stopped
node reports nothing). Plain data and the topic table only (no rclpy).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass

from .names import NODE_PACKAGES
from .topics import TOPICS, topic


def runs_in(node: str, mode: str) -> bool:
    """Whether ``node`` is part of a ``mode`` graph: every topic it publishes exists in that mode
    (``rrsa_controller`` publishes the vehicle-only damper force, ``bench_plant`` the hil-only
    measured rotation; /rrsa/current has both as publishers, one per mode)."""
    return all(mode in t.modes for t in TOPICS if node in t.publishers)


def publishers_of(name: str, mode: str) -> tuple[str, ...]:
    """The nodes that publish topic ``name`` in a ``mode`` graph (none for an unknown topic)."""
    try:
        spec = topic(name)
    except KeyError:
        return ()
    return tuple(p for p in spec.publishers if p in NODE_PACKAGES and runs_in(p, mode))


def missing_topics(waiting: str) -> tuple[str, ...]:
    """The topics of a node's 'waiting for' report (``'/a step 12, /b step 11'`` -> ``('/a', '/b')``)."""
    parts = (p.strip() for p in waiting.split(','))
    return tuple(p.split(' step ')[0].strip() for p in parts if p)


@dataclass(frozen=True)
class Stall:
    """Where a chain of waiting nodes ends."""

    #: The node whose watchdog fired, the publisher of its missing input, and so on; ends with
    #: :attr:`stopped`, or (no node stopped) with the first node met twice.
    chain: tuple[str, ...]
    #: The first node of the chain that waits on nothing: the one that stopped (None: every node
    #: of the chain waits on the next, e.g. a lost message; or the inputs have no publisher).
    stopped: str | None

    def describe(self) -> str:
        """One clause for a watchdog message ('' when the node that fired is the one that stopped)."""
        if self.stopped is not None and len(self.chain) < 2:
            return ''
        links = ', '.join(f'{a} waits on {b}' for a, b in zip(self.chain, self.chain[1:], strict=False))
        if self.stopped is None:
            return f'no node stopped that these wait on ({links or self.chain[0] + " waits on no publisher"})'
        return f'the node that stopped: {self.stopped} ({links}, which waits on no input)'


def stopped_node(start: str, waiting: Mapping[str, Sequence[str]], mode: str, present: Collection[str] = ()) -> Stall:
    """Follow ``start``'s missing inputs (``waiting``: node -> topics it misses; a node not in it
    waits on nothing) through their publishers in a ``mode`` graph to the first node that waits
    on nothing. Inputs are tried in their order, the first chain that ends on such a node wins.
    ``present``: the nodes known to be in the run (their reports seen); of a topic's possible
    publishers those are taken (``bench_io`` in place of ``bench_plant``), all when none is."""

    def pubs_of(name: str) -> tuple[str, ...]:
        pubs = publishers_of(name, mode)
        return tuple(p for p in pubs if p in present) or pubs

    def follow(path: tuple[str, ...]) -> tuple[str, ...] | None:
        node = path[-1]
        missing = waiting.get(node, ())
        if not missing:
            return path
        for name in missing:
            for pub in pubs_of(name):
                if pub not in path:
                    found = follow((*path, pub))
                    if found is not None:
                        return found
        return None

    found = follow((start,))
    if found is not None:
        return Stall(found, found[-1])
    # No node that waits on nothing: the chain of first publishers, up to the first node met twice.
    chain = [start]
    while True:
        pubs = [p for t in waiting.get(chain[-1], ()) for p in pubs_of(t)]
        if not pubs:
            return Stall(tuple(chain), None)
        chain.append(pubs[0])
        if pubs[0] in chain[:-1]:
            return Stall(tuple(chain), None)
