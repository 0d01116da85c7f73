"""Interface contract of the RRSA HIL node graph: topics, message types, QoS, names, conversions.

Every node imports this module; bag analysis tools import it too. It is importable **without
rclpy** (pure standard library at import time): the topic table, names, QoS specs, stamp
arithmetic, the readers (duck-typed: they work on rclpy messages *and* on messages deserialized
by ``rosbags``) and the fast fixed-layout CDR codecs need nothing from ROS. Builders of rclpy
message objects import :mod:`rrsa_msgs_py.messages` (the ROS message packages) on first use.

Simulated time
--------------
The graph runs in 4 kHz lockstep. Step ``k`` (``k >= 0``) is stamped exactly ``k / 4000`` s,
built from integer nanoseconds ``k * 250_000`` (never from a float): ``stamp_of_step`` and
``step_of_stamp`` are exact inverses, and ``step_of_stamp`` refuses a stamp that is not on the
4 kHz grid.

Topic table (standard messages only)
------------------------------------
=============================  ==================================  =====================================
topic                          type                                fields, units
=============================  ==================================  =====================================
/clock                         rosgraph_msgs/msg/Clock             clock = k/4000 s
/road/profile                  sensor_msgs/msg/JointState          name ['road'], position [zr m],
                                                                   velocity [zr' m/s], effort [0]
/rrsa/reference                sensor_msgs/msg/JointState          name ['rrsa'], theta_ref rad,
                                                                   rad/s, N m
/rrsa/measured                 sensor_msgs/msg/JointState          name ['rrsa'], theta_out rad,
                                                                   rad/s, N m
/bench/load_cell               geometry_msgs/msg/WrenchStamped     frame 'load_cell', force.x N
/quarter_car/damper_force      geometry_msgs/msg/WrenchStamped     frame 'suspension', force.z N
                                                                   (on the sprung mass, + up)
/quarter_car/state             trajectory_msgs/msg/JointTrajectory joints ['sprung','unsprung','tyre'],
                                                                   one point: positions m, velocities
                                                                   m/s, accelerations m/s^2, effort N
/kollmorgen/current            geometry_msgs/msg/Vector3Stamped    x commanded (saturated) A,
                                                                   y unsaturated demand A
/rrsa/current                  geometry_msgs/msg/Vector3Stamped    x i_rrsa A
/power/mech                    geometry_msgs/msg/Vector3Stamped    x power W, y energy since step 0 J
/power/elec                    geometry_msgs/msg/Vector3Stamped    x power W, y energy J
/power/loss                    geometry_msgs/msg/Vector3Stamped    x power W, y energy J
/bench/damping                 geometry_msgs/msg/Vector3Stamped    stamp = step it takes effect,
                                                                   x damping Ns/m, y that step,
                                                                   z previous damping Ns/m
/diagnostics                   diagnostic_msgs/msg/DiagnosticArray status, parameter changes
/parameter_events              rcl_interfaces/msg/ParameterEvent   rclpy's own (record it)
=============================  ==================================  =====================================

Why these types
---------------
* **JointState** for the RRSA rotation (issue requirement): angle/speed/torque are exactly a
  revolute joint's position/velocity/effort, in REP 103 units. The **road** is published as a
  *prismatic* joint ``road`` for the same reason: JointState's prismatic convention is
  position m / velocity m/s, so height and its rate travel in one message with no ad-hoc axis
  convention (a ``PointStamped`` has no velocity; a ``Vector3Stamped`` would need "x means
  height, y means velocity"). ``effort`` is ``[0.0]``: JointState allows an empty array, but
  ``rclpy.serialization.serialize_message`` returns an over-long buffer (uninitialised tail
  bytes) for messages with empty sequences, which rosbags 0.11.9 refuses ("CDR message size
  mismatch"); wire bytes of a raw subscription are exact, but the contract keeps every array
  filled so that both paths read everywhere.
* **WrenchStamped** for forces (issue requirement); the frame names the sensor/where it acts,
  the axis is fixed here: load cell along its own axis (x), damper force vertical (z, + up).
* **Vector3Stamped** for currents and powers: it is the smallest *stamped* standard message
  with **float64** payload. ``sensor_msgs/BatteryState`` has a current field but it is float32
  (would break the 1e-9 relative equality with the in-process engine) and a dozen irrelevant
  fields; ``sensor_msgs/Temperature``-style scalars would be misleading; std_msgs has no stamped
  scalar. The two spare components carry useful companions (unsaturated demand, energy).
* **JointTrajectory** (one point, ``time_from_start`` 0) for the quarter-car state: it is the
  only standard stamped message with named degrees of freedom *and* positions, velocities,
  accelerations and efforts, all float64. The sprung/unsprung accelerations are needed (comfort
  metric, vehicle-mode strategies) and JointState has no acceleration field. Joint ``tyre``
  carries the road height under the tyre (position, velocity) and the tyre force (effort,
  ``Ft >= 0``, 0 on lift-off); unused entries (effort of the masses, acceleration of the tyre)
  are 0.0.
* **/bench/damping** is an event topic (one message at step 0, then one per accepted change),
  stamped with the step the value *acts from*, so the bag shows when a change took effect.
  Other runtime-changed coefficients are announced on /diagnostics with
  :func:`param_change_status` (same "effective step" stamp).

QoS
---
* ``QOS_LOOP`` (every per-step topic, /clock included): reliable, **keep_all**, volatile.
  In lockstep a loop subscriber in the chain is never more than one step behind, so any depth
  >= 1 would do for it, but the recorder (and ``ros2 bag record``, ``topic echo``) is *not*
  gated by the loop and may lag. Measured with Fast DDS (rmw_fastrtps_cpp, Jazzy wheels): a
  keep_last(10) pair with a subscriber that does not take for 3 s silently delivers only the
  last 10 of 20000 messages; keep_all delivers all of them and, when the writer's history is
  full (10000 unacknowledged samples), ``publish`` raises ``RCLError`` instead of dropping. So
  keep_all turns "recorder too slow" into a loud error instead of a hole in the bag. Reliable +
  keep_all publishers are compatible with every subscriber (rclpy's /clock TimeSource asks
  best-effort depth 1: still matches).
* ``QOS_LATCHED`` (/bench/damping): reliable, transient_local, keep_last(1000): a late
  subscriber (recorder started after the plant) still gets the initial value and the history
  of changes.
* ``QOS_DIAGNOSTICS``: reliable, transient_local, keep_last(100). A transient_local publisher
  also matches volatile subscribers (diagnostic_aggregator, ``topic echo``).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from operator import itemgetter
from types import ModuleType
from typing import Any

# ---------------------------------------------------------------------------------------------
# Simulated time
# ---------------------------------------------------------------------------------------------

#: Lockstep rate (steps per simulated second).
STEP_HZ = 4000
#: Step length in integer nanoseconds (exactly 1e9 / 4000).
STEP_NS = 250_000
_NS_PER_S = 1_000_000_000

assert STEP_HZ * STEP_NS == _NS_PER_S


class StampError(ValueError):
    """A stamp is not on the 4 kHz grid (or is negative)."""


def ns_of_step(k: int) -> int:
    """Integer nanoseconds of step ``k``: ``k * 250000``."""
    if isinstance(k, bool) or not isinstance(k, int):
        k = _as_int_step(k)
    if k < 0:
        raise StampError(f'step must be >= 0, got {k}')
    return k * STEP_NS


def _as_int_step(k: Any) -> int:
    try:
        import numbers

        if isinstance(k, numbers.Integral) and not isinstance(k, bool):
            return int(k)
    except Exception:  # pragma: no cover - defensive
        pass
    raise StampError(f'step must be an integer, got {type(k).__name__} {k!r}')


def sec_nanosec_of_step(k: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of step ``k`` (the builtin_interfaces/Time fields)."""
    return divmod(ns_of_step(k), _NS_PER_S)


