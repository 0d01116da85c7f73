"""rclpy message builders of the contract (imports the ROS message packages).

Import :mod:`rrsa_msgs_py.contract` instead of this module: the contract is importable without
ROS and forwards its builders here on first use. Builders set fields directly (cheaper than
keyword constructors) and stamp every message from integer nanoseconds.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable, Sequence
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from rrsa_msgs_py.contract import FRAME_QUARTER_CAR, QC_JOINTS, QuarterCarState, sec_nanosec_of_step

_classes: dict[str, Any] = {}


def msg_class(type_name: str) -> Any:
    """Message class of 'pkg/msg/Name' (or 'pkg/Name')."""
    cls = _classes.get(type_name)
    if cls is None:
        parts = type_name.split('/')
        if len(parts) == 2:
            parts = [parts[0], 'msg', parts[1]]
        if len(parts) != 3 or parts[1] != 'msg':
            raise ValueError(f'not a message type name: {type_name!r}')
        cls = getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
        _classes[type_name] = cls
    return cls


def stamp_of_step(k: int) -> Time:
    sec, nsec = sec_nanosec_of_step(k)
    return Time(sec=sec, nanosec=nsec)


def _stamp(header: Any, k: int, frame_id: str) -> None:
    sec, nsec = sec_nanosec_of_step(k)
    st = header.stamp
    st.sec = sec
    st.nanosec = nsec
    if frame_id:
        header.frame_id = frame_id


def clock(k: int) -> Clock:
    m = Clock()
    sec, nsec = sec_nanosec_of_step(k)
    m.clock.sec = sec
    m.clock.nanosec = nsec
    return m


def joint_state(
    k: int,
    names: Sequence[str],
    position: Sequence[float],
    velocity: Sequence[float],
    effort: Sequence[float],
    frame_id: str,
) -> JointState:
    n = len(names)
    for label, arr in (('position', position), ('velocity', velocity), ('effort', effort)):
        if len(arr) not in (0, n):
            raise ValueError(f'JointState {label} has {len(arr)} entries for {n} joints')
    m = JointState()
    _stamp(m.header, k, frame_id)
    m.name = list(names)
    m.position = [float(x) for x in position]
    if velocity:
        m.velocity = [float(x) for x in velocity]
    if effort:
        m.effort = [float(x) for x in effort]
    return m


def wrench(k: int, frame_id: str, fx: float, fy: float, fz: float, tx: float, ty: float, tz: float) -> WrenchStamped:
    m = WrenchStamped()
    _stamp(m.header, k, frame_id)
    f = m.wrench.force
    f.x, f.y, f.z = float(fx), float(fy), float(fz)
    t = m.wrench.torque
    t.x, t.y, t.z = float(tx), float(ty), float(tz)
    return m


def vector3(k: int, x: float, y: float, z: float, frame_id: str) -> Vector3Stamped:
    m = Vector3Stamped()
    _stamp(m.header, k, frame_id)
    v = m.vector
    v.x, v.y, v.z = float(x), float(y), float(z)
    return m


def quarter_car_state(k: int, s: QuarterCarState) -> JointTrajectory:
    m = JointTrajectory()
    _stamp(m.header, k, FRAME_QUARTER_CAR)
    m.joint_names = list(QC_JOINTS)
    p = JointTrajectoryPoint()
    p.positions = [float(s.zs), float(s.zu), float(s.zr)]
    p.velocities = [float(s.vs), float(s.vu), float(s.vr)]
    p.accelerations = [float(s.acc_s), float(s.acc_u), 0.0]
    p.effort = [0.0, 0.0, float(s.ft)]
    m.points = [p]
    return m


def diagnostic_status(name: str, message: str, level: int, hardware_id: str, values: dict[str, Any]) -> DiagnosticStatus:
    st = DiagnosticStatus()
    st.level = bytes([int(level)])
    st.name = name
    st.message = message
    st.hardware_id = hardware_id
    st.values = [KeyValue(key=str(kk), value=str(vv)) for kk, vv in values.items()]
    return st


def diagnostic_array(k: int, statuses: Iterable[DiagnosticStatus]) -> DiagnosticArray:
    m = DiagnosticArray()
    _stamp(m.header, k, '')
    m.status = list(statuses)
    return m
