"""ParameterDescriptors of the run's infrastructure nodes (recorder, live view, bag player).

Their parameters are structural: the run script sets them at start (overrides), and a change while
the node runs would mean nothing (a bag already open, a port already bound), so each is read-only and
typed, with its description and range for ``ros2 param describe``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor


def read_only(
    description: str,
    typ: int,
    *,
    lo: float | None = None,
    hi: float | None = None,
    ilo: int | None = None,
    ihi: int | None = None,
    choices: Sequence[str] = (),
) -> ParameterDescriptor:
    """A read-only descriptor of type ``typ`` (a ``ParameterType``); ``lo``/``hi`` a float range,
    ``ilo``/``ihi`` an integer range, ``choices`` the accepted strings (named in the description)."""
    text = f'{description}; one of {", ".join(choices)}' if choices else description
    d = ParameterDescriptor(description=text, type=typ, read_only=True)
    if lo is not None or hi is not None:
        lo_v = -sys.float_info.max if lo is None else lo
        hi_v = sys.float_info.max if hi is None else hi
        d.floating_point_range = [FloatingPointRange(from_value=lo_v, to_value=hi_v, step=0.0)]
    if ilo is not None or ihi is not None:
        d.integer_range = [
            IntegerRange(from_value=-(2**31) if ilo is None else ilo, to_value=2**31 - 1 if ihi is None else ihi, step=0)
        ]
    return d
