"""Error classes of the road profile and quarter car core."""

from __future__ import annotations

from rrsa_msgs_py.params import ParameterError


class QcmError(Exception):
    """Base error of rrsa_qcm."""


class QcmParameterError(QcmError, ParameterError):
    """An invalid rrsa_qcm parameter; the message names it and says why."""
