"""Error classes of the bench plant, RRSA electric model and power monitor core."""

from __future__ import annotations

from rrsa_msgs_py.params import ParameterError


class BenchSimError(Exception):
    """Base error of rrsa_bench_sim."""


class BenchSimParameterError(BenchSimError, ParameterError):
    """An invalid rrsa_bench_sim parameter; the message names it and says why."""
