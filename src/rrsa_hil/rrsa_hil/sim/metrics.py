"""The metrics JSON of a run, computed from recorded signals (engine arrays or a bag).

The keys are fixed, in the order of :data:`METRICS`, the one table of what each metric is: its
unit, its axis label, the modes it applies to (``None`` in the others) and what it means.
:data:`METRIC_KEYS`, :data:`METRIC_UNITS`, :data:`METRIC_LABELS` and :data:`HIL_ONLY` derive from it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from rrsa_bench_sim import indicators as ind
from rrsa_bench_sim import iso2631

BOTH_MODES = ('hil', 'vehicle')


@dataclass(frozen=True)
class MetricSpec:
    """One metric of the metrics JSON.

    ``unit``: SI unit ('-' dimensionless); ``label``: axis label with the unit; ``modes``: where
    the metric applies (``None`` elsewhere); ``numeric``: a number (else a class name or a flag).
    """

    key: str
    unit: str
    label: str
    meaning: str
    modes: tuple[str, ...] = BOTH_MODES
    numeric: bool = True


METRICS: tuple[MetricSpec, ...] = (
    MetricSpec('comfort_rms', 'm/s^2', 'comfort RMS (ISO 2631), m/s²', 'RMS a_w of the comfort-weighted sprung acceleration'),
    MetricSpec('comfort_class', '-', 'comfort class (ISO 2631)', 'ISO 2631 comfort class of comfort_rms', numeric=False),
    MetricSpec(
        'comfort_weighting',
        '-',
        'comfort weighting',
        "weighting of every comfort_* metric: 'thesis' (the study's filter) or 'iso2631' (the standard's Wk)",
        numeric=False,
    ),
    MetricSpec('comfort_crest_factor', '-', 'crest factor (ISO 2631-1), -', 'peak / RMS of the weighted acceleration'),
    MetricSpec('comfort_mtvv', 'm/s^2', 'MTVV (ISO 2631-1), m/s²', 'maximum transient vibration value: largest 1 s running RMS'),
    MetricSpec('comfort_vdv', 'm/s^1.75', 'VDV (ISO 2631-1), m/s^1.75', 'vibration dose value (integral a_w^4 dt)^(1/4)'),
    MetricSpec('comfort_mtvv_ratio', '-', 'MTVV / a_w, -', 'the standard asks for MTVV besides the RMS above 1.5'),
    MetricSpec('comfort_vdv_ratio', '-', 'VDV / (a_w T^1/4), -', 'the standard asks for VDV besides the RMS above 1.75'),
    MetricSpec(
        'comfort_rms_sufficient',
        '-',
        'RMS sufficient (ISO 2631-1)',
        'false when the standard asks for MTVV and VDV: crest factor > 9, MTVV/a_w > 1.5 or VDV/(a_w T^1/4) > 1.75',
        numeric=False,
    ),
    MetricSpec('sprung_acc_rms', 'm/s^2', 'sprung acceleration RMS, m/s²', 'RMS of the unfiltered sprung acceleration'),
    MetricSpec('unsprung_acc_rms', 'm/s^2', 'unsprung acceleration RMS, m/s²', 'RMS of the unsprung acceleration'),
    MetricSpec('road_holding', '-', 'road holding η_rh = rms(Ft−Fz0)/Fz0, -', 'rms(Ft - Fz0) / Fz0'),
    MetricSpec('mean_power_mech', 'W', 'mean mechanical power, W', 'mean mechanical power absorbed by the damper'),
    MetricSpec(
        'mean_power_elec',
        'W',
        'mean electric power (− = regenerated), W',
        'mean electric power drawn from the battery (negative: regenerated)',
    ),
    MetricSpec('conversion_efficiency', '-', 'conversion efficiency, -', 'from the energies (docs/modelling.md)'),
    MetricSpec('rrsa_current_rms', 'A', 'RRSA current RMS, A', 'RMS RRSA (MPPM) current'),
    MetricSpec('kollmorgen_current_rms', 'A', 'Kollmorgen current RMS, A', 'RMS Kollmorgen current', ('hil',)),
    MetricSpec(
        'kollmorgen_saturation_fraction',
        '-',
        'Kollmorgen saturation fraction, -',
        'fraction of steps at the current limit',
        ('hil',),
    ),
    MetricSpec('load_cell_peak', 'N', 'load-cell peak, N', 'max |load-cell force|', ('hil',)),
    MetricSpec('tracking_error_rms', 'rad', 'tracking error RMS, rad', 'rms(theta_out - theta_ref)', ('hil',)),
    MetricSpec('tracking_delay_ms', 'ms', 'tracking delay J1, ms', 'J1: lag maximising the correlation of out and ref', ('hil',)),
    MetricSpec('tracking_error_nrms', '%', 'tracking error J2 (NRMS), %', 'J2: 100 std(out - ref) / std(ref)', ('hil',)),
    MetricSpec('tracking_error_peak', '%', 'tracking error J3 (peak), %', 'J3: 100 max|out - ref| / max|ref|', ('hil',)),
    MetricSpec('diverged', '-', 'diverged', 'the run left the physical range or went non-finite', numeric=False),
    MetricSpec(
        'complete',
        '-',
        'complete',
        'the run did every step of its duration: no trip, no divergence, no step missing (null: duration unknown)',
        numeric=False,
    ),
    MetricSpec('steps', '-', 'steps, -', 'steps run (engine) or recorded on every per-step topic (bag)'),
    MetricSpec('duration_reached', 's', 'duration reached, s', 'simulated time of the last step: (steps - 1) / 4000'),
    MetricSpec(
        'trip',
        '-',
        'interlock trip',
        'the bench interlock trip that stopped the run, {cause, step, time (s)}, or null',
        numeric=False,
    ),
)

#: The keys of the metrics JSON, in order.
METRIC_KEYS: tuple[str, ...] = tuple(m.key for m in METRICS)
#: Unit of each metric ('-' dimensionless).
METRIC_UNITS: dict[str, str] = {m.key: m.unit for m in METRICS}
#: Axis label (with unit) of each metric.
METRIC_LABELS: dict[str, str] = {m.key: m.label for m in METRICS}
#: The metrics that apply in HIL mode only (``None`` in vehicle mode).
HIL_ONLY: tuple[str, ...] = tuple(m.key for m in METRICS if m.modes == ('hil',))
#: The keys that say how the run went (not what it measured): complete, steps, duration_reached, trip.
STATUS_KEYS: tuple[str, ...] = ('complete', 'steps', 'duration_reached', 'trip')
#: Shortest stretch of run, s, whose comfort is rated (comfort_class, comfort_rms_sufficient); a
#: shorter one keeps its measured numbers but no rating (ISO 2631-1's MTVV alone takes a 1 s window).
MIN_RATED_DURATION = 1.0


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def compute_metrics(
    sig: Mapping[str, np.ndarray],
    mode: str,
    fs: float,
    static_load: float,
    current_limit: float | None,
    diverged: bool,
    weighting: str = 'thesis',
    expected_steps: int | None = None,
    trip: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Metrics of one run from its 1-D signals (see :mod:`rrsa_hil.sim.engine` for the names).

    ``weighting``: comfort weighting, one of :data:`rrsa_bench_sim.indicators.WEIGHTINGS`;
    ``expected_steps``: the steps of the run's whole duration (None: unknown, ``complete`` null);
    ``trip``: the interlock trip that stopped the run ({cause, step, time s}) or None.
    """
    out: dict[str, Any] = dict.fromkeys(METRIC_KEYS)
    n = len(sig['acc_s']) if 'acc_s' in sig else 0  # a bag of a run stopped before its first step has none
    # A bag may lack the power topics (power_monitor killed or not started): those metrics stay None.
    power = 'p_mech' in sig and 'p_elec' in sig
    finite = all(np.all(np.isfinite(sig[k])) for k in ('acc_s', 'acc_u', 'tyre_force', 'p_mech') if k in sig)
    out.update(run_status(n, fs, diverged or not finite, expected_steps, trip))
    out['comfort_weighting'] = ind.check_weighting(weighting)
    # Fewer than two steps is too short to measure, not a divergence.
    if n < 2 or not finite:
        return out
    aw = ind.comfort_weighted(sig['acc_s'], fs, weighting)
    vib = iso2631.vibration_measures(aw, fs)
    out['comfort_rms'] = vib.a_w
    out['comfort_class'] = ind.comfort_class(vib.a_w)
    out['comfort_crest_factor'] = _num(vib.crest_factor)
    out['comfort_mtvv'] = vib.mtvv
    out['comfort_vdv'] = vib.vdv
    out['comfort_mtvv_ratio'] = _num(vib.mtvv_ratio)
    out['comfort_vdv_ratio'] = _num(vib.vdv_ratio)
    out['comfort_rms_sufficient'] = vib.rms_sufficient
    if out['duration_reached'] < MIN_RATED_DURATION:
        # A fragment is measured, not rated: its class would pass for the run's comfort.
        out['comfort_class'] = out['comfort_rms_sufficient'] = None
    out['sprung_acc_rms'] = _rms(sig['acc_s'])
    out['unsprung_acc_rms'] = _rms(sig['acc_u'])
    out['road_holding'] = ind.road_holding(sig['tyre_force'], static_load)
    if power:
        e_mech = ind.trapezoid_energy(sig['p_mech'], fs)
        e_elec = ind.trapezoid_energy(sig['p_elec'], fs)
        out['mean_power_mech'] = ind.mean_power(sig['p_mech'], fs)
        out['mean_power_elec'] = ind.mean_power(sig['p_elec'], fs)
        out['conversion_efficiency'] = ind.conversion_efficiency(e_mech, e_elec)
    out['rrsa_current_rms'] = _rms(sig['rrsa_current'])
    if mode == 'hil':
        stats = ind.current_stats(sig['koll_current'], float(current_limit or math.inf))
        out['kollmorgen_current_rms'] = stats.rms
        out['kollmorgen_saturation_fraction'] = stats.saturation_fraction
        out['load_cell_peak'] = float(np.max(np.abs(sig['load_cell'])))
        if n < 3:  # the delay's parabola needs a sample either side of the peak: a run tripped at step 1
            return out
        tr = ind.tracking_errors(sig['theta_ref'], sig['theta_out'], fs)
        out['tracking_error_rms'] = _num(tr.rms)
        out['tracking_delay_ms'] = _num(tr.delay_ms)
        out['tracking_error_nrms'] = _num(tr.nrms)
        out['tracking_error_peak'] = _num(tr.peak)
    return out


