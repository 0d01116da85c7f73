"""Bench interlocks: the logic that trips the bench before a runaway loop hurts the damper.

Pure core (no ROS, no timing assumptions: time is counted in steps of ``dt``). The bench
trips when

- the Kollmorgen current stays saturated (the request exceeds the limit) for longer than
  ``saturation_trip_time``;
- the load cell exceeds its full scale;
- the tracking error abs(theta_ref - theta_out) exceeds ``tracking_limit``;
- an input (current, reference) is not finite.

Thresholds are ``bench_plant`` parameters (:class:`rrsa_bench_sim.bench.BenchParams`).
Warnings (not trips) are raised at ``warn_fraction`` of the load-cell full scale, of the
tracking limit, and whenever the current is saturated. On a trip the bench forces the
current to zero and brings the piston to rest (see :class:`rrsa_bench_sim.bench.BenchPlant`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rrsa_msgs_py.jit import njit

from .bench import BenchParams

#: Trip causes by the code :func:`interlock_step` returns (0: no trip).
CAUSES = ('', 'non_finite', 'saturation', 'load_cell', 'tracking')
#: Warning bits of :func:`interlock_step`'s result (``code + 8 * bits``).
WARN_SATURATED, WARN_LOAD_CELL, WARN_TRACKING = 1, 2, 4
WARNINGS = {
    WARN_SATURATED: 'Kollmorgen current saturated',
    WARN_LOAD_CELL: 'load cell near full scale',
    WARN_TRACKING: 'tracking error near limit',
}


def thresholds(p: BenchParams) -> np.ndarray:
    """The kernel's thresholds: armed (1/0), saturation trip time (s), full scale (N), tracking limit
    (rad), warn fraction."""
    return np.array(
        [1.0 if p.interlocks else 0.0, p.saturation_trip_time, p.load_cell_full_scale, p.tracking_limit, p.warn_fraction]
    )


@njit(cache=True)
def interlock_step(
    th: np.ndarray, sat_steps: np.ndarray, dt: float, current: float, request: float, theta_ref: float, theta_out: float,
    load_cell: float,
) -> int:  # fmt: skip
    """One step of the interlock logic (:meth:`Interlock.check` before a trip): trip cause code
    (index of :data:`CAUSES`) plus 8 times the warning bits; ``sat_steps[0]`` counts saturated steps."""
    # One finiteness test per step (the sum is non-finite iff a term is, or on overflow).
    if not math.isfinite(current + request + theta_ref + theta_out + load_cell):
        return 1
    saturated = abs(request) > abs(current)
    sat_steps[0] = sat_steps[0] + 1 if saturated else 0
    warn = WARN_SATURATED if saturated else 0
    if th[0] == 0.0:
        return 8 * warn
    if sat_steps[0] * dt > th[1]:
        return 2
    if abs(load_cell) > th[2]:
        return 3
    err = abs(theta_ref - theta_out)
    if err > th[3]:
        return 4
    if abs(load_cell) > th[4] * th[2]:
        warn |= WARN_LOAD_CELL
    if err > th[4] * th[3]:
        warn |= WARN_TRACKING
    return 8 * warn


@dataclass(frozen=True)
class Trip:
    """Why and when the bench tripped: ``cause`` (saturation|load_cell|tracking|non_finite),
    ``step``, simulated ``time`` (s) and a sentence for the operator."""

    cause: str
    step: int
    time: float
    detail: str

    @property
    def message(self) -> str:
        return f'bench interlock trip: {self.detail} at step {self.step} (t = {self.time:.4f} s)'


class Interlock:
    """Step-by-step interlock state; :meth:`check` once per step."""

    def __init__(self, params: BenchParams, dt: float) -> None:
        self.full_scale = params.load_cell_full_scale
        self.dt = dt
        #: Saturated steps in a row, the array the kernel counts in.
        self.sat_steps = np.zeros(1, dtype=np.int64)
        self.trip: Trip | None = None
        self.warnings: set[str] = set()
        self.params = params

    @property
    def params(self) -> BenchParams:
        return self._params

    @params.setter
    def params(self, p: BenchParams) -> None:
        self._params = p
        self.thresholds = thresholds(p)
        self.thresholds[2] = self.full_scale  # the full scale the interlock was armed with

    @property
    def saturated_steps(self) -> int:
        return int(self.sat_steps[0])

    def check(self, k: int, current: float, request: float, theta_ref: float, theta_out: float, load_cell: float) -> Trip | None:
        """Trip (or None) for the signals of step ``k``; warnings of this step in ``warnings``."""
        if self.warnings:
            self.warnings = set()
        if self.trip is not None:
            return self.trip
        r = interlock_step(
            self.thresholds, self.sat_steps, float(self.dt), float(current), float(request), float(theta_ref), float(theta_out),
            float(load_cell),
        )  # fmt: skip
        code, bits = r % 8, r // 8
        for bit, text in WARNINGS.items():
            if bits & bit:
                self.warnings.add(text)
        if code == 0:
            return None
        return self.trip_of(code, k, current, request, theta_ref, theta_out, load_cell)

    def trip_of(
        self, code: int, k: int, current: float, request: float, theta_ref: float, theta_out: float, load_cell: float
    ) -> Trip:
        """The trip of cause ``code`` (of :data:`CAUSES`) at step ``k`` with that step's signals, its
        sentence for the operator; the interlock stays tripped."""
        p = self.params
        t = k * self.dt
        cause = CAUSES[code]
        if cause == 'non_finite':
            values = {
                'Kollmorgen current': current,
                'current request': request,
                'theta_ref': theta_ref,
                'theta_out': theta_out,
                'load cell': load_cell,
            }
            bad = [name for name, v in values.items() if not math.isfinite(v)] or ['sum of inputs']
            detail = f'non-finite {", ".join(bad)}'
        elif cause == 'saturation':
            detail = (
                f'Kollmorgen current saturated for '
                f'{self.saturated_steps * self.dt * 1e3:.1f} ms (limit {p.saturation_trip_time * 1e3:.0f} ms)'
            )
        elif cause == 'load_cell':
            detail = f'load cell {load_cell:.0f} N beyond full scale {self.full_scale:.0f} N'
        else:
            err = abs(theta_ref - theta_out)
            detail = f'tracking error {err:.3f} rad beyond {p.tracking_limit:.3f} rad'
        self.trip = Trip(cause, k, t, detail)
        return self.trip