def step_of_ns(ns: int) -> int:
    """Step of an integer-nanosecond time; raises :class:`StampError` off the grid."""
    if ns < 0:
        raise StampError(f'time must be >= 0, got {ns} ns')
    k, rem = divmod(int(ns), STEP_NS)
    if rem:
        raise StampError(f'time {ns} ns is not on the {STEP_HZ} Hz grid (remainder {rem} ns)')
    return k


def ns_of_stamp(stamp: Any) -> int:
    """Integer nanoseconds of a Time-like object (``.sec``, ``.nanosec``)."""
    return int(stamp.sec) * _NS_PER_S + int(stamp.nanosec)


def step_of_stamp(stamp: Any) -> int:
    """Step of a builtin_interfaces/Time (rclpy or rosbags); raises if off the 4 kHz grid."""
    sec = int(stamp.sec)
    nsec = int(stamp.nanosec)
    if not 0 <= nsec < _NS_PER_S:
        raise StampError(f'nanosec out of range: {nsec}')
    return step_of_ns(sec * _NS_PER_S + nsec)


def step_of(msg: Any) -> int:
    """Step of a stamped message (``header.stamp``) or of a rosgraph_msgs/Clock (``clock``)."""
    header = getattr(msg, 'header', None)
    if header is not None:
        return step_of_stamp(header.stamp)
    return step_of_stamp(msg.clock)


def time_of_step(k: int) -> float:
    """Simulated time of step ``k`` in seconds (for plotting; stamps use integers)."""
    return ns_of_step(k) / _NS_PER_S


# ---------------------------------------------------------------------------------------------
# Names
# ---------------------------------------------------------------------------------------------

#: Node (and executable) names; ``ros2 run PACKAGE EXECUTABLE`` with PACKAGE from NODE_PACKAGES.
NODE_ROAD_PROFILE = 'road_profile'
NODE_QUARTER_CAR = 'quarter_car'
NODE_COMPENSATOR = 'compensator'
NODE_RRSA_CONTROLLER = 'rrsa_controller'
NODE_BENCH_PLANT = 'bench_plant'
NODE_POWER_MONITOR = 'power_monitor'
NODE_RECORDER = 'recorder'

NODE_PACKAGES: dict[str, str] = {
    NODE_ROAD_PROFILE: 'rrsa_qcm',
    NODE_QUARTER_CAR: 'rrsa_qcm',
    NODE_COMPENSATOR: 'rrsa_compensator',
    NODE_RRSA_CONTROLLER: 'rrsa_compensator',
    NODE_BENCH_PLANT: 'rrsa_bench_sim',
    NODE_POWER_MONITOR: 'rrsa_bench_sim',
    NODE_RECORDER: 'rrsa_hil',
}

#: Graph modes: 'hil' (quarter car + bench), 'vehicle' (quarter car + RRSA strategy, no bench).
MODES = ('hil', 'vehicle')

#: Joint names.
JOINT_RRSA = 'rrsa'
JOINT_ROAD = 'road'
JOINT_SPRUNG = 'sprung'
JOINT_UNSPRUNG = 'unsprung'
JOINT_TYRE = 'tyre'
QC_JOINTS = (JOINT_SPRUNG, JOINT_UNSPRUNG, JOINT_TYRE)

