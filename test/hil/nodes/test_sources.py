"""The recorder's source filter: messages of a writer the graph does not name yet are held until it
does, then recorded (the run's own node) or counted and dropped (another's); at the bag's end one
still unnamed is recorded."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from rrsa_hil.nodes.sources import GID_BYTES, OWN_NODES, SourceFilter
from rrsa_msgs_py import contract as C

pytestmark = pytest.mark.ros  # loads rcl's library (ctypes), no ROS graph


@dataclass
class _Info:
    endpoint_gid: bytes
    node_name: str
    node_namespace: str = '/'


@dataclass
class _Graph:
    """A node's graph view: the writers it names per topic."""

    writers: dict[str, list[_Info]] = field(default_factory=dict)

    def get_publishers_info_by_topic(self, topic: str) -> list[_Info]:
        return self.writers.get(topic, [])


def _gid(n: int) -> bytes:
    return bytes([n]) * GID_BYTES


def test_held_messages_go_in_once_the_graph_names_an_own_node_and_are_counted_for_a_foreign_one() -> None:
    graph = _Graph()
    warnings: list[str] = []
    f = SourceFilter(graph, warnings.append, hold=frozenset({'/bench/damping'}))
    try:
        f.held = {_gid(1): [('/bench/damping', b'own')], _gid(2): [('/bench/damping', b'a'), ('/bench/damping', b'b')]}
        got: list[tuple[str, bytes]] = []
        f.release(lambda t, d: got.append((t, d)))
        assert got == [] and set(f.held) == {_gid(1), _gid(2)}  # nobody named yet: still held
        graph.writers['/bench/damping'] = [_Info(_gid(1), 'bench_plant'), _Info(_gid(2), 'stray_damping')]
        f.release(lambda t, d: got.append((t, d)))
        assert got == [('/bench/damping', b'own')] and f.held == {}
        assert f.foreign == {('/bench/damping', '/stray_damping'): 2} and f.dropped == 2
        assert warnings == ['/bench/damping: messages of /stray_damping, which is not a node of this run: not recorded']
    finally:
        f.close()


def test_at_the_end_a_writer_the_graph_never_named_is_recorded_and_said_so() -> None:
    warnings: list[str] = []
    f = SourceFilter(_Graph(), warnings.append, hold=frozenset({'/parameter_events'}))
    try:
        f.held = {_gid(3): [('/parameter_events', b'x')]}
        got: list[tuple[str, bytes]] = []
        f.release(lambda t, d: got.append((t, d)), final=True)
        assert got == [('/parameter_events', b'x')] and f.held == {} and f.dropped == 0
        assert warnings == ['/parameter_events: 1 message(s) of a publisher the graph never named: recorded']
    finally:
        f.close()


def test_every_node_of_the_graph_is_one_whose_messages_are_recorded() -> None:
    assert set(C.NODE_PACKAGES) <= OWN_NODES and C.NODE_BENCH_IO in OWN_NODES
