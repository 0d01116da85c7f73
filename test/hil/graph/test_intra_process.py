"""The composed graph's loop: the same bag as a process per node, and outside readers still served."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rrsa_hil.bag.io import read_messages
from rrsa_hil.bag.reader import read_run
from rrsa_hil.bag.runfiles import STATS_FILE
from rrsa_hil.config.scenario import load
from rrsa_hil.graph.run import GraphRun
from rrsa_msgs_py import contract as C

pytestmark = [pytest.mark.ros, pytest.mark.slow]

#: A subscriber in a process of its own: every step of /rrsa/measured it receives, as JSON on stdout,
#: once it has the run's last step (argv[1]) or after argv[2] s.
SUBSCRIBER = r"""
import json, sys, time
import rclpy
from rrsa_msgs_py import contract as C
last, limit = int(sys.argv[1]), float(sys.argv[2])
rclpy.init()
node = rclpy.create_node('outside_reader')
spec = C.topic(C.TOPIC_MEASURED)
dec = C.CODECS[C.TOPIC_MEASURED].decode
steps = []
node.create_subscription(spec.msg_class, spec.name, lambda b: steps.append(int(dec(b)[0])),
                         C.qos_profile(spec.qos_spec), raw=True)
print('ready', flush=True)
t0 = time.monotonic()
while time.monotonic() - t0 < limit and (not steps or steps[-1] < last):
    rclpy.spin_once(node, timeout_sec=0.05)
print(json.dumps(steps), flush=True)
node.destroy_node()
rclpy.shutdown()
"""


def _per_step_raw(bag: Path) -> dict[str, list[bytes]]:
    """Every per-step topic's messages (CDR bytes) in bag order."""
    names = [t.name for t in C.topics_for_mode('hil', per_step=True)]
    return {t: [m for _, m in rows] for t, rows in read_messages(bag, names, raw=True).items()}


def test_a_composed_run_records_the_same_bytes_as_a_process_per_node(ros_env: dict[str, str], tmp_path: Path) -> None:
    cfg = load('iso_b_70', {'duration': 1.0})
    bags = {}
    for compose in (None, 'all'):
        with GraphRun(cfg, tmp_path / f'run_{compose}', env=ros_env, quiet=True, compose=compose) as graph:
            code, message = graph.wait(timeout=300)
        assert code == 0, message
        bags[compose] = _per_step_raw(graph.bag)
    split, composed = bags[None], bags['all']
    assert set(split) == set(composed)
    for topic in split:
        assert len(composed[topic]) == len(split[topic]) == cfg.n_steps, topic
        assert composed[topic] == split[topic], topic


def test_an_outside_subscriber_gets_the_steps_from_its_match_on_in_order_and_each_one_lost_is_counted(
    ros_env: dict[str, str], tmp_path: Path
) -> None:
    # Paced at half real time: 3 s of run take 6 s of wall time, the subscriber matches mid-run. Its
    # spin_once reader may be too slow for 2 kHz: what the loop's publisher thread drops for it is
    # counted per topic in the stats (never waited for), and the bag still has every step.
    cfg = load('iso_b_70', {'duration': 3.0})
    n = cfg.n_steps
    with GraphRun(cfg, tmp_path / 'run', env=ros_env, quiet=True, compose='all', rate=0.5) as graph:
        log = graph.out / 'logs' / 'graph.log'
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60 and not (log.exists() and 'starting' in log.read_text()):
            time.sleep(0.05)
        reader = subprocess.Popen(
            [sys.executable, '-c', SUBSCRIBER, str(n - 1), '60'],
            env=ros_env,
            stdout=subprocess.PIPE,
            text=True,
        )
        code, message = graph.wait(timeout=300)
        out, _ = reader.communicate(timeout=90)
    assert code == 0, message
    steps = json.loads(out.splitlines()[-1])
    assert steps, 'the outside subscriber received nothing'
    assert steps == sorted(set(steps)), 'a step repeated or out of order'
    stats = json.loads((graph.out / STATS_FILE).read_text())
    tool = stats['loop']['topics'][C.TOPIC_MEASURED]
    matched = tool['matched_at_step']
    assert matched is not None and matched <= steps[0] < n - 1
    # Every step from the match on was published (the reader got it) or dropped (counted), none twice.
    assert tool['published'] + tool['dropped'] == n - matched
    assert len(steps) == tool['published'], (len(steps), tool)
    bag = read_run(graph.bag)
    assert bag.duplicates == 0
    for spec in C.topics_for_mode('hil', per_step=True):
        assert bag.counts[spec.name] == n, spec.name
    assert stats['duplicate_steps'] == 0
