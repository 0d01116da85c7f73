"""Readers of the contract's messages: duck-typed, they work on rclpy messages and on rosbags-deserialized ones."""

from __future__ import annotations

import math
from typing import Any

from rrsa_msgs_py.timebase import step_of, step_of_stamp

from .layouts import QuarterCarState
from .names import JOINT_ROAD, JOINT_RRSA, QC_JOINTS


def read_joint(msg: Any, name: str = JOINT_RRSA) -> tuple[int, float, float, float]:
    """``(k, position, velocity, effort)`` of joint ``name`` (missing arrays read as nan)."""
    names = list(msg.name)
    try:
        i = names.index(name)
    except ValueError:
        err = f'joint {name!r} not in JointState (names {names})'
        raise ValueError(err) from None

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
        err = f'/quarter_car/state joints {names} != {QC_JOINTS}'
        raise ValueError(err)
    if len(msg.points) != 1:
        err = f'/quarter_car/state must have one point, got {len(msg.points)}'
        raise ValueError(err)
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