#: Frame ids (header.frame_id).
FRAME_ROAD = 'road'
FRAME_RRSA = 'rrsa'
FRAME_LOAD_CELL = 'load_cell'
FRAME_SUSPENSION = 'suspension'
FRAME_QUARTER_CAR = 'quarter_car'
FRAME_KOLLMORGEN = 'kollmorgen'
FRAME_POWER = 'power_monitor'
FRAME_BENCH = 'bench_plant'

# ---------------------------------------------------------------------------------------------
# Topics
# ---------------------------------------------------------------------------------------------

TOPIC_CLOCK = '/clock'
TOPIC_ROAD = '/road/profile'
TOPIC_REFERENCE = '/rrsa/reference'
TOPIC_MEASURED = '/rrsa/measured'
TOPIC_LOAD_CELL = '/bench/load_cell'
TOPIC_DAMPER_FORCE = '/quarter_car/damper_force'
TOPIC_QC_STATE = '/quarter_car/state'
TOPIC_KOLLMORGEN_CURRENT = '/kollmorgen/current'
TOPIC_RRSA_CURRENT = '/rrsa/current'
TOPIC_POWER_MECH = '/power/mech'
TOPIC_POWER_ELEC = '/power/elec'
TOPIC_POWER_LOSS = '/power/loss'
TOPIC_DAMPING = '/bench/damping'
TOPIC_DIAGNOSTICS = '/diagnostics'
TOPIC_PARAMETER_EVENTS = '/parameter_events'

T_CLOCK = 'rosgraph_msgs/msg/Clock'
T_JOINT_STATE = 'sensor_msgs/msg/JointState'
T_WRENCH = 'geometry_msgs/msg/WrenchStamped'
T_VECTOR3 = 'geometry_msgs/msg/Vector3Stamped'
T_TRAJECTORY = 'trajectory_msgs/msg/JointTrajectory'
T_DIAGNOSTICS = 'diagnostic_msgs/msg/DiagnosticArray'
T_PARAMETER_EVENT = 'rcl_interfaces/msg/ParameterEvent'


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as plain data; :meth:`to_rclpy` / :meth:`to_rosbags` build the real ones."""

    name: str
    reliability: str = 'reliable'  # 'reliable' | 'best_effort'
    history: str = 'keep_all'  # 'keep_all' | 'keep_last'
    depth: int = 1  # used by keep_last (keep_all ignores it)
    durability: str = 'volatile'  # 'volatile' | 'transient_local'

    def to_rclpy(self) -> Any:
        """``rclpy.qos.QoSProfile`` of this spec."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        return QoSProfile(
            history=HistoryPolicy.KEEP_ALL if self.history == 'keep_all' else HistoryPolicy.KEEP_LAST,
            depth=self.depth,
            reliability=(ReliabilityPolicy.RELIABLE if self.reliability == 'reliable' else ReliabilityPolicy.BEST_EFFORT),
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if self.durability == 'transient_local' else DurabilityPolicy.VOLATILE),
        )

    def to_rosbags(self) -> Any:
        """``rosbags.interfaces.Qos`` (offered_qos_profiles of a bag's topic metadata)."""
        from rosbags.interfaces import (
            Qos,
            QosDurability,
            QosHistory,
            QosLiveliness,
            QosReliability,
            QosTime,
        )

        zero = QosTime(0, 0)
        return Qos(
            history=QosHistory.KEEP_ALL if self.history == 'keep_all' else QosHistory.KEEP_LAST,
            depth=0 if self.history == 'keep_all' else self.depth,
            reliability=QosReliability.RELIABLE if self.reliability == 'reliable' else QosReliability.BEST_EFFORT,
            durability=(QosDurability.TRANSIENT_LOCAL if self.durability == 'transient_local' else QosDurability.VOLATILE),
            deadline=zero,
            lifespan=zero,
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=zero,
            avoid_ros_namespace_conventions=False,
        )


QOS_LOOP = QosSpec('loop', 'reliable', 'keep_all', 1, 'volatile')
QOS_CLOCK = QosSpec('clock', 'reliable', 'keep_all', 1, 'volatile')
QOS_LATCHED = QosSpec('latched', 'reliable', 'keep_last', 1000, 'transient_local')
QOS_DIAGNOSTICS = QosSpec('diagnostics', 'reliable', 'keep_last', 100, 'transient_local')
#: rclpy's own /parameter_events profile (qos_profile_parameter_events).
QOS_PARAMETER_EVENTS = QosSpec('parameter_events', 'reliable', 'keep_last', 1000, 'volatile')

QOS_SPECS: dict[str, QosSpec] = {q.name: q for q in (QOS_LOOP, QOS_CLOCK, QOS_LATCHED, QOS_DIAGNOSTICS, QOS_PARAMETER_EVENTS)}

_rclpy_qos_cache: dict[str, Any] = {}


def qos_profile(spec: str | QosSpec) -> Any:
    """rclpy QoSProfile for a spec or spec name ('loop', 'latched', ...), cached."""
    if isinstance(spec, str):
        spec = QOS_SPECS[spec]
    prof = _rclpy_qos_cache.get(spec.name)
    if prof is None:
        prof = _rclpy_qos_cache[spec.name] = spec.to_rclpy()
    return prof


