"""Bags written by rrsa_hil.bag.io from rclpy's raw CDR bytes, read back by three readers."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterValue
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from rrsa_hil.bag.io import BAG_VERSION, BagWriter, bag_info, iter_messages, read_messages, recover_bag
from rrsa_hil.bag.rosbags_adapter import ROSBAGS_VERSION, installed_version
from rrsa_msgs_py import contract as C

pytestmark = pytest.mark.ros

N = 400
TOPICS = [(C.TOPIC_MEASURED, C.T_JOINT_STATE), (C.TOPIC_LOAD_CELL, C.T_WRENCH)]


def _values(k: int) -> tuple[float, float, float, float]:
    return k * 1e-3 + 0.1, -0.5 * k, 1.0 / (k + 1), 1000.0 + k / 7


def _write_rclpy(bag: BagWriter, n: int = N) -> None:
    """Raw CDR exactly as rclpy serializes (what a raw=True subscription delivers)."""
    for k in range(n):
        th, om, tq, f = _values(k)
        t = C.ns_of_step(k)
        bag.write_raw(C.TOPIC_MEASURED, t, serialize_message(C.rrsa_state(k, th, om, tq)))
        bag.write_raw(C.TOPIC_LOAD_CELL, t, serialize_message(C.load_cell(k, f)))


def _check_rosbags(path: Path, n: int = N) -> None:
    data = read_messages(path)
    assert set(data) == {C.TOPIC_MEASURED, C.TOPIC_LOAD_CELL}
    assert len(data[C.TOPIC_MEASURED]) == n and len(data[C.TOPIC_LOAD_CELL]) == n
    for k, ((t1, js), (t2, w)) in enumerate(zip(data[C.TOPIC_MEASURED], data[C.TOPIC_LOAD_CELL])):
        th, om, tq, f = _values(k)
        assert t1 == t2 == k * C.STEP_NS
        assert C.read_rrsa_state(js) == (k, th, om, tq)  # exact: float64 all the way
        assert C.read_load_cell(w) == (k, f)
        assert w.header.frame_id == C.FRAME_LOAD_CELL and list(js.name) == [C.JOINT_RRSA]
    assert bag_info(path) == {C.TOPIC_MEASURED: (C.T_JOINT_STATE, n), C.TOPIC_LOAD_CELL: (C.T_WRENCH, n)}


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_raw_rclpy_bytes_roundtrip(tmp_path: Path, storage: str) -> None:
    path = tmp_path / 'run'
    with BagWriter(path, storage, TOPICS, chunk_size=8 * 1024) as bag:
        _write_rclpy(bag)
    assert bag.closed and bag.counts == {C.TOPIC_MEASURED: N, C.TOPIC_LOAD_CELL: N}
    _check_rosbags(path)

    meta = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == BAG_VERSION == 9
    assert meta['storage_identifier'] == storage
    assert meta['message_count'] == 2 * N
    assert meta['duration']['nanoseconds'] == (N - 1) * C.STEP_NS
    qos = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles'] for t in meta['topics_with_message_count']}
    assert qos[C.TOPIC_MEASURED][0]['reliability'] == 'reliable'
    assert qos[C.TOPIC_MEASURED][0]['history'] == 'keep_all'


def test_mcap_readable_by_independent_readers(tmp_path: Path) -> None:
    path = tmp_path / 'run'
    with BagWriter(path, 'mcap', TOPICS, chunk_size=4 * 1024) as bag:
        _write_rclpy(bag)
    file = path / 'run.mcap'
    with file.open('rb') as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == 'ros2'
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 2 * N
        assert len(summary.chunk_indexes) > 1  # small chunks: data reaches the disk early
        enc = {s.name: s.encoding for s in summary.schemas.values()}
        assert enc == {C.T_JOINT_STATE: 'ros2msg', C.T_WRENCH: 'ros2msg'}
        got: dict[str, list] = {C.TOPIC_MEASURED: [], C.TOPIC_LOAD_CELL: []}
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            assert channel.message_encoding == 'cdr'
            assert 'offered_qos_profiles' in channel.metadata
            got[channel.topic].append((message.log_time, decoded))
    assert [len(v) for v in got.values()] == [N, N]
    for k, ((t, js), (_, w)) in enumerate(zip(got[C.TOPIC_MEASURED], got[C.TOPIC_LOAD_CELL])):
        th, om, tq, f = _values(k)
        assert t == k * C.STEP_NS
        assert (js.header.stamp.sec, js.header.stamp.nanosec) == C.sec_nanosec_of_step(k)
        assert list(js.position) == [th] and list(js.velocity) == [om] and list(js.effort) == [tq]
        assert w.wrench.force.x == f


def test_sqlite3_readable_with_plain_sqlite(tmp_path: Path) -> None:
    path = tmp_path / 'run'
    with BagWriter(path, 'sqlite3', TOPICS) as bag:
        _write_rclpy(bag)
    con = sqlite3.connect(path / 'run.db3')
    rows = dict(con.execute('SELECT t.name, COUNT(*) FROM messages m JOIN topics t ON t.id = m.topic_id GROUP BY t.name'))
    types = dict(con.execute('SELECT name, type FROM topics'))
    con.close()
    assert rows == {C.TOPIC_MEASURED: N, C.TOPIC_LOAD_CELL: N}
    assert types == dict(TOPICS)


def test_write_rosbags_objects_and_contract_codecs(tmp_path: Path) -> None:
    """write() of rosbags message objects; contract codec bytes equal rclpy's in content."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    Vec = ts.types['geometry_msgs/msg/Vector3Stamped']
    Hdr = ts.types['std_msgs/msg/Header']
    Time = ts.types['builtin_interfaces/msg/Time']
    Vector3 = ts.types['geometry_msgs/msg/Vector3']
    path = tmp_path / 'run'
    topics = [(C.TOPIC_RRSA_CURRENT, C.T_VECTOR3), (C.TOPIC_MEASURED, C.T_JOINT_STATE)]
    with BagWriter(path, 'mcap', topics) as bag:
        for k in range(50):
            sec, nsec = C.sec_nanosec_of_step(k)
            msg = Vec(
                header=Hdr(stamp=Time(sec=sec, nanosec=nsec), frame_id=C.FRAME_RRSA), vector=Vector3(x=k * 0.5, y=0.0, z=0.0)
            )
            bag.write(C.TOPIC_RRSA_CURRENT, C.ns_of_step(k), msg)
            bag.write_raw(C.TOPIC_MEASURED, C.ns_of_step(k), C.CODECS[C.TOPIC_MEASURED].encode_values(k, *_values(k)[:3]))
    data = read_messages(path)
    assert [C.read_scalar(m) for _, m in data[C.TOPIC_RRSA_CURRENT]] == [(k, k * 0.5) for k in range(50)]
    assert [C.read_rrsa_state(m) for _, m in data[C.TOPIC_MEASURED]] == [(k, *_values(k)[:3]) for k in range(50)]
    raw = list(iter_messages(path, [C.TOPIC_MEASURED], raw=True))
    for k, (_, _, buf) in enumerate(raw):
        ref = serialize_message(C.rrsa_state(k, *_values(k)[:3]))
        assert C.CODECS[C.TOPIC_MEASURED].decode(ref) == C.CODECS[C.TOPIC_MEASURED].decode(buf)


