"""Error classes of the PID, compensators and RRSA strategies core."""

from __future__ import annotations

from rrsa_msgs_py.params import ParameterError


class CompensatorError(Exception):
    """Base error of rrsa_compensator."""


class CompensatorParameterError(CompensatorError, ParameterError):
    """An invalid rrsa_compensator parameter; the message names it and says why."""