@dataclass(frozen=True)
class TopicSpec:
    """One row of the topic table (plain data, usable without rclpy)."""

    name: str
    type_name: str  # 'sensor_msgs/msg/JointState'
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]
    units: str
    description: str
    qos: str = 'loop'  # key of QOS_SPECS
    #: exactly one message per step (and per run step 0..N-1) when True.
    per_step: bool = True
    modes: tuple[str, ...] = MODES

    @property
    def publisher(self) -> str:
        """Publisher(s) as one string ('a / b' when it depends on the mode)."""
        return ' / '.join(self.publishers)

    @property
    def qos_spec(self) -> QosSpec:
        return QOS_SPECS[self.qos]

    @property
    def msg_class(self) -> Any:
        """The rclpy message class (imports the ROS message package)."""
        return msg_class(self.type_name)


_ALL = (NODE_RECORDER,)

TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec(
        TOPIC_CLOCK,
        T_CLOCK,
        (NODE_ROAD_PROFILE,),
        ('every node (use_sim_time)', NODE_RECORDER),
        's',
        'Simulated time of step k = k/4000 s; the step driver publishes it once per step.',
        qos='clock',
    ),
    TopicSpec(
        TOPIC_ROAD,
        T_JOINT_STATE,
        (NODE_ROAD_PROFILE,),
        (NODE_QUARTER_CAR,) + _ALL,
        "position: zr m; velocity: zr' m/s (prismatic joint 'road'); effort 0",
        'Road height under the tyre and its rate at step k.',
    ),
    TopicSpec(
        TOPIC_QC_STATE,
        T_TRAJECTORY,
        (NODE_QUARTER_CAR,),
        (NODE_ROAD_PROFILE, f'{NODE_RRSA_CONTROLLER} (loss_map model)') + _ALL,
        'sprung/unsprung: m, m/s, m/s^2; tyre: road height m, m/s, tyre force N (effort)',
        'Quarter-car state at step k: zs, zu, vs, vu, accelerations and tyre force (one point).',
    ),
    TopicSpec(
        TOPIC_REFERENCE,
        T_JOINT_STATE,
        (NODE_QUARTER_CAR,),
        (NODE_COMPENSATOR, f'{NODE_BENCH_PLANT} (interlock)', NODE_RRSA_CONTROLLER, f'{NODE_POWER_MONITOR} (vehicle)') + _ALL,
        "joint 'rrsa': theta_ref rad, omega_ref rad/s, effort 0; joint 'sprung': zs m, zs' m/s, 0",
        'Reference RRSA rotation theta_ref = (zs - zu) / tau_qc at the start of step k, and the '
        "sprung-mass position and speed (sky-hook needs zs'); published before the step.",
    ),
    TopicSpec(
        TOPIC_KOLLMORGEN_CURRENT,
        T_VECTOR3,
        (NODE_COMPENSATOR,),
        (NODE_BENCH_PLANT,) + _ALL,
        'x: commanded current A (after saturation); y: unsaturated demand A; z: compensated target rad',
        'Kollmorgen current command (PID + compensator).',
        modes=('hil',),
    ),
    TopicSpec(
        TOPIC_MEASURED,
        T_JOINT_STATE,
        (NODE_BENCH_PLANT,),
        (NODE_COMPENSATOR, f'{NODE_POWER_MONITOR} (hil)') + _ALL,
        "joint 'rrsa': position theta_out rad; velocity rad/s; effort N m",
        'Measured bench rotation (piston position / tau_bench, with sensor noise), speed, torque.',
        modes=('hil',),
    ),
    TopicSpec(
        TOPIC_LOAD_CELL,
        T_WRENCH,
        (NODE_BENCH_PLANT,),
        (NODE_QUARTER_CAR,) + _ALL,
        "force.x: load-cell force N (frame 'load_cell'); other components 0",
        'Load-cell force (with noise); the quarter car applies F_lc * tau_bench / tau_qc.',
        modes=('hil',),
    ),
    TopicSpec(
        TOPIC_DAMPER_FORCE,
        T_WRENCH,
        (NODE_RRSA_CONTROLLER,),
        (NODE_QUARTER_CAR, NODE_POWER_MONITOR) + _ALL,
        "force.z: damper force on the sprung mass N, + up (frame 'suspension')",
        'Damper force of the vehicle-mode strategy.',
        modes=('vehicle',),
    ),
    TopicSpec(
        TOPIC_RRSA_CURRENT,
        T_VECTOR3,
        (NODE_BENCH_PLANT, NODE_RRSA_CONTROLLER),
        _ALL,
        'x: RRSA machine current A; y, z: 0',
        'RRSA current imposed by the MPPM damping law (bench_plant in hil, rrsa_controller in vehicle).',
    ),
    TopicSpec(
        TOPIC_POWER_MECH,
        T_VECTOR3,
        (NODE_POWER_MONITOR,),
        _ALL,
        'x: power W (dissipated in the suspension, > 0); y: energy since step 0 J',
        'Mechanical power of the damper.',
    ),
    TopicSpec(
        TOPIC_POWER_ELEC,
        T_VECTOR3,
        (NODE_POWER_MONITOR,),
        _ALL,
        'x: power W drawn from the battery (< 0: regenerated into it); y: energy since step 0 J',
        'Electric power to/from the battery (BMS).',
    ),
    TopicSpec(
        TOPIC_POWER_LOSS,
        T_VECTOR3,
        (NODE_POWER_MONITOR,),
        _ALL,
        'x: power W (> 0); y: energy since step 0 J',
        'Machine losses (loss map): p_loss = p_mech + p_elec.',
    ),
    TopicSpec(
        TOPIC_DAMPING,
        T_VECTOR3,
        (NODE_BENCH_PLANT, NODE_RRSA_CONTROLLER),
        _ALL,
        'stamp: step the value acts from; x: damping Ns/m; y: that step; z: previous damping Ns/m',
        'Active damping: one message at step 0 and one per accepted change.',
        qos='latched',
        per_step=False,
    ),
    TopicSpec(
        TOPIC_DIAGNOSTICS,
        T_DIAGNOSTICS,
        ('every node',),
        _ALL,
        'key/values',
        'Node status; parameter changes (name, value, effective step) via param_change_status.',
        qos='diagnostics',
        per_step=False,
    ),
    TopicSpec(
        TOPIC_PARAMETER_EVENTS,
        T_PARAMETER_EVENT,
        ('every node (rclpy)',),
        _ALL,
        '',
        "rclpy's parameter events (stamped with the node's sim-time clock); recorded for the log.",
        qos='parameter_events',
        per_step=False,
    ),
)

