"""ROS tools during a full-speed run: what ``ros2 node list`` / ``ros2 topic echo`` see.

ros2cli without a daemon starts a fresh node, spins it 0.5 s and reads the graph. Done here as it
does (:func:`rrsa_hil.graph.domain.what_a_tool_sees`, a process of its own each time), ten times in
a row against a graph running as fast as it goes, in each way of running it. Each probe spins
:data:`LISTEN_S` and notes when every name first showed up (polled every 10 ms): what a tool that
stopped after 0.5 s would have listed is what showed up before 0.5 s, and the longer listen bounds
how late the rest comes.

Found: a new participant learns a busy graph's *node names* (its ``ros_discovery_info`` sample, which
rmw sends once Fast DDS has matched the new reader) and, less often, its topics over Fast DDS's
endpoint discovery, whose repair runs on fixed timers (EDP heartbeat 1 s, NACK response 100 ms, not
settable from the XML profile). Here: 0.03-0.48 s; on the CI machine one probe in ten after 0.5 s,
in ``--compose all`` too. So every name must come within :data:`LISTEN_S` every time, and within
0.5 s in most probes (README "Running the graph").
"""

from __future__ import annotations

import json
from pathlib import Path

import graphkit as gk
import pytest

from rrsa_hil.config.scenario import load
from rrsa_hil.graph.domain import ROS2CLI_SPIN_S, what_a_tool_sees
from rrsa_hil.graph.plan import nodes_for
from rrsa_hil.graph.run import GraphRun
from rrsa_msgs_py import contract as C

pytestmark = [pytest.mark.ros, pytest.mark.slow]

PROBES = 10
#: How long each probe listens: the bound on how late a name may come (before the run's Fast DDS
#: profile, node names came up to 2.8 s late: the 3 s participant announcement).
LISTEN_S = 2.0
#: Probes of :data:`PROBES` in which a name may come after ros2cli's 0.5 s.
LATE_ALLOWED = 3


def _late(seen: list[dict], names: set[str], within: float) -> list[tuple[int, list[str]]]:
    """(probe, names not seen within ``within`` s) for each probe that missed some."""
    out = []
    for i, got in enumerate(seen):
        first = got['first_seen_s']
        late = sorted(n for n in names if first.get(n, float('inf')) > within)
        if late:
            out.append((i, late))
    return out


@pytest.mark.parametrize('compose', [None, 'loop', 'all'], ids=['processes', 'composed', 'composed_with_recorder'])
def test_a_fresh_tool_finds_every_node_and_loop_topic_of_a_full_speed_run_within_half_a_second_most_times(
    ros_env: dict[str, str], tmp_path: Path, compose: str | None
) -> None:
    cfg = load('iso_b_70', {'duration': 120.0})  # longer than the probes take: the run is stopped after them
    nodes = set(nodes_for('hil'))
    topics = {t.name for t in C.topics_for_mode('hil', per_step=True)}
    with GraphRun(cfg, tmp_path / 'run', env=ros_env, quiet=True, compose=compose) as graph:
        stats = gk.stats_file(graph.out)
        gk.wait_step(graph.out, 1001, alive=gk.graph_alive(graph))
        seen = [what_a_tool_sees(ros_env, spin=LISTEN_S) for _ in range(PROBES)]
        running = json.loads(stats.read_text())
        assert all(p.popen.poll() is None for p in graph.procs), 'the run ended during the probes'
    assert running['steps'] < cfg.n_steps
    # What `ros2 topic echo` needs: every loop topic, with its type, every time.
    for got in seen:
        assert topics <= set(got['topics']), f'in {LISTEN_S} s the tool never saw {sorted(topics - set(got["topics"]))}'
        assert got['topics'][C.TOPIC_ROAD] == ['sensor_msgs/msg/JointState']
        assert nodes <= set(got['nodes']), f'in {LISTEN_S} s the tool never saw nodes {sorted(nodes - set(got["nodes"]))}'
    late_topics = _late(seen, topics, ROS2CLI_SPIN_S)
    late_nodes = _late(seen, nodes, ROS2CLI_SPIN_S)
    assert len(late_topics) <= LATE_ALLOWED, f'topics after {ROS2CLI_SPIN_S} s in {len(late_topics)} probes: {late_topics}'
    assert len(late_nodes) <= LATE_ALLOWED, f'nodes after {ROS2CLI_SPIN_S} s in {len(late_nodes)} probes: {late_nodes}'
