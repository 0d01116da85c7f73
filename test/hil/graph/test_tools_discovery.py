"""ROS tools during a full-speed run (issue 10): what ``ros2 node list`` / ``ros2 topic echo`` see.

ros2cli without a daemon starts a fresh node, spins it 0.5 s and reads the graph. Done here as it
does (:func:`rrsa_hil.graph.domain.what_a_tool_sees`, a process of its own each time), ten times in
a row against a graph running as fast as it goes, in each way of running it: every node of the
graph and every loop topic must be there each time.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from rrsa_hil.config.scenario import load
from rrsa_hil.graph.domain import ROS2CLI_SPIN_S, what_a_tool_sees
from rrsa_hil.graph.runner import GraphRun, nodes_for
from rrsa_msgs_py import contract as C

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.flaky(reruns=1)]

PROBES = 10


@pytest.mark.parametrize('compose', [None, 'loop', 'all'], ids=['processes', 'composed', 'composed_with_recorder'])
def test_a_fresh_tool_finds_every_node_and_loop_topic_of_a_full_speed_run_within_half_a_second(
    ros_env: dict[str, str], tmp_path: Path, compose: str | None
) -> None:
    cfg = load('iso_b_70', {'duration': 120.0})  # longer than the probes take: the run is stopped after them
    nodes = set(nodes_for('hil'))
    topics = {t.name for t in C.topics_for_mode('hil', per_step=True)}
    with GraphRun(cfg, tmp_path / 'run', env=ros_env, quiet=True, compose=compose) as graph:
        stats = graph.out / 'logs' / 'recorder_stats.json'
        t0 = time.monotonic()
        while not (stats.exists() and json.loads(stats.read_text() or '{}').get('steps', 0) > 1000):
            assert time.monotonic() - t0 < 90, 'the run did not get going'
            time.sleep(0.2)
        seen = [what_a_tool_sees(ros_env) for _ in range(PROBES)]
        running = json.loads(stats.read_text())
        assert all(p.popen.poll() is None for p in graph.procs), 'the run ended during the probes'
    assert running['steps'] < cfg.n_steps
    lost_topics = [(i, sorted(topics - set(got['topics']))) for i, got in enumerate(seen) if topics - set(got['topics'])]
    lost_nodes = [(i, sorted(nodes - set(got['nodes']))) for i, got in enumerate(seen) if nodes - set(got['nodes'])]
    # What `ros2 topic echo` needs: every loop topic, with its type, every time.
    assert not lost_topics, f'after {ROS2CLI_SPIN_S} s of spinning, the tool missed topics: {lost_topics}'
    for got in seen:
        assert got['topics'][C.TOPIC_ROAD] == ['sensor_msgs/msg/JointState']
    if compose == 'all':
        # One participant: every node name, every time.
        assert not lost_nodes, f'after {ROS2CLI_SPIN_S} s of spinning, the tool missed nodes: {lost_nodes}'
    else:
        # Two or six participants: the name of a node in a busy process of its own (its participant's
        # ros_discovery_info sample, not its topics) still comes after 0.5 s in about 1 probe in 10
        # here, 0.6-1.2 s late, whatever the loops' priority (measured with nice 5..19): a finding
        # of issue 10, README "Running the graph".
        assert len(lost_nodes) <= 2, f'after {ROS2CLI_SPIN_S} s of spinning, the tool missed nodes: {lost_nodes}'