TOPIC_BY_NAME: dict[str, TopicSpec] = {t.name: t for t in TOPICS}


def topic(name: str) -> TopicSpec:
    """The TopicSpec of a topic name (KeyError names the topic)."""
    try:
        return TOPIC_BY_NAME[name]
    except KeyError:
        raise KeyError(f'unknown topic {name!r}; known: {", ".join(TOPIC_BY_NAME)}') from None


def topics_for_mode(mode: str, *, per_step: bool | None = None) -> tuple[TopicSpec, ...]:
    """Topics present in ``mode`` ('hil' or 'vehicle'), optionally only (non-)per-step ones."""
    if mode not in MODES:
        raise ValueError(f'unknown mode {mode!r}; expected one of {MODES}')
    return tuple(t for t in TOPICS if mode in t.modes and (per_step is None or t.per_step == per_step))


def bag_topics(mode: str | None = None) -> list[tuple[str, str]]:
    """``[(topic, type_name)]`` to record (all topics, or those of a mode)."""
    rows = TOPICS if mode is None else topics_for_mode(mode)
    return [(t.name, t.type_name) for t in rows]


def topic_table_markdown() -> str:
    """The README topic table (topic, type, publisher, subscribers, units, QoS)."""
    lines = [
        '| topic | type | publisher | subscribers | units / fields | QoS |',
        '| --- | --- | --- | --- | --- | --- |',
    ]
    for t in TOPICS:
        q = t.qos_spec
        qos = f'{q.reliability}, {q.history}' + (f'({q.depth})' if q.history == 'keep_last' else '')
        qos += f', {q.durability}'
        lines.append(f'| `{t.name}` | `{t.type_name}` | {t.publisher} | {", ".join(t.subscribers)} | {t.units} | {qos} |')
    return '\n'.join(lines)


# ---------------------------------------------------------------------------------------------
# Message classes (lazy) and builders
# ---------------------------------------------------------------------------------------------

_messages: ModuleType | None = None


def _m() -> ModuleType:
    global _messages
    if _messages is None:
        from rrsa_msgs_py import messages

        _messages = messages
    return _messages


def msg_class(type_name: str) -> Any:
    """rclpy message class of 'pkg/msg/Name' (imports the ROS message package)."""
    return _m().msg_class(type_name)


def stamp_of_step(k: int) -> Any:
    """builtin_interfaces.msg.Time of step ``k``, built from integer nanoseconds."""
    return _m().stamp_of_step(k)


def clock(k: int) -> Any:
    """rosgraph_msgs/Clock of step ``k``."""
    return _m().clock(k)


def joint_state(
    k: int,
    names: Sequence[str],
    position: Sequence[float],
    velocity: Sequence[float] = (),
    effort: Sequence[float] = (),
    frame_id: str = '',
) -> Any:
    """sensor_msgs/JointState at step ``k``."""
    return _m().joint_state(k, names, position, velocity, effort, frame_id)


def rrsa_state(k: int, theta: float, omega: float, torque: float) -> Any:
    """JointState of joint 'rrsa' (rad, rad/s, N m): /rrsa/reference and /rrsa/measured."""
    return _m().joint_state(k, (JOINT_RRSA,), (theta,), (omega,), (torque,), '')


def road_profile(k: int, zr: float, vr: float) -> Any:
    """JointState of prismatic joint 'road' (m, m/s), effort [0.0]: /road/profile."""
    return _m().joint_state(k, (JOINT_ROAD,), (zr,), (vr,), (0.0,), FRAME_ROAD)


def wrench(
    k: int,
    frame_id: str,
    fx: float = 0.0,
    fy: float = 0.0,
    fz: float = 0.0,
    tx: float = 0.0,
    ty: float = 0.0,
    tz: float = 0.0,
) -> Any:
    """geometry_msgs/WrenchStamped at step ``k``."""
    return _m().wrench(k, frame_id, fx, fy, fz, tx, ty, tz)


def load_cell(k: int, force: float) -> Any:
    """/bench/load_cell: force.x in frame 'load_cell' (N)."""
    return _m().wrench(k, FRAME_LOAD_CELL, force, 0.0, 0.0, 0.0, 0.0, 0.0)


def damper_force(k: int, force: float) -> Any:
    """/quarter_car/damper_force: force.z on the sprung mass, frame 'suspension' (N, + up)."""
    return _m().wrench(k, FRAME_SUSPENSION, 0.0, 0.0, force, 0.0, 0.0, 0.0)


