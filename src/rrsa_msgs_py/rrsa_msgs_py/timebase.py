"""The graph's time base: the 4 kHz lockstep rate and exact step <-> stamp arithmetic.

Pure standard library (no ROS, no numpy), so the physics cores take their default step length
from here and the loop rate is written once. :mod:`rrsa_msgs_py.contract` re-exports every name.

Step ``k`` (``k >= 0``) is stamped exactly ``k / 4000`` s, built from integer nanoseconds
``k * 250_000`` (never from a float): :func:`ns_of_step` and :func:`step_of_ns` are exact
inverses, and the step of a stamp that is not on the 4 kHz grid is refused (:class:`StampError`).
"""

from __future__ import annotations

import numbers
from typing import Any

#: Lockstep rate (steps per simulated second), Hz.
STEP_HZ = 4000
#: Step length in integer nanoseconds (exactly 1e9 / STEP_HZ).
STEP_NS = 250_000
#: Step length in seconds (1 / STEP_HZ); the default ``dt`` of the physics cores.
DT = 1.0 / STEP_HZ
#: Nanoseconds per second.
NS_PER_S = 1_000_000_000

assert STEP_HZ * STEP_NS == NS_PER_S  # noqa: S101 - a constant of this module, checked at import


class StampError(ValueError):
    """A stamp is not on the 4 kHz grid (or is negative), or a step is not a non-negative integer."""


def _as_int_step(k: Any) -> int:
    """``k`` as an int if it is an integral number (numpy integers included) but not a bool."""
    if isinstance(k, numbers.Integral) and not isinstance(k, bool):
        return int(k)
    msg = f'step must be an integer, got {type(k).__name__} {k!r}'
    raise StampError(msg)


def ns_of_step(k: int) -> int:
    """Integer nanoseconds of step ``k``: ``k * 250000`` ns."""
    if k.__class__ is not int:  # bool, numpy integers, floats: the slow, checked path
        k = _as_int_step(k)
    if k < 0:
        msg = f'step must be >= 0, got {k}'
        raise StampError(msg)
    return k * STEP_NS


def sec_nanosec_of_step(k: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of step ``k`` (the builtin_interfaces/Time fields)."""
    return divmod(ns_of_step(k), NS_PER_S)


def step_of_ns(ns: int) -> int:
    """Step of an integer-nanosecond time; :class:`StampError` off the grid or negative."""
    if ns < 0:
        msg = f'time must be >= 0, got {ns} ns'
        raise StampError(msg)
    k, rem = divmod(int(ns), STEP_NS)
    if rem:
        msg = f'time {ns} ns is not on the {STEP_HZ} Hz grid (remainder {rem} ns)'
        raise StampError(msg)
    return k


def ns_of_stamp(stamp: Any) -> int:
    """Integer nanoseconds of a Time-like object (``.sec``, ``.nanosec``)."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def step_of_sec_nanosec(sec: int, nanosec: int) -> int:
    """Step of a ``(sec, nanosec)`` pair; :class:`StampError` if nanosec is out of range or off the grid."""
    if not 0 <= nanosec < NS_PER_S:
        msg = f'nanosec out of range: {nanosec}'
        raise StampError(msg)
    return step_of_ns(sec * NS_PER_S + nanosec)


def step_of_stamp(stamp: Any) -> int:
    """Step of a builtin_interfaces/Time (rclpy or rosbags); :class:`StampError` off the 4 kHz grid."""
    return step_of_sec_nanosec(int(stamp.sec), int(stamp.nanosec))


def step_of(msg: Any) -> int:
    """Step of a stamped message (``header.stamp``) or of a rosgraph_msgs/Clock (``clock``)."""
    header = getattr(msg, 'header', None)
    if header is not None:
        return step_of_stamp(header.stamp)
    return step_of_stamp(msg.clock)


def time_of_step(k: int) -> float:
    """Simulated time of step ``k``, s (for plotting; stamps use integers)."""
    return ns_of_step(k) / NS_PER_S
