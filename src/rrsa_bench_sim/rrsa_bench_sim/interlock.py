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

from .bench import BenchParams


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
        self.params = params
        self.full_scale = params.load_cell_full_scale
        self.dt = dt
        self.saturated_steps = 0
        self.trip: Trip | None = None
        self.warnings: set[str] = set()

    def check(self, k: int, current: float, request: float, theta_ref: float, theta_out: float, load_cell: float) -> Trip | None:
        """Trip (or None) for the signals of step ``k``; warnings of this step in ``warnings``."""
        p = self.params
        if self.warnings:
            self.warnings = set()
        if self.trip is not None:
            return self.trip
        t = k * self.dt
        # One finiteness test per step (the sum is non-finite iff a term is, or on overflow).
        if not math.isfinite(current + request + theta_ref + theta_out + load_cell):
            values = {
                'Kollmorgen current': current,
                'current request': request,
                'theta_ref': theta_ref,
                'theta_out': theta_out,
                'load cell': load_cell,
            }
            bad = [name for name, v in values.items() if not math.isfinite(v)] or ['sum of inputs']
            return self._trip('non_finite', k, t, f'non-finite {", ".join(bad)}')
        saturated = abs(request) > abs(current)
        self.saturated_steps = self.saturated_steps + 1 if saturated else 0
        if saturated:
            self.warnings.add('Kollmorgen current saturated')
        if not p.interlocks:
            return None
        if self.saturated_steps * self.dt > p.saturation_trip_time:
            return self._trip(
                'saturation',
                k,
                t,
                f'Kollmorgen current saturated for '
                f'{self.saturated_steps * self.dt * 1e3:.1f} ms (limit {p.saturation_trip_time * 1e3:.0f} ms)',
            )
        if abs(load_cell) > self.full_scale:
            return self._trip('load_cell', k, t, f'load cell {load_cell:.0f} N beyond full scale {self.full_scale:.0f} N')
        err = abs(theta_ref - theta_out)
        if err > p.tracking_limit:
            return self._trip('tracking', k, t, f'tracking error {err:.3f} rad beyond {p.tracking_limit:.3f} rad')
        if abs(load_cell) > p.warn_fraction * self.full_scale:
            self.warnings.add('load cell near full scale')
        if err > p.warn_fraction * p.tracking_limit:
            self.warnings.add('tracking error near limit')
        return None

    def _trip(self, cause: str, k: int, t: float, detail: str) -> Trip:
        self.trip = Trip(cause, k, t, detail)
        return self.trip