def test_rclpy_padding_after_empty_array_is_tolerated(tmp_path: Path) -> None:
    """rclpy pads a JointState ending in an empty float64[] by 4 bytes; rosbags alone refuses it."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    msg = C.joint_state(3, ['road'], [0.01], [0.2], [], 'road')  # effort empty
    buf = serialize_message(msg)
    with pytest.raises(Exception, match='size mismatch'):
        ts.deserialize_cdr(buf, C.T_JOINT_STATE)
    # rclpy's own /parameter_events messages have the same padding.
    event = ParameterEvent(
        node='/bench_plant', changed_parameters=[Parameter(name='damping', value=ParameterValue(type=3, double_value=1500.0))]
    )
    ebuf = serialize_message(event)
    with pytest.raises(Exception, match='size mismatch'):
        ts.deserialize_cdr(ebuf, C.T_PARAMETER_EVENT)
    path = tmp_path / 'run'
    with BagWriter(path, 'mcap', [('/padded', C.T_JOINT_STATE), (C.TOPIC_PARAMETER_EVENTS, C.T_PARAMETER_EVENT)]) as bag:
        bag.write_raw('/padded', C.ns_of_step(3), buf)
        bag.write_raw(C.TOPIC_PARAMETER_EVENTS, C.ns_of_step(4), ebuf)
    data = read_messages(path)
    ((t, m),) = data['/padded']
    assert t == C.ns_of_step(3) and C.read_joint(m, 'road')[:3] == (3, 0.01, 0.2)
    ((_, ev),) = data[C.TOPIC_PARAMETER_EVENTS]
    assert ev.node == '/bench_plant' and ev.changed_parameters[0].value.double_value == 1500.0


def test_rosbags_is_the_release_the_adapter_was_written_for() -> None:
    """rosbags internals are used in bag/rosbags_adapter.py only; an upgrade starts there."""
    assert installed_version() == ROSBAGS_VERSION


def test_exception_inside_with_still_closes(tmp_path: Path) -> None:
    path = tmp_path / 'run'
    with pytest.raises(RuntimeError, match='node died'), BagWriter(path, 'mcap', TOPICS) as bag:  # noqa: PT012 - the error must leave the writer's block
        _write_rclpy(bag, 100)
        raise RuntimeError('node died')
    assert (path / 'metadata.yaml').exists()
    _check_rosbags(path, 100)


CRASH_SRC = r"""
import os, sys
from rclpy.serialization import serialize_message
from rrsa_hil.bag.io import BagWriter
from rrsa_msgs_py import contract as C
bag = BagWriter(sys.argv[1], sys.argv[2], [(C.TOPIC_MEASURED, C.T_JOINT_STATE)], chunk_size=16 * 1024)
for k in range(int(sys.argv[3])):
    bag.write_raw(C.TOPIC_MEASURED, C.ns_of_step(k), serialize_message(C.rrsa_state(k, k * 1e-3, 0.0, 0.0)))
