"""Error classes of the engine, scenarios and CLI core."""

from __future__ import annotations

from rrsa_msgs_py.params import ParameterError


class HilError(Exception):
    """Base error of rrsa_hil."""


class HilParameterError(HilError, ParameterError):
    """An invalid rrsa_hil parameter; the message names it and says why."""
