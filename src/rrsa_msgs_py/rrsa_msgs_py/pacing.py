"""Wall-clock pacing of the lockstep and the timing of its steps (pure: numpy and the standard library).

Simulated time always advances in exact steps of :data:`~rrsa_msgs_py.timebase.DT`; pacing only
decides *when* (wall clock) a step may start. With a rate of 1.0, step ``k`` is released at
``t0 + k * DT``; at 0.25 four times slower. A hardware driver in the loop needs this, and it
leaves the CPU the loop does not need to the lab's tools.

:class:`Pacer` is the step driver's schedule (``road_profile`` publishes the road sample of a
step when it is released); :class:`StepTimes` is what the recorder measures: the wall time
at which each step was complete (every per-step topic of the step taken), and from it the
wall time per step and, paced, the steps that came late.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .timebase import DT

#: File name of the recorder's per-step completion times, next to its stats file.
STEP_TIMES_FILE = 'step_times.npy'


class PacingError(ValueError):
    """A pace that is not a positive, finite factor of real time."""


def check_rate(rate: float) -> float:
    """``rate`` as a float; 0 means not paced; anything else must be positive and finite."""
    rate = float(rate)
    if rate != 0.0 and not (math.isfinite(rate) and rate > 0.0):
        msg = f'rate must be a positive factor of real time (1.0: real time) or 0 (as fast as possible), got {rate}'
        raise PacingError(msg)
    return rate


@dataclass
class Pacer:
    """Release times of the steps: step ``k`` at ``t0 + k * period_s / rate`` (s, any monotonic clock)."""

    rate: float
    period_s: float = DT
    t0: float = 0.0

    def __post_init__(self) -> None:
        if check_rate(self.rate) == 0.0:
            msg = 'a Pacer needs a rate > 0 (rate 0 is not paced)'
            raise PacingError(msg)

    @property
    def step_s(self) -> float:
        """Wall-clock seconds per step."""
        return self.period_s / self.rate

    def start(self, now: float) -> None:
        """Step 0 is released at ``now``."""
        self.t0 = now

    def release(self, k: int) -> float:
        """Wall-clock time step ``k`` is released."""
        return self.t0 + k * self.step_s

    def released(self, now: float) -> int:
        """How many steps are released at ``now`` (steps 0 .. result-1)."""
        return max(0, math.floor((now - self.t0) / self.step_s + 1e-9) + 1)


@dataclass(frozen=True)
class StepTiming:
    """Wall-clock timing of a run's steps (as the recorder saw them complete).

    ``wall_per_step_*_us``: time between the completion of step k-1 and step k (p50, p99, max, us);
    paced runs (``rate`` > 0) also: steps complete after their deadline (the release of the next step,
    ``late_steps``) and late by more than one further step period (``late_over_period``), their fractions
    of the steps timed, and the largest lateness (us). ``steps`` counts the steps timed.
    """

    steps: int
    rate: float
    wall_per_step_p50_us: float
    wall_per_step_p99_us: float
    wall_per_step_max_us: float
    late_steps: int
    late_fraction: float
    late_over_period: int
    late_over_period_fraction: float
    lateness_max_us: float

    def as_dict(self) -> dict[str, float | int]:
        return dict(self.__dict__)


class StepTimes:
    """Completion times of the steps of one run, ``n_steps`` long (a step not complete: NaN)."""

    def __init__(self, n_steps: int, rate: float = 0.0, period_s: float = DT) -> None:
        self.rate = check_rate(rate)
        self.period_s = period_s
        self.done = np.full(n_steps, np.nan)
        #: Wall time step 0 was released (the first road sample seen), None before.
        self.t0: float | None = None

    def release_seen(self, now: float) -> None:
        """Step 0 is out (the first message of the run): the paced schedule starts here."""
        if self.t0 is None:
            self.t0 = now

    def complete(self, k: int, now: float) -> None:
        self.done[k] = now

    def save(self, path: Path) -> None:
        """The completion times as ``.npy`` (float64, s after step 0's release, NaN where not complete)."""
        t0 = self.t0 if self.t0 is not None else 0.0
        with path.open('wb') as fh:
            np.save(fh, self.done - t0)

    def steps_done(self) -> int:
        """Steps complete so far."""
        return int(np.count_nonzero(np.isfinite(self.done)))

    def timing(self) -> StepTiming:
        """The figures of :class:`StepTiming` over the steps complete so far."""
        t = self.done
        ok = np.flatnonzero(np.isfinite(t))
        steps = int(ok.size)
        dt = np.diff(t[ok]) if steps > 1 else np.zeros(0)
        dt = dt[np.diff(ok) == 1] if steps > 1 else dt  # consecutive steps only
        p50, p99, mx = (float(np.percentile(dt, q)) * 1e6 for q in (50, 99, 100)) if dt.size else (0.0, 0.0, 0.0)
        late = over = 0
        lateness_max = 0.0
        if self.rate > 0.0 and steps and self.t0 is not None:
            step_s = self.period_s / self.rate
            # Deadline of step k: the release of step k+1.
            lateness = t[ok] - (self.t0 + (ok + 1) * step_s)
            late = int(np.count_nonzero(lateness > 0.0))
            over = int(np.count_nonzero(lateness > step_s))
            lateness_max = max(0.0, float(lateness.max()) * 1e6)
        return StepTiming(
            steps=steps,
            rate=self.rate,
            wall_per_step_p50_us=round(p50, 1),
            wall_per_step_p99_us=round(p99, 1),
            wall_per_step_max_us=round(mx, 1),
            late_steps=late,
            late_fraction=late / steps if steps else 0.0,
            late_over_period=over,
            late_over_period_fraction=over / steps if steps else 0.0,
            lateness_max_us=round(lateness_max, 1),
        )