os._exit(9)  # killed: no close(), no metadata.yaml, no MCAP summary
"""


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_killed_writer_keeps_flushed_data(tmp_path: Path, storage: str) -> None:
    path = tmp_path / 'run'
    n = 3000
    proc = subprocess.run([sys.executable, '-c', CRASH_SRC, str(path), storage, str(n)], timeout=60)
    assert proc.returncode == 9
    assert not (path / 'metadata.yaml').exists()
    fixed = recover_bag(path)
    (msgs,) = read_messages(fixed).values()
    # Everything up to the last flush (16 KiB chunks of ~115-byte records) survives, in order.
    assert n - 200 < len(msgs) <= n
    assert [C.read_rrsa_state(m)[0] for _, m in msgs] == list(range(len(msgs)))


def test_live_raw_subscription_into_bag(tmp_path: Path, ros_domain: int) -> None:
    """The recorder's path: rclpy raw=True subscription bytes -> BagWriter -> rosbags."""
    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=ros_domain)
    path = tmp_path / 'live'
    n = 200
    try:
        node = rclpy.create_node('bagio_live_test', context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        qos = C.qos_profile('loop')
        with BagWriter(path, 'mcap', [(C.TOPIC_MEASURED, C.T_JOINT_STATE)]) as bag:

            def on_raw(buf: bytes) -> None:
                k = C.CODECS[C.TOPIC_MEASURED].decode(buf)[0]
                bag.write_raw(C.TOPIC_MEASURED, C.ns_of_step(k), buf)

            node.create_subscription(JointState, C.TOPIC_MEASURED, on_raw, qos, raw=True)
            pub = node.create_publisher(JointState, C.TOPIC_MEASURED, qos)
            t0 = time.monotonic()
            while pub.get_subscription_count() < 1 and time.monotonic() - t0 < 5:
                ex.spin_once(timeout_sec=0.01)
            for k in range(n):
                if k % 2:
                    pub.publish(C.rrsa_state(k, *_values(k)[:3]))  # rclpy message
                else:
                    pub.publish(C.CODECS[C.TOPIC_MEASURED].encode_values(k, *_values(k)[:3]))  # bytes
            while bag.counts[C.TOPIC_MEASURED] < n and time.monotonic() - t0 < 10:
                ex.spin_once(timeout_sec=0.05)
        ex.shutdown()
        node.destroy_node()
    finally:
        ctx.try_shutdown()
    (msgs,) = read_messages(path).values()
    assert [C.read_rrsa_state(m) for _, m in msgs] == [(k, *_values(k)[:3]) for k in range(n)]
