"""Spectral predictor: the RMS metrics from the road PSD and the linearised loop, no time simulation.

The ISO road velocity is white with one-sided PSD ``Gw`` ((m/s)^2/Hz) up to Nyquist, exactly
as the road profile synthesises it. For each output y of the composed discrete loop
(:mod:`rrsa_hil.sim.linear`, tyre in contact, no saturation)::

    var(y)      = integral_0^{fs/2} |H_y(f)|^2 Gw df
    E[F_d v]    = -integral_0^{fs/2} Re(H_F(f) conj(H_v(f))) Gw df

Comfort uses the same discrete weighting as the time-domain metric (``comfort_weighting``). RMS values equal
the stationary expectation of the time simulation (which starts from rest: its first
second or so is a transient, negligible over 30 s).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rrsa_bench_sim.bench import BenchParams
from rrsa_bench_sim.indicators import comfort_class, comfort_response
from rrsa_hil.config.run import RunConfig
from rrsa_hil.errors import HilError
from rrsa_hil.sim.linear import build_loop
from rrsa_hil.sim.metrics import METRIC_KEYS
from rrsa_qcm.road import iso_velocity_psd

#: Points of the log-spaced frequency grid (1 mHz to Nyquist): 0.036 % apart, far finer than the
#: narrowest mode (the uncompensated wheel hop at c = 0, 1.4 % damping: 2.8 % wide). 6000 points
#: give the same RMS values to 1e-6.
GRID_POINTS = 40000


def _frequency_grid(fs: float, points: int = GRID_POINTS) -> np.ndarray:
    return np.logspace(-3, math.log10(fs / 2.0), points)


def predict(cfg: RunConfig, design_bench: BenchParams | None = None, points: int = GRID_POINTS) -> dict[str, Any]:
    """Predicted metrics (same keys as the time simulation; tracking delay/peak are null).

    ``design_bench``: the bench the compensator is designed from (default: the nominal one);
    ``points``: size of the frequency grid (a sweep may trade accuracy for speed).
    """
    if cfg.road.kind != 'iso':
        msg = f'the spectral predictor needs an ISO road, scenario has road_profile.kind={cfg.road.kind!r}'
        raise HilError(msg)
    gw = iso_velocity_psd(cfg.road.iso_class, cfg.road.speed_kmh)
    loop = build_loop(cfg, cfg.mode, design_bench)
    f = _frequency_grid(cfg.fs, points)
    names = ['acc_s', 'acc_u', 'tyre_dyn', 'force', 'v_rel']
    hil = cfg.mode == 'hil'
    if hil:
        names += ['koll_current', 'theta_ref', 'theta_out', 'rrsa_force', 'omega_out', 'rrsa_current']
    h = loop.freqresp(f, names)
    # The discrete weighting the time-domain metric applies (the study's filter or ISO's Wk).
    hiso = comfort_response(f, cfg.fs, cfg.comfort_weighting)

    def rms(hy: np.ndarray) -> float:
        return float(math.sqrt(np.trapezoid(np.abs(hy) ** 2 * gw, f)))

    out: dict[str, Any] = dict.fromkeys(METRIC_KEYS)
    out['comfort_rms'] = rms(h['acc_s'] * hiso)
    out['comfort_class'] = comfort_class(out['comfort_rms'])
    # Crest factor, MTVV and VDV are properties of a record, not of a PSD: null here.
    out['comfort_weighting'] = cfg.comfort_weighting
    out['sprung_acc_rms'] = rms(h['acc_s'])
    out['unsprung_acc_rms'] = rms(h['acc_u'])
    out['road_holding'] = rms(h['tyre_dyn']) / cfg.quarter_car.static_load
    if hil:
        ratio = cfg.bench.tau_bench / cfg.quarter_car.tau_qc
        f_eq, v_eq = -h['rrsa_force'] * ratio, h['omega_out'] * cfg.quarter_car.tau_qc
        out['rrsa_current_rms'] = rms(h['rrsa_current'])
        out['kollmorgen_current_rms'] = rms(h['koll_current'])
        out['tracking_error_rms'] = rms(h['theta_out'] - h['theta_ref'])
        out['tracking_error_nrms'] = 100.0 * out['tracking_error_rms'] / rms(h['theta_ref'])
    else:
        f_eq, v_eq = h['force'], h['v_rel']
        out['rrsa_current_rms'] = rms(h['force']) * cfg.rrsa.tau_qc / (cfg.rrsa.tau_gb * cfg.rrsa.kt)
    p_mech = -float(np.trapezoid(np.real(f_eq * np.conj(v_eq)) * gw, f))
    out['mean_power_mech'] = p_mech
    if cfg.rrsa.model == 'ideal':
        out['mean_power_elec'] = -p_mech
        out['conversion_efficiency'] = 1.0 if p_mech != 0.0 else None
    out['diverged'] = not bool(np.all(np.abs(loop.poles()) < 1.0))
    return out
