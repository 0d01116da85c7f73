"""/clock at the road profile's clock_rate (not per step): the bag holds it at that rate and says so."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from rrsa_hil.bag.io import iter_messages
from rrsa_hil.bag.reader import read_run
from rrsa_hil.config.scenario import load
from rrsa_hil.graph.run import GraphRun
from rrsa_hil.nodes.recorder import CLOCK_RATE_KEY
from rrsa_msgs_py import contract as C

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_a_run_records_clock_every_twenty_steps_at_200_hz_and_every_step_of_the_loop(
    ros_env: dict[str, str], tmp_path: Path
) -> None:
    cfg = load('iso_b_70', {'duration': 1.0, 'road_profile.clock_rate': 200.0})
    n = cfg.n_steps
    with GraphRun(cfg, tmp_path / 'run', env=ros_env, quiet=True, compose='all') as graph:
        code, message = graph.wait(timeout=300)
    assert code == 0, message
    clock = [(t_ns, C.CODECS[C.TOPIC_CLOCK].decode(m)[0]) for _, t_ns, m in iter_messages(graph.bag, [C.TOPIC_CLOCK], raw=True)]
    assert [k for _, k in clock] == list(range(0, n, 20))
    # Logged at its own sim time.
    assert [t for t, _ in clock] == [k * C.STEP_NS for k in range(0, n, 20)]
    bag = read_run(graph.bag)
    assert bag.steps == n and bag.duplicates == 0
    for spec in C.topics_for_mode('hil', per_step=True):
        assert bag.counts[spec.name] == n, spec.name
    meta = yaml.safe_load((graph.bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert float(meta['custom_data'][CLOCK_RATE_KEY]) == pytest.approx(200.0, rel=1e-12)