def scalar(k: int, x: float, y: float = 0.0, z: float = 0.0, frame_id: str = '') -> Any:
    """geometry_msgs/Vector3Stamped carrying a scalar in x (companions in y, z)."""
    return _m().vector3(k, x, y, z, frame_id)


def kollmorgen_current(k: int, current: float, unsaturated: float | None = None) -> Any:
    """/kollmorgen/current: x commanded (saturated) A, y unsaturated demand A."""
    return _m().vector3(k, current, current if unsaturated is None else unsaturated, 0.0, FRAME_KOLLMORGEN)


def rrsa_current(k: int, current: float) -> Any:
    """/rrsa/current: x RRSA current A."""
    return _m().vector3(k, current, 0.0, 0.0, FRAME_RRSA)


def power(k: int, watts: float, joules: float = 0.0) -> Any:
    """/power/{mech,elec,loss}: x power W, y energy since step 0 J."""
    return _m().vector3(k, watts, joules, 0.0, FRAME_POWER)


def damping(k: int, value: float, previous: float | None = None) -> Any:
    """/bench/damping: stamp = step ``k`` the value acts from; x value, y k, z previous."""
    prev = value if previous is None else previous
    return _m().vector3(k, value, float(k), prev, FRAME_BENCH)


@dataclass(frozen=True)
class QuarterCarState:
    """The quarter-car quantities carried by /quarter_car/state (SI units)."""

    zs: float
    zu: float
    vs: float
    vu: float
    acc_s: float
    acc_u: float
    ft: float  # tyre force N (>= 0, 0 on lift-off)
    zr: float = 0.0  # road height under the tyre m
    vr: float = 0.0  # road velocity m/s

    @property
    def deflection(self) -> float:
        """Suspension deflection zs - zu (m)."""
        return self.zs - self.zu


def quarter_car_state(k: int, s: QuarterCarState) -> Any:
    """trajectory_msgs/JointTrajectory with one point holding ``s`` (see the module table)."""
    return _m().quarter_car_state(k, s)


def diagnostic_array(k: int, statuses: Iterable[Any]) -> Any:
    """diagnostic_msgs/DiagnosticArray at step ``k``."""
    return _m().diagnostic_array(k, statuses)


def diagnostic_status(
    name: str, message: str, level: int = 0, hardware_id: str = '', values: dict[str, Any] | None = None
) -> Any:
    """diagnostic_msgs/DiagnosticStatus (level 0 OK, 1 WARN, 2 ERROR, 3 STALE)."""
    return _m().diagnostic_status(name, message, level, hardware_id, values or {})


def param_change_status(node: str, name: str, value: Any, effective_step: int) -> Any:
    """DiagnosticStatus announcing that ``node.name = value`` acts from ``effective_step``."""
    return diagnostic_status(
        f'{node}: parameter change',
        f'{name} = {value!r} from step {effective_step}',
        0,
        node,
        {'parameter': name, 'value': repr(value), 'effective_step': str(int(effective_step))},
    )


# ---------------------------------------------------------------------------------------------
# Readers: duck-typed, work on rclpy messages and on rosbags-deserialized ones
# ---------------------------------------------------------------------------------------------


def read_joint(msg: Any, name: str = JOINT_RRSA) -> tuple[int, float, float, float]:
    """``(k, position, velocity, effort)`` of joint ``name`` (missing arrays read as nan)."""
    names = list(msg.name)
    try:
        i = names.index(name)
    except ValueError:
        raise ValueError(f'joint {name!r} not in JointState (names {names})') from None

    def at(arr: Any) -> float:
        return float(arr[i]) if len(arr) > i else math.nan

    return step_of(msg), at(msg.position), at(msg.velocity), at(msg.effort)


def read_rrsa_state(msg: Any) -> tuple[int, float, float, float]:
    """``(k, theta rad, omega rad/s, torque N m)`` of /rrsa/reference or /rrsa/measured."""
    return read_joint(msg, JOINT_RRSA)


def read_road_profile(msg: Any) -> tuple[int, float, float]:
    """``(k, zr m, vr m/s)`` of /road/profile."""
    k, z, v, _ = read_joint(msg, JOINT_ROAD)
    return k, z, v


def read_wrench(msg: Any) -> tuple[int, float, float, float, float, float, float]:
    """``(k, fx, fy, fz, tx, ty, tz)`` of a WrenchStamped."""
    f = msg.wrench.force
    t = msg.wrench.torque
    return step_of(msg), float(f.x), float(f.y), float(f.z), float(t.x), float(t.y), float(t.z)


def read_load_cell(msg: Any) -> tuple[int, float]:
    """``(k, F_lc N)`` of /bench/load_cell."""
    return step_of(msg), float(msg.wrench.force.x)


def read_damper_force(msg: Any) -> tuple[int, float]:
    """``(k, F N)`` of /quarter_car/damper_force."""
    return step_of(msg), float(msg.wrench.force.z)


def read_vector3(msg: Any) -> tuple[int, float, float, float]:
    """``(k, x, y, z)`` of a Vector3Stamped."""
    v = msg.vector
    return step_of(msg), float(v.x), float(v.y), float(v.z)


def read_scalar(msg: Any) -> tuple[int, float]:
    """``(k, x)`` of a Vector3Stamped scalar (currents, powers)."""
    return step_of(msg), float(msg.vector.x)


def read_damping(msg: Any) -> tuple[int, float, float]:
    """``(effective step, damping Ns/m, previous Ns/m)`` of /bench/damping."""
    k, x, _, z = read_vector3(msg)
    return k, x, z