def trip_json(cause: str, step: int, time: float) -> dict[str, Any]:
    """The ``trip`` of the metrics JSON: interlock ``cause``, ``step`` and simulated ``time`` (s)."""
    return {'cause': str(cause), 'step': int(step), 'time': float(time)}


def run_status(
    steps: int, fs: float, diverged: bool, expected_steps: int | None, trip: Mapping[str, Any] | None
) -> dict[str, Any]:
    """The keys of the metrics JSON that say how a run went: ``diverged``, ``complete`` (every step
    of ``expected_steps`` done with no trip and no divergence; None when ``expected_steps`` is
    unknown), ``steps``, ``duration_reached`` (s, time of the last step) and ``trip``."""
    complete = None if expected_steps is None else bool(steps >= expected_steps and trip is None and not diverged)
    return {
        'diverged': bool(diverged),
        'complete': complete,
        'steps': int(steps),
        'duration_reached': max(int(steps) - 1, 0) / fs,
        'trip': None if trip is None else trip_json(trip['cause'], trip['step'], trip['time']),
    }


def trip_text(trip: Mapping[str, Any]) -> str:
    """A ``trip`` of the metrics JSON in words (a CSV cell, a report line): ``saturation at step 43720 (t = 10.93 s)``."""
    return f'{trip.get("cause") or "trip"} at step {trip.get("step")} (t = {float(trip.get("time", math.nan)):.6g} s)'
