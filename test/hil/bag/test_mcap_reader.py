"""A run's bags read by readers independent of the ones the project writes and analyses with:
the MCAP of a graph run through ``mcap`` + ``mcap_ros2`` (mcap-ros2-support), the sqlite3 bag of
a run (``storage='sqlite3'``) through rosbags.

The graph runs on a ROS_DOMAIN_ID of its own (90..97, a lock file per ID), localhost only.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import pytest
import yaml
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from rrsa_hil.bag.io import bag_info
from rrsa_hil.bag.reader import read_run
from rrsa_hil.config.scenario import load
from rrsa_hil.graph.progress import bag_metrics
from rrsa_hil.graph.run import GraphRun
from rrsa_msgs_py import contract as C

pytestmark = pytest.mark.ros

DURATION = 0.25
N = round(DURATION * C.STEP_HZ) + 1
PER_STEP = [t.name for t in C.topics_for_mode('hil', per_step=True)]


def _record(out: Path, storage: str, env: dict[str, str]) -> Path:
    cfg = load('iso_b_70', {'duration': DURATION})
    with GraphRun(cfg, out, storage=storage, env=env, quiet=True) as run:
        code, message = run.wait(300)
    assert code == 0, message
    return out / 'bag'


@pytest.fixture(scope='module')
def mcap_bag(module_ros_env: dict[str, str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _record(tmp_path_factory.mktemp('mcap_run'), 'mcap', module_ros_env)


@pytest.fixture(scope='module')
def sqlite3_bag(module_ros_env: dict[str, str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _record(tmp_path_factory.mktemp('sqlite3_run'), 'sqlite3', module_ros_env)


def test_every_message_of_a_run_s_mcap_is_found_by_the_independent_mcap_reader_with_its_type(mcap_bag: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', DeprecationWarning)  # the module says: prefer make_reader
        from mcap_ros2.reader import read_ros2_messages
    from mcap.reader import make_reader

    (file,) = sorted(mcap_bag.glob('*.mcap'))
    expected = bag_info(mcap_bag)
    assert set(expected) == {t.name for t in C.topics_for_mode('hil')}
    assert all(expected[t][1] == N for t in PER_STEP)

    counts: dict[str, int] = {}
    schemas: dict[str, set[str]] = {}
    steps: dict[str, list[int]] = {t: [] for t in PER_STEP}
    measured: list[tuple[int, float, float, float]] = []
    load_cell: list[float] = []
    for m in read_ros2_messages(str(file)):
        topic = m.channel.topic
        counts[topic] = counts.get(topic, 0) + 1
        schemas.setdefault(topic, set()).add(m.schema.name)
        assert m.schema.encoding == 'ros2msg' and m.channel.message_encoding == 'cdr'
        if topic in steps:
            k = C.step_of(m.ros_msg)
            steps[topic].append(k)
            assert m.log_time_ns == C.ns_of_step(k)  # bag time = simulated time
        if topic == C.TOPIC_MEASURED:
            measured.append(C.read_rrsa_state(m.ros_msg))
            assert list(m.ros_msg.name) == [C.JOINT_RRSA]
        elif topic == C.TOPIC_LOAD_CELL:
            assert m.ros_msg.header.frame_id == C.FRAME_LOAD_CELL
            load_cell.append(m.ros_msg.wrench.force.x)
        elif topic == C.TOPIC_QC_STATE:
            assert list(m.ros_msg.joint_names) == list(C.QC_JOINTS) and len(m.ros_msg.points) == 1
    assert counts == {t: n for t, (_, n) in expected.items() if n}  # (a run may have no parameter event)
    assert schemas == {t: {C.topic(t).type_name} for t in counts}
    assert schemas[C.TOPIC_MEASURED] == {'sensor_msgs/msg/JointState'}
    assert all(s == list(range(N)) for s in steps.values())

    # Same numbers as the project's own reader.
    run = read_run(mcap_bag)
    assert [th for _, th, _, _ in measured] == list(run.signals['theta_out'])
    assert load_cell == list(run.signals['load_cell'])

    with file.open('rb') as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == sum(counts.values())
    # Every channel, with or without messages, names its topic's type.
    channel_types = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert channel_types == {t: C.topic(t).type_name for t in expected}
    # Compressed by default: every chunk zstd, read above unchanged (CRCs validated).
    assert summary.chunk_indexes and {c.compression for c in summary.chunk_indexes} == {'zstd'}
    assert sum(c.compressed_size for c in summary.chunk_indexes) < sum(c.uncompressed_size for c in summary.chunk_indexes) / 2


def test_a_sqlite3_run_is_read_by_rosbags_with_every_message_and_the_same_metrics(sqlite3_bag: Path, mcap_bag: Path) -> None:
    meta = yaml.safe_load((sqlite3_bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['storage_identifier'] == 'sqlite3'
    assert [Path(p).suffix for p in meta['relative_file_paths']] == ['.db3']
    counts = bag_info(sqlite3_bag)
    assert {t: typ for t, (typ, _) in counts.items()} == {t.name: t.type_name for t in C.topics_for_mode('hil')}
    assert all(counts[t][1] == N for t in PER_STEP)

    ts = get_typestore(Stores.ROS2_JAZZY)
    seen = 0
    with Reader(sqlite3_bag) as reader:
        for conn, t, raw in reader.messages():
            msg = ts.deserialize_cdr(raw, conn.msgtype)  # every message, with its recorded type
            if conn.topic in PER_STEP:
                assert C.ns_of_step(C.step_of(msg)) == t
            seen += 1
    assert seen == sum(n for _, n in counts.values()) == meta['message_count']

    cfg = load('iso_b_70', {'duration': DURATION})
    m_sql, m_mcap = bag_metrics(sqlite3_bag, cfg), bag_metrics(mcap_bag, cfg)
    assert set(m_sql) == set(m_mcap)
    for key, v in m_mcap.items():  # the graph is deterministic: same run, either storage
        if isinstance(v, float) and math.isfinite(v):
            assert m_sql[key] == pytest.approx(v, rel=1e-9, abs=1e-12), key
        else:
            assert m_sql[key] == v, key