def read_clock(msg: Any) -> int:
    """Step of a rosgraph_msgs/Clock."""
    return step_of_stamp(msg.clock)


def read_quarter_car_state(msg: Any) -> tuple[int, QuarterCarState]:
    """``(k, QuarterCarState)`` of /quarter_car/state."""
    names = tuple(msg.joint_names)
    if names != QC_JOINTS:
        raise ValueError(f'/quarter_car/state joints {names} != {QC_JOINTS}')
    if len(msg.points) != 1:
        raise ValueError(f'/quarter_car/state must have one point, got {len(msg.points)}')
    p = msg.points[0]
    pos, vel, acc, eff = p.positions, p.velocities, p.accelerations, p.effort
    s = QuarterCarState(
        zs=float(pos[0]),
        zu=float(pos[1]),
        vs=float(vel[0]),
        vu=float(vel[1]),
        acc_s=float(acc[0]),
        acc_u=float(acc[1]),
        ft=float(eff[2]),
        zr=float(pos[2]),
        vr=float(vel[2]),
    )
    return step_of(msg), s


def read_param_changes(msg: Any) -> list[tuple[str, str, str, int]]:
    """``[(node, parameter, value repr, effective step)]`` announced in a DiagnosticArray."""
    out = []
    for st in msg.status:
        if not st.name.endswith(': parameter change'):
            continue
        kv = {v.key: v.value for v in st.values}
        out.append((st.hardware_id, kv.get('parameter', ''), kv.get('value', ''), int(kv.get('effective_step', -1))))
    return out


# ---------------------------------------------------------------------------------------------
# Fast fixed-layout CDR codecs (pure Python, no rclpy)
# ---------------------------------------------------------------------------------------------
#
# The loop messages have a fixed layout once their strings (frame ids, joint names) and array
# lengths are fixed by this contract, so their CDR (XCDR1, little endian, what rmw_fastrtps
# puts on the wire and rosbag2 stores) is one ``struct`` format. Encoding with it is ~10x faster
# than building an rclpy message and letting rclpy serialize it, the padding bytes are zero (rclpy's
# serializer leaves padding bytes uninitialised, so its bytes differ from run to run even for equal
# messages), and ``Publisher.publish(bytes)`` / ``create_subscription(..., raw=True)`` move the
# bytes without any Python message object. ``decode`` checks every constant (encapsulation,
# strings, lengths) and raises ``ValueError`` on a message with another layout, so a caller can
# fall back to ``rclpy.serialization.deserialize_message``.


class CdrLayout:
    """Fixed CDR layout of one message; ``encode(k, *values)`` / ``decode(buf) -> (k, *values)``."""

    def __init__(self, type_name: str, items: list[tuple[str, Any]]):
        # items: ('stamp', None) | ('str', s) | ('u32', const) | ('f64', n) | ('f64seq', n)
        #        | ('strseq', names) | ('i32c', const)
        self.type_name = type_name
        fmt = ['<2s2x']  # encapsulation: CDR_LE 0x0001, options 0
        tmpl: list[Any] = [b'\x00\x01']
        var: list[int] = []
        off = 0

        def align(n: int) -> None:
            nonlocal off
            pad = (-off) % n
            if pad:
                fmt.append(f'{pad}x')
                off += pad

        def const(f: str, size: int, value: Any) -> None:
            nonlocal off
            fmt.append(f)
            tmpl.append(value)
            off += size

        def string(s: str) -> None:
            b = s.encode() + b'\x00'
            align(4)
            const('I', 4, len(b))
            const(f'{len(b)}s', len(b), b)

        stamp_idx = -1
        for kind, arg in items:
            if kind == 'stamp':
                align(4)
                stamp_idx = len(tmpl)
                fmt.append('iI')
                tmpl.extend((0, 0))
                off += 8
            elif kind == 'str':
                string(arg)
            elif kind == 'strseq':
                align(4)
                const('I', 4, len(arg))
                for s in arg:
                    string(s)
            elif kind in ('u32', 'i32c'):
                align(4)
                const('I' if kind == 'u32' else 'i', 4, arg)
            elif kind in ('f64', 'f64seq'):
                if kind == 'f64seq':
                    align(4)
                    const('I', 4, arg)
                if arg:
                    align(8)
                    fmt.append(f'{arg}d')
                    var.extend(range(len(tmpl), len(tmpl) + arg))
                    tmpl.extend([0.0] * arg)
                    off += 8 * arg
            else:  # pragma: no cover - programming error
                raise ValueError(kind)
        if stamp_idx < 0:
            raise ValueError('layout needs a stamp')
        self._struct = struct.Struct(''.join(fmt))
        # Pad to a multiple of 4 only: rosbags tolerates at most 3 trailing bytes (rclpy's
        # serialize_message leaves longer uninitialised tails after empty sequences).
        self._tail = bytes((-off) % 4)
        self._tmpl = tmpl
        self._stamp = stamp_idx
        self._var = var
        self.n_values = len(var)
        #: Encoded size in bytes (encapsulation header and trailing padding included).
        self.size = self._struct.size + len(self._tail)
        # Constants checked on decode (everything except stamp and float values).
        self._consts = [(i, v) for i, v in enumerate(tmpl) if i not in (stamp_idx, stamp_idx + 1) and i not in set(var)]
        self._get = itemgetter(*var) if len(var) > 1 else (lambda t: (t[var[0]],)) if var else (lambda t: ())
        # Contiguous float run: fast path for encode (one slice assignment).
        self._run = (var[0], var[-1] + 1) if var and var == list(range(var[0], var[-1] + 1)) else None

    def encode(self, k: int, *values: float) -> bytes:
        """CDR bytes (with encapsulation header) of step ``k`` with ``values`` in layout order."""
        if len(values) != self.n_values:
            raise ValueError(f'{self.type_name}: expected {self.n_values} values, got {len(values)}')
        a = list(self._tmpl)
        a[self._stamp], a[self._stamp + 1] = sec_nanosec_of_step(k)
        if self._run is not None:
            a[self._run[0] : self._run[1]] = values
        else:
            for i, v in zip(self._var, values):
                a[i] = v
        return self._struct.pack(*a) + self._tail if self._tail else self._struct.pack(*a)

    def decode(self, buf: bytes | bytearray | memoryview) -> tuple[Any, ...]:
        """``(k, *values)``; ``ValueError`` if ``buf`` does not have this exact layout."""
        n = self._struct.size
        if not n <= len(buf) <= n + 7:
            raise ValueError(f'{self.type_name}: {len(buf)} bytes, layout has {self.size}')
        t = self._struct.unpack_from(buf)
        for i, v in self._consts:
            if t[i] != v:
                raise ValueError(f'{self.type_name}: field {i} is {t[i]!r}, layout expects {v!r}')
        sec, nsec = t[self._stamp], t[self._stamp + 1]
        if sec < 0 or not 0 <= nsec < _NS_PER_S:
            raise StampError(f'bad stamp {sec}.{nsec:09d}')
        return (step_of_ns(sec * _NS_PER_S + nsec), *self._get(t))


