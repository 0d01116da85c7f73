"""The interface contract: time base, named CDR layouts and their byte maps, readers and builders."""

from __future__ import annotations

import inspect
import random
import struct
import subprocess
import sys

import pytest

from rrsa_msgs_py import contract as C
from rrsa_msgs_py import timebase


# ------------------------------------------------------------------------------ time base
def test_contract_and_timebase_import_without_ros_or_numpy() -> None:
    code = (
        'import sys\n'
        'import rrsa_msgs_py.timebase\n'
        "assert 'rrsa_msgs_py.contract' not in sys.modules\n"
        'from rrsa_msgs_py import contract\n'
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'numpy', 'sensor_msgs', 'rosbags'))\n"
        'assert not bad, bad\n'
    )
    subprocess.run([sys.executable, '-c', code], check=True)


def test_time_base_is_exact() -> None:
    assert C.STEP_HZ == 4000 and C.STEP_NS == 250_000 and C.DT == 1.0 / 4000.0
    for k in (0, 1, 3999, 4000, 4001, 123_456_789):
        ns = C.ns_of_step(k)
        assert ns == k * 250_000 and C.step_of_ns(ns) == k
        sec, nsec = C.sec_nanosec_of_step(k)
        assert C.step_of_sec_nanosec(sec, nsec) == k
    assert C.time_of_step(4000) == 1.0


@pytest.mark.parametrize('bad', [-1, True, 1.0, '3'])
def test_bad_steps_are_refused(bad: object) -> None:
    with pytest.raises(C.StampError):
        C.ns_of_step(bad)  # type: ignore[arg-type]


def test_off_grid_stamps_are_refused() -> None:
    with pytest.raises(C.StampError, match='grid'):
        C.step_of_ns(250_001)
    with pytest.raises(C.StampError, match='nanosec'):
        C.step_of_sec_nanosec(0, 1_000_000_000)


def test_cores_take_the_loop_rate_from_the_time_base() -> None:
    from rrsa_bench_sim import indicators
    from rrsa_bench_sim.bench import BenchPlant
    from rrsa_compensator.controller import KollmorgenController
    from rrsa_hil.config import run
    from rrsa_qcm.quarter_car import QuarterCar
    from rrsa_qcm.road import RoadProfile, generate_road

    for cls in (QuarterCar, BenchPlant, KollmorgenController):
        assert inspect.signature(cls).parameters['dt'].default is timebase.DT, cls
    for f in (RoadProfile, generate_road):
        assert inspect.signature(f).parameters['fs'].default == float(timebase.STEP_HZ)
    assert indicators.FS == run.FS == float(timebase.STEP_HZ)


# ------------------------------------------------------------------------------ layouts
def _random_values(lay: C.CdrLayout, rnd: random.Random) -> tuple[float, ...]:
    return tuple(rnd.uniform(-1e3, 1e3) for _ in lay.fields)


def test_every_per_step_topic_has_a_codec_with_named_fields() -> None:
    per_step = {t.name for t in C.TOPICS if t.per_step}
    assert per_step <= set(C.CODECS)
    for name, lay in C.CODECS.items():
        assert lay.type_name == C.topic(name).type_name
        assert len(lay.fields) == lay.n_values == len(set(lay.fields))
    assert C.CODECS[C.TOPIC_LOAD_CELL].fields == ('load_cell', 'fy', 'fz', 'tx', 'ty', 'tz')
    assert C.CODECS[C.TOPIC_DAMPER_FORCE].index('force') == 2  # force.z


@pytest.mark.parametrize('topic', list(C.CODECS))
def test_named_encode_equals_positional(topic: str) -> None:
    lay = C.CODECS[topic]
    rnd = random.Random(topic)
    for _ in range(20):
        k = rnd.randrange(0, 10**8)
        vals = _random_values(lay, rnd)
        buf = lay.encode(k, **dict(zip(lay.fields, vals, strict=True)))
        assert buf == lay.encode_values(k, *vals)
        assert len(buf) == lay.size and len(buf) % 4 == 0
        assert lay.decode(buf) == (k, *vals)
        assert lay.decode_named(buf) == (k, dict(zip(lay.fields, vals, strict=True)))


