"""The metrics JSON of a run, computed from recorded signals (engine arrays or a bag).

Keys (fixed; ``None`` where a metric does not apply to the mode):

=============================  =====  ======================================================
key                            unit   meaning
=============================  =====  ======================================================
comfort_rms                    m/s^2  RMS of the ISO 2631-filtered sprung acceleration
comfort_class                  -      ISO 2631 comfort class of comfort_rms
sprung_acc_rms                 m/s^2  RMS of the unfiltered sprung acceleration
unsprung_acc_rms               m/s^2  RMS of the unsprung acceleration
road_holding                   -      rms(Ft - Fz0) / Fz0
mean_power_mech                W      mean mechanical power absorbed by the damper
mean_power_elec                W      mean electric power drawn from the battery (negative: regenerated)
conversion_efficiency          -      from the energies (SPEC section 3)
rrsa_current_rms               A      RMS RRSA (MPPM) current
kollmorgen_current_rms         A      RMS Kollmorgen current (HIL)
kollmorgen_saturation_fraction -      fraction of steps at the current limit (HIL)
load_cell_peak                 N      max |load-cell force| (HIL)
tracking_error_rms             rad    rms(theta_out - theta_ref) (HIL)
tracking_delay_ms              ms     J1: lag maximising the correlation of out and ref (HIL)
tracking_error_nrms            %      J2: 100 std(out - ref) / std(ref) (HIL)
tracking_error_peak            %      J3: 100 max|out - ref| / max|ref| (HIL)
diverged                       -      the run left the physical range or went non-finite
=============================  =====  ======================================================
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from rrsa_bench_sim import indicators as ind

METRIC_KEYS = (
    'comfort_rms',
    'comfort_class',
    'sprung_acc_rms',
    'unsprung_acc_rms',
    'road_holding',
    'mean_power_mech',
    'mean_power_elec',
    'conversion_efficiency',
    'rrsa_current_rms',
    'kollmorgen_current_rms',
    'kollmorgen_saturation_fraction',
    'load_cell_peak',
    'tracking_error_rms',
    'tracking_delay_ms',
    'tracking_error_nrms',
    'tracking_error_peak',
    'diverged',
)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def compute_metrics(
    sig: Mapping[str, np.ndarray], mode: str, fs: float, static_load: float, current_limit: float | None, diverged: bool
) -> dict[str, Any]:
    """Metrics of one run from its 1-D signals (see :mod:`rrsa_hil.sim.engine` for the names)."""
    out: dict[str, Any] = dict.fromkeys(METRIC_KEYS)
    out['diverged'] = bool(diverged)
    n = len(sig['acc_s'])
    # A bag may lack the power topics (power_monitor killed or not started): those metrics stay None.
    power = 'p_mech' in sig and 'p_elec' in sig
    if n < 2 or not all(np.all(np.isfinite(sig[k])) for k in ('acc_s', 'acc_u', 'tyre_force', 'p_mech') if k in sig):
        out['diverged'] = True
        return out
    c = ind.comfort_rms(sig['acc_s'], fs)
    out['comfort_rms'] = c
    out['comfort_class'] = ind.comfort_class(c)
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
        tr = ind.tracking_errors(sig['theta_ref'], sig['theta_out'], fs)
        out['tracking_error_rms'] = _num(tr.rms)
        out['tracking_delay_ms'] = _num(tr.delay_ms)
        out['tracking_error_nrms'] = _num(tr.nrms)
        out['tracking_error_peak'] = _num(tr.peak)
    return out