def joint_state_layout(names: Sequence[str], frame_id: str = '', *, effort: bool = True) -> CdrLayout:
    """Layout of a JointState; values: positions, velocities, [efforts] (len(names) each)."""
    n = len(names)
    return CdrLayout(
        T_JOINT_STATE,
        [
            ('stamp', None),
            ('str', frame_id),
            ('strseq', tuple(names)),
            ('f64seq', n),
            ('f64seq', n),
            ('f64seq', n if effort else 0),
        ],
    )


def wrench_layout(frame_id: str) -> CdrLayout:
    """Layout of a WrenchStamped; values: fx, fy, fz, tx, ty, tz."""
    return CdrLayout(T_WRENCH, [('stamp', None), ('str', frame_id), ('f64', 6)])


def vector3_layout(frame_id: str) -> CdrLayout:
    """Layout of a Vector3Stamped; values: x, y, z."""
    return CdrLayout(T_VECTOR3, [('stamp', None), ('str', frame_id), ('f64', 3)])


def clock_layout() -> CdrLayout:
    """Layout of a rosgraph_msgs/Clock; no values."""
    return CdrLayout(T_CLOCK, [('stamp', None)])


def quarter_car_layout() -> CdrLayout:
    """Layout of /quarter_car/state; values: positions(3), velocities(3), accelerations(3), effort(3)."""
    n = len(QC_JOINTS)
    return CdrLayout(
        T_TRAJECTORY,
        [
            ('stamp', None),
            ('str', FRAME_QUARTER_CAR),
            ('strseq', QC_JOINTS),
            ('u32', 1),  # one point
            ('f64seq', n),
            ('f64seq', n),
            ('f64seq', n),
            ('f64seq', n),
            ('i32c', 0),
            ('u32', 0),  # time_from_start 0 s
        ],
    )


#: Codec of every per-step topic (the layout this contract publishes).
CODECS: dict[str, CdrLayout] = {
    TOPIC_CLOCK: clock_layout(),
    TOPIC_ROAD: joint_state_layout((JOINT_ROAD,), FRAME_ROAD),
    TOPIC_REFERENCE: joint_state_layout((JOINT_RRSA, JOINT_SPRUNG)),
    TOPIC_MEASURED: joint_state_layout((JOINT_RRSA,)),
    TOPIC_LOAD_CELL: wrench_layout(FRAME_LOAD_CELL),
    TOPIC_DAMPER_FORCE: wrench_layout(FRAME_SUSPENSION),
    TOPIC_QC_STATE: quarter_car_layout(),
    TOPIC_KOLLMORGEN_CURRENT: vector3_layout(FRAME_KOLLMORGEN),
    TOPIC_RRSA_CURRENT: vector3_layout(FRAME_RRSA),
    TOPIC_POWER_MECH: vector3_layout(FRAME_POWER),
    TOPIC_POWER_ELEC: vector3_layout(FRAME_POWER),
    TOPIC_POWER_LOSS: vector3_layout(FRAME_POWER),
    TOPIC_DAMPING: vector3_layout(FRAME_BENCH),
}


def encode_quarter_car_state(k: int, s: QuarterCarState) -> bytes:
    """CDR bytes of /quarter_car/state (same content as :func:`quarter_car_state`)."""
    return CODECS[TOPIC_QC_STATE].encode(k, s.zs, s.zu, s.zr, s.vs, s.vu, s.vr, s.acc_s, s.acc_u, 0.0, 0.0, 0.0, s.ft)


def decode_quarter_car_state(buf: bytes) -> tuple[int, QuarterCarState]:
    """``(k, QuarterCarState)`` of /quarter_car/state CDR bytes."""
    k, zs, zu, zr, vs, vu, vr, a_s, a_u, _, _, _, ft = CODECS[TOPIC_QC_STATE].decode(buf)
    return k, QuarterCarState(zs, zu, vs, vu, a_s, a_u, ft, zr, vr)