def test_fields_not_named_are_zero_and_unknown_names_raise() -> None:
    lay = C.CODECS[C.TOPIC_LOAD_CELL]
    assert lay.decode(lay.encode(7, load_cell=12.5)) == (7, 12.5, 0.0, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(C.LayoutError, match="no field 'fx'.*load_cell"):
        lay.encode(7, fx=1.0)
    with pytest.raises(C.LayoutError, match='expected 6 values'):
        lay.encode_values(7, 1.0)
    with pytest.raises(C.LayoutError):
        C.wrench_layout('x', fq='nope')


@pytest.mark.parametrize('topic', list(C.CODECS))
def test_byte_map_locates_stamp_floats_and_constants(topic: str) -> None:
    lay = C.CODECS[topic]
    bm = lay.byte_map()
    rnd = random.Random(topic)
    k = 123_457
    vals = _random_values(lay, rnd)
    buf = lay.encode_values(k, *vals)
    assert bm.size == len(bm.template) == len(bm.const_mask) and 0 <= lay.size - bm.size <= 3
    assert bm.template == lay.encode_values(0, *(0.0 for _ in vals))[: bm.size]
    assert struct.unpack_from('<iI', buf, bm.stamp) == C.sec_nanosec_of_step(k)
    assert tuple(struct.unpack_from('<d', buf, o)[0] for o in bm.floats) == vals
    consts = [i for i, m in enumerate(bm.const_mask) if m]
    assert consts[:2] == [0, 1]  # encapsulation header
    assert all(buf[i] == bm.template[i] for i in consts)
    # Every constant byte is one decode checks; every other byte is stamp, value or padding.
    for i in consts:
        bad = bytearray(buf)
        bad[i] ^= 0xFF
        with pytest.raises(ValueError):  # noqa: PT011 - any refusal (layout or stamp error) of a corrupted sample
            lay.decode(bytes(bad))
    covered = set(consts) | set(range(bm.stamp, bm.stamp + 8)) | {o + j for o in bm.floats for j in range(8)}
    for i in set(range(bm.size)) - covered:
        assert buf[i] == 0  # padding


def test_quarter_car_state_codec() -> None:
    s = C.QuarterCarState(zs=0.1, zu=0.02, vs=-0.3, vu=0.4, acc_s=1.5, acc_u=-2.5, ft=3200.0, zr=0.01, vr=-0.2)
    buf = C.encode_quarter_car_state(9, s)
    assert C.decode_quarter_car_state(buf) == (9, s)
    _, v = C.CODECS[C.TOPIC_QC_STATE].decode_named(buf)
    assert (v['tyre_force'], v['effort_sprung'], v['acceleration_tyre']) == (3200.0, 0.0, 0.0)


# ------------------------------------------------------------------------------ builders and readers
def test_builders_serialize_to_the_contract_layouts() -> None:
    from rclpy.serialization import serialize_message

    s = C.QuarterCarState(0.1, 0.02, -0.3, 0.4, 1.5, -2.5, 3200.0, 0.01, -0.2)
    cases = [
        (C.TOPIC_CLOCK, C.clock(5), {}),
        (C.TOPIC_ROAD, C.road_profile(5, 0.01, -0.2), {'zr': 0.01, 'vr': -0.2}),
        (C.TOPIC_MEASURED, C.rrsa_state(5, 0.1, 2.0, -3.0), {'theta_out': 0.1, 'omega_out': 2.0, 'torque': -3.0}),
        (C.TOPIC_LOAD_CELL, C.load_cell(5, 12.5), {'load_cell': 12.5}),
        (C.TOPIC_DAMPER_FORCE, C.damper_force(5, -40.0), {'force': -40.0}),
        (C.TOPIC_KOLLMORGEN_CURRENT, C.kollmorgen_current(5, 1.0, 1.5), {'current': 1.0, 'current_request': 1.5}),
        (C.TOPIC_RRSA_CURRENT, C.rrsa_current(5, 2.0), {'current': 2.0}),
        (C.TOPIC_POWER_MECH, C.power(5, 10.0, 0.5), {'power': 10.0, 'energy': 0.5}),
        (C.TOPIC_DAMPING, C.damping(5, 1500.0, 1200.0), {'damping': 1500.0, 'step': 5.0, 'previous': 1200.0}),
        (C.TOPIC_QC_STATE, C.quarter_car_state(5, s), None),
    ]
    for topic, msg, named in cases:
        lay = C.CODECS[topic]
        got = lay.decode(serialize_message(msg))
        want = lay.decode(C.encode_quarter_car_state(5, s) if named is None else lay.encode(5, **named))
        assert got == want, topic
    assert C.read_quarter_car_state(C.quarter_car_state(5, s)) == (5, s)
    assert C.read_load_cell(C.load_cell(5, 12.5)) == (5, 12.5)
    assert C.read_damping(C.damping(5, 1500.0, 1200.0)) == (5, 1500.0, 1200.0)
    assert C.read_param_changes(C.diagnostic_array(5, [C.param_change_status('bench_plant', 'damping', 1.5, 8)])) == [
        ('bench_plant', 'damping', '1.5', 8)
    ]
    assert C.msg_class(C.T_WRENCH) is type(C.load_cell(0, 1.0))
