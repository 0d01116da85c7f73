"""Builders of rclpy message objects for the contract's topics (tests, tools, diagnostics).

The loop itself publishes raw CDR bytes (:mod:`.layouts`); these builders serve the rest. They
import the ROS message packages on first use, so the contract stays importable without rclpy.
Fields are set directly (cheaper than keyword constructors) and every stamp is built from
integer nanoseconds.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Iterable, Sequence
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

from rrsa_msgs_py.timebase import sec_nanosec_of_step

from .names import (
    FRAME_BENCH,
    FRAME_KOLLMORGEN,
    FRAME_LOAD_CELL,
    FRAME_POWER,
    FRAME_QUARTER_CAR,
    FRAME_ROAD,
    FRAME_RRSA,
    FRAME_SUSPENSION,
    JOINT_ROAD,
    JOINT_RRSA,
    QC_JOINTS,
)

if TYPE_CHECKING:  # the layouts import the topic table, which imports msg_class from here
    from .layouts import QuarterCarState


_CLASSES = {
    'Time': 'builtin_interfaces/msg/Time',
    'Clock': 'rosgraph_msgs/msg/Clock',
    'JointState': 'sensor_msgs/msg/JointState',
    'WrenchStamped': 'geometry_msgs/msg/WrenchStamped',
    'Vector3Stamped': 'geometry_msgs/msg/Vector3Stamped',
    'JointTrajectory': 'trajectory_msgs/msg/JointTrajectory',
    'JointTrajectoryPoint': 'trajectory_msgs/msg/JointTrajectoryPoint',
    'DiagnosticArray': 'diagnostic_msgs/msg/DiagnosticArray',
    'DiagnosticStatus': 'diagnostic_msgs/msg/DiagnosticStatus',
    'KeyValue': 'diagnostic_msgs/msg/KeyValue',
}

_classes: dict[str, Any] = {}


def msg_class(type_name: str) -> Any:
    """rclpy message class of 'pkg/msg/Name' (or 'pkg/Name'); imports the ROS message package."""
    cls = _classes.get(type_name)
    if cls is None:
        parts = type_name.split('/')
        if len(parts) == 2:
            parts = [parts[0], 'msg', parts[1]]
        if len(parts) != 3 or parts[1] != 'msg':
            msg = f'not a message type name: {type_name!r}'
            raise ValueError(msg)
        # lazy: the ROS message packages load on first use, so the contract is importable without ROS
        cls = getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
        _classes[type_name] = cls
    return cls


@functools.cache
def _ros() -> SimpleNamespace:
    """The ROS message classes the builders use (imported with the first builder call)."""
    return SimpleNamespace(**{name: msg_class(type_name) for name, type_name in _CLASSES.items()})


def stamp_of_step(k: int) -> Any:
    """builtin_interfaces.msg.Time of step ``k``, built from integer nanoseconds."""
    sec, nsec = sec_nanosec_of_step(k)
    return _ros().Time(sec=sec, nanosec=nsec)


def _stamp(header: Any, k: int, frame_id: str) -> None:
    sec, nsec = sec_nanosec_of_step(k)
    st = header.stamp
    st.sec = sec
    st.nanosec = nsec
    if frame_id:
        header.frame_id = frame_id


def clock(k: int) -> Any:
    """rosgraph_msgs/Clock of step ``k``."""
    m = _ros().Clock()
    sec, nsec = sec_nanosec_of_step(k)
    m.clock.sec = sec
    m.clock.nanosec = nsec
    return m


def joint_state(
    k: int,
    names: Sequence[str],
    position: Sequence[float],
    velocity: Sequence[float] = (),
    effort: Sequence[float] = (),
    frame_id: str = '',
) -> Any:
    """sensor_msgs/JointState at step ``k`` (each array empty or one entry per joint)."""
    n = len(names)
    for label, arr in (('position', position), ('velocity', velocity), ('effort', effort)):
        if len(arr) not in (0, n):
            msg = f'JointState {label} has {len(arr)} entries for {n} joints'
            raise ValueError(msg)
    m = _ros().JointState()
    _stamp(m.header, k, frame_id)
    m.name = list(names)
    m.position = [float(x) for x in position]
    if velocity:
        m.velocity = [float(x) for x in velocity]
    if effort:
        m.effort = [float(x) for x in effort]
    return m


def rrsa_state(k: int, theta: float, omega: float, torque: float) -> Any:
    """JointState of joint 'rrsa' (rad, rad/s, N m): /rrsa/reference and /rrsa/measured."""
    return joint_state(k, (JOINT_RRSA,), (theta,), (omega,), (torque,), '')


def road_profile(k: int, zr: float, vr: float) -> Any:
    """JointState of prismatic joint 'road' (m, m/s), effort [0.0]: /road/profile."""
    return joint_state(k, (JOINT_ROAD,), (zr,), (vr,), (0.0,), FRAME_ROAD)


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
    """geometry_msgs/WrenchStamped at step ``k`` (N, N m)."""
    m = _ros().WrenchStamped()
    _stamp(m.header, k, frame_id)
    f = m.wrench.force
    f.x, f.y, f.z = float(fx), float(fy), float(fz)
    t = m.wrench.torque
    t.x, t.y, t.z = float(tx), float(ty), float(tz)
    return m


def load_cell(k: int, force: float) -> Any:
    """/bench/load_cell: force.x in frame 'load_cell' (N)."""
    return wrench(k, FRAME_LOAD_CELL, fx=force)


def damper_force(k: int, force: float) -> Any:
    """/quarter_car/damper_force: force.z on the sprung mass, frame 'suspension' (N, + up)."""
    return wrench(k, FRAME_SUSPENSION, fz=force)


def scalar(k: int, x: float, y: float = 0.0, z: float = 0.0, frame_id: str = '') -> Any:
    """geometry_msgs/Vector3Stamped carrying a scalar in x (companions in y, z)."""
    m = _ros().Vector3Stamped()
    _stamp(m.header, k, frame_id)
    v = m.vector
    v.x, v.y, v.z = float(x), float(y), float(z)
    return m


def kollmorgen_current(k: int, current: float, unsaturated: float | None = None) -> Any:
    """/kollmorgen/current: x commanded (saturated) A, y unsaturated demand A."""
    return scalar(k, current, current if unsaturated is None else unsaturated, 0.0, FRAME_KOLLMORGEN)


def rrsa_current(k: int, current: float) -> Any:
    """/rrsa/current: x RRSA current A."""
    return scalar(k, current, 0.0, 0.0, FRAME_RRSA)


def power(k: int, watts: float, joules: float = 0.0) -> Any:
    """/power/{mech,elec,loss}: x power W, y energy since step 0 J."""
    return scalar(k, watts, joules, 0.0, FRAME_POWER)


def damping(k: int, value: float, previous: float | None = None) -> Any:
    """/bench/damping: stamp = step ``k`` the value acts from; x value Ns/m, y k, z previous Ns/m."""
    prev = value if previous is None else previous
    return scalar(k, value, float(k), prev, FRAME_BENCH)


def quarter_car_state(k: int, s: QuarterCarState) -> Any:
    """trajectory_msgs/JointTrajectory with one point holding ``s`` (see the contract's topic table)."""
    ros = _ros()
    m = ros.JointTrajectory()
    _stamp(m.header, k, FRAME_QUARTER_CAR)
    m.joint_names = list(QC_JOINTS)
    p = ros.JointTrajectoryPoint()
    p.positions = [float(s.zs), float(s.zu), float(s.zr)]
    p.velocities = [float(s.vs), float(s.vu), float(s.vr)]
    p.accelerations = [float(s.acc_s), float(s.acc_u), 0.0]
    p.effort = [0.0, 0.0, float(s.ft)]
    m.points = [p]
    return m


def diagnostic_status(
    name: str, message: str, level: int = 0, hardware_id: str = '', values: dict[str, Any] | None = None
) -> Any:
    """diagnostic_msgs/DiagnosticStatus (level 0 OK, 1 WARN, 2 ERROR, 3 STALE)."""
    ros = _ros()
    st = ros.DiagnosticStatus()
    st.level = bytes([int(level)])
    st.name = name
    st.message = message
    st.hardware_id = hardware_id
    st.values = [ros.KeyValue(key=str(kk), value=str(vv)) for kk, vv in (values or {}).items()]
    return st


def diagnostic_array(k: int, statuses: Iterable[Any]) -> Any:
    """diagnostic_msgs/DiagnosticArray at step ``k``."""
    m = _ros().DiagnosticArray()
    _stamp(m.header, k, '')
    m.status = list(statuses)
    return m


def param_change_status(node: str, name: str, value: Any, effective_step: int) -> Any:
    """DiagnosticStatus announcing that ``node.name = value`` acts from ``effective_step``."""
    return diagnostic_status(
        f'{node}: parameter change',
        f'{name} = {value!r} from step {effective_step}',
        0,
        node,
        {'parameter': name, 'value': repr(value), 'effective_step': str(int(effective_step))},
    )
