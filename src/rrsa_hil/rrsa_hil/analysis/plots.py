"""The lab's summary plots of a recorded run (PNG, matplotlib Agg, no rclpy).

:func:`make_plots` draws them from an :class:`rrsa_hil.analysis.run.Analysis` (``rrsa analyze
--out``, and :func:`rrsa_hil.analysis.report.summary_plots`, what the run script leaves beside the
bag). Figures come from the one factory, :mod:`rrsa_hil.analysis.figures`.

Plots (HIL only where marked): ``tracking.png`` (theta_ref vs theta_out and their error,
HIL), ``load_cell.png`` (with the +-full-scale lines, HIL), ``kollmorgen_current.png`` (with
the +-limit lines, HIL), ``accelerations.png`` (sprung, unsprung), ``comfort.png`` (ISO 2631
weighted sprung acceleration), ``power.png`` (mechanical / electric power and loss, energies),
``four_quadrant.png`` (damper force vs relative speed, regenerative / active quadrants) and
``suspension.png`` (road, sprung and unsprung displacement).

Line plots of long records are decimated to a min/max envelope of at most
:data:`MAX_LINE_POINTS` points per line (peaks kept); the four-quadrant map is a
scatter of a random subset of at most :data:`MAX_SCATTER_POINTS` samples (fixed seed); the
quadrant fractions count every sample.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rrsa_bench_sim.indicators import COMFORT_CLASSES, WEIGHTINGS, comfort_weighted, four_quadrant, mean_power
from rrsa_bench_sim.iso2631 import running_rms
from rrsa_hil.analysis.figures import figure, save
from rrsa_hil.output import fmt
from rrsa_msgs_py import contract as C

if TYPE_CHECKING:
    from rrsa_hil.analysis.run import Analysis

#: Most points drawn per line, and in the four-quadrant scatter (a random subset).
MAX_LINE_POINTS = 20_000
MAX_SCATTER_POINTS = 20_000
DPI = 110
FIGSIZE = (10.0, 4.8)
FIGSIZE_2 = (10.0, 6.8)

C_REF, C_OUT, C_LIM, C_AUX = 'tab:blue', 'tab:orange', 'tab:red', 'tab:gray'


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_LINE_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) decimated to at most ~``max_points``: the min and the max of each bucket, in time order."""
    n = len(y)
    if n <= max_points:
        return t, y
    b = math.ceil(n / (max_points // 2))
    m = n // b
    rows = y[: m * b].reshape(m, b)
    base = np.arange(m) * b
    idx = np.sort(np.stack([base + np.argmin(rows, axis=1), base + np.argmax(rows, axis=1)], axis=1), axis=1)
    idx = np.concatenate([idx.ravel(), np.arange(m * b, n)])
    return t[idx], y[idx]


def _figure(rows: int = 1, sharex: bool = True) -> tuple[Any, Any]:
    """A figure of ``rows`` stacked axes (a 1-D array), gridded."""
    fig, axes = figure(rows, 1, FIGSIZE if rows == 1 else FIGSIZE_2, dpi=DPI, grid=0.35, sharex=sharex)
    return fig, axes[:, 0]


def _line(ax: Any, t: np.ndarray, y: np.ndarray, **kw: Any) -> None:
    td, yd = envelope(t, y)
    ax.plot(td, yd, **kw)


def _title(a: Analysis, what: str) -> str:
    run = a.bag.parent.name if a.bag.name == 'bag' else a.bag.name
    tail = '' if a.complete is not False else f' [INCOMPLETE: {a.t_reached:.6g} s of {a.duration:.6g} s]'
    return f'{what}\n{run} ({a.mode}, {a.t_reached:.6g} s){tail}'


def _damping_marks(a: Analysis, axes: Any) -> None:
    """Dotted vertical lines where the bench damping changed."""
    for k, value, prev in a.run.damping_events:
        if k > 0 and value != prev:
            for ax in axes:
                ax.axvline(k / a.fs, color='tab:purple', ls=':', lw=1.2)
            axes[0].annotate(
                f'damping {prev:g} -> {value:g} Ns/m',
                (k / a.fs, 1.0),
                xycoords=('data', 'axes fraction'),
                xytext=(3, -12),
                textcoords='offset points',
                fontsize=8,
                color='tab:purple',
            )


def _fmt(v: Any) -> str:
    """A figure in a title or legend: 3 significant digits."""
    return fmt(v, 3, plain=True)


def _save(fig: Any, path: Path) -> Path:
    return save(fig, path, DPI)


# --------------------------------------------------------------------------- the plots


def plot_tracking(a: Analysis, path: Path) -> Path:
    s, t, m = a.run.signals, a.t, a.metrics
    fig, (ax, axe) = _figure(2)
    _line(ax, t, s['theta_ref'], color=C_REF, lw=1.0, label=r'reference $\theta_{ref}$ (quarter car)')
    _line(ax, t, s['theta_out'], color=C_OUT, lw=1.0, ls='--', label=r'measured $\theta_{out}$ (bench)')
    ax.set_ylabel('RRSA rotation (rad)')
    ax.legend(loc='upper right', fontsize=8)
    _line(axe, t, 1e3 * (s['theta_out'] - s['theta_ref']), color=C_LIM, lw=0.8)
    axe.set_ylabel(r'error $\theta_{out}-\theta_{ref}$ (mrad)')
    axe.set_xlabel('time t (s)')
    _damping_marks(a, [ax, axe])
    rms = m.get('tracking_error_rms')
    ax.set_title(
        _title(
            a,
            f'RRSA tracking, reference vs measured: RMS error '
            f'{_fmt(None if rms is None else 1e3 * rms)} mrad, delay {_fmt(m.get("tracking_delay_ms"))} ms, '
            f'J2 {_fmt(m.get("tracking_error_nrms"))} %, J3 {_fmt(m.get("tracking_error_peak"))} %',
        ),
        fontsize=10,
    )
    return _save(fig, path)


def plot_load_cell(a: Analysis, path: Path) -> Path:
    s, t = a.run.signals, a.t
    fs_n = a.load_cell_full_scale
    fig, (ax,) = _figure(1)
    _line(ax, t, s['load_cell'], color=C_REF, lw=0.9, label='load cell $F_{lc}$')
    for sign in (1, -1):
        ax.axhline(sign * fs_n, color=C_LIM, ls='--', lw=1.2, label=f'full scale ±{fs_n / 1e3:g} kN' if sign > 0 else None)
    top = max(1.15 * fs_n, 1.05 * float(np.nanmax(np.abs(s['load_cell']))))
    ax.set_ylim(-top, top)
    ax.set_ylabel('load-cell force (N)')
    ax.set_xlabel('time t (s)')
    ax.legend(loc='upper right', fontsize=8)
    _damping_marks(a, [ax])
    peak = float(np.max(np.abs(s['load_cell'])))
    ax.set_title(_title(a, f'Load-cell force: peak {peak:.4g} N ({100 * peak / fs_n:.1f} % of full scale)'), fontsize=10)
    return _save(fig, path)


def plot_kollmorgen_current(a: Analysis, path: Path) -> Path:
    s, t, m = a.run.signals, a.t, a.metrics
    lim = a.current_limit
    fig, (ax,) = _figure(1)
    if 'koll_request' in s:
        _line(ax, t, s['koll_request'], color=C_AUX, lw=0.7, alpha=0.8, label='demand (unsaturated)')
    _line(ax, t, s['koll_current'], color=C_REF, lw=0.9, label='commanded (saturated)')
    if lim is not None and math.isfinite(lim):
        for sign in (1, -1):
            ax.axhline(sign * lim, color=C_LIM, ls='--', lw=1.2, label=f'limit ±{lim:g} A' if sign > 0 else None)
        top = max(1.15 * lim, 1.05 * float(np.nanmax(np.abs(s.get('koll_request', s['koll_current'])))))
        ax.set_ylim(-top, top)
    ax.set_ylabel('Kollmorgen current (A)')
    ax.set_xlabel('time t (s)')
    ax.legend(loc='upper right', fontsize=8)
    _damping_marks(a, [ax])
    sat = m.get('kollmorgen_saturation_fraction')
    ax.set_title(
        _title(
            a,
            f'Kollmorgen current: RMS {_fmt(m.get("kollmorgen_current_rms"))} A, at the limit '
            f'{_fmt(None if sat is None else 100 * sat)} % of the time',
        ),
        fontsize=10,
    )
    return _save(fig, path)


def plot_accelerations(a: Analysis, path: Path) -> Path:
    s, t, m = a.run.signals, a.t, a.metrics
    fig, (ax1, ax2) = _figure(2)
    _line(ax1, t, s['acc_s'], color=C_REF, lw=0.8, label=f'sprung, RMS {_fmt(m.get("sprung_acc_rms"))} m/s²')
    ax1.set_ylabel(r'sprung $\ddot z_s$ (m/s²)')
    ax1.legend(loc='upper right', fontsize=8)
    _line(ax2, t, s['acc_u'], color=C_OUT, lw=0.8, label=f'unsprung, RMS {_fmt(m.get("unsprung_acc_rms"))} m/s²')
    ax2.set_ylabel(r'unsprung $\ddot z_u$ (m/s²)')
    ax2.set_xlabel('time t (s)')
    ax2.legend(loc='upper right', fontsize=8)
    ax1.set_title(_title(a, 'Sprung and unsprung mass accelerations'), fontsize=10)
    return _save(fig, path)


def plot_comfort(a: Analysis, path: Path) -> Path:
    """Both weightings of the sprung acceleration, the 1 s running RMS (MTVV is its maximum) and
    ISO 2631's comfort bands, for the weighting the metrics use."""
    s, t, m = a.run.signals, a.t, a.metrics
    used = str(m.get('comfort_weighting') or 'thesis')
    weighted = {w: comfort_weighted(s['acc_s'], a.fs, w) for w in WEIGHTINGS}
    label = {'thesis': "study's filter (thesis)", 'iso2631': 'ISO 2631-1 Wk'}
    rms = m.get('comfort_rms')
    fig, (ax, axr) = _figure(2)
    _line(ax, t, s['acc_s'], color=C_AUX, lw=0.5, alpha=0.4, label='unweighted sprung acceleration')
    for w, color in zip(WEIGHTINGS, (C_REF, C_OUT)):
        _line(ax, t, weighted[w], color=color, lw=0.8, alpha=1.0 if w == used else 0.6, label=f'weighted: {label[w]}')
    ax.set_ylabel('acceleration (m/s²)')
    ax.legend(loc='upper right', fontsize=7)
    for w, color in zip(WEIGHTINGS, (C_REF, C_OUT)):
        _line(axr, t, running_rms(weighted[w], a.fs), color=color, lw=1.0, label=f'1 s running RMS, {label[w]}')
    if rms is not None:
        axr.axhline(rms, color=C_LIM, ls='--', lw=1.0, label=f'a_w {rms:.3g} m/s² ({label.get(used, used)})')
    top = max(float(np.max(running_rms(weighted[used], a.fs))), float(rms or 0.0)) * 1.3
    lo = 0.0
    for (limit, name), shade in zip(COMFORT_CLASSES, (0.0, 0.06, 0.12, 0.18, 0.24)):
        if lo < top:
            axr.axhspan(lo, min(limit, top), color='tab:red', alpha=shade, lw=0)
            axr.text(t[-1] if len(t) else 0.0, min(limit, top), f' {name} ', fontsize=6, va='top', ha='right', color='0.3')
        lo = limit
    axr.set_ylim(0.0, top if top > 0 else 1.0)
    axr.set_ylabel('running RMS (m/s²)')
    axr.set_xlabel('time t (s)')
    axr.legend(loc='upper left', fontsize=7)
    crest, mtvv, vdv = m.get('comfort_crest_factor'), m.get('comfort_mtvv'), m.get('comfort_vdv')
    ax.set_title(
        _title(
            a,
            f'Comfort ({label.get(used, used)}): a_w {_fmt(rms)} m/s², {m.get("comfort_class") or "-"}; '
            f'crest {_fmt(crest)}, MTVV {_fmt(mtvv)} m/s², VDV {_fmt(vdv)} m/s^1.75',
        ),
        fontsize=9,
    )
    return _save(fig, path)


def plot_power(a: Analysis, path: Path) -> Path:
    s, t, m = a.run.signals, a.t, a.metrics
    fig, (ax, axe) = _figure(2)
    rows = (
        ('p_mech', 'e_mech', 'mechanical (absorbed, + regenerable)', C_REF),
        ('p_elec', 'e_elec', 'electric (from battery, − regenerated)', C_OUT),
        ('p_loss', 'e_loss', 'machine loss', C_LIM),
    )
    for p, e, label, color in rows:
        if p not in s:
            continue
        _line(ax, t, s[p], color=color, lw=0.8, label=f'{label}, mean {mean_power(s[p], a.fs):.3g} W')
        if e in s:
            _line(axe, t, s[e], color=color, lw=1.2, label=f'{label}: {s[e][-1]:.4g} J')
    ax.set_ylabel('power (W)')
    ax.legend(loc='upper right', fontsize=8)
    axe.set_ylabel('energy since t = 0 (J)')
    axe.set_xlabel('time t (s)')
    axe.legend(loc='upper left', fontsize=8)
    eff = m.get('conversion_efficiency')
    ax.set_title(
        _title(
            a,
            f'RRSA power: mean mechanical {_fmt(m.get("mean_power_mech"))} W, electric '
            f'{_fmt(m.get("mean_power_elec"))} W, conversion efficiency {_fmt(eff)}',
        ),
        fontsize=10,
    )
    return _save(fig, path)


def plot_four_quadrant(a: Analysis, path: Path) -> Path:
    v, f = a.damper()
    q = four_quadrant(v, f)
    vmax = 1.08 * max(float(np.max(np.abs(v))), 1e-6)
    fmax = 1.08 * max(float(np.max(np.abs(f))), 1e-3)
    fig, (ax,) = _figure(1)
    for (x0, x1), (y0, y1), regen in (
        ((0, vmax), (0, fmax), True),
        ((-vmax, 0), (0, fmax), False),
        ((-vmax, 0), (-fmax, 0), True),
        ((0, vmax), (-fmax, 0), False),
    ):
        ax.fill_between([x0, x1], y0, y1, color='tab:green' if regen else 'tab:red', alpha=0.07, lw=0)
    idx = np.arange(len(v))
    if len(idx) > MAX_SCATTER_POINTS:
        idx = np.sort(np.random.default_rng(0).choice(len(v), MAX_SCATTER_POINTS, replace=False))
    ax.scatter(
        v[idx], f[idx], s=3, alpha=0.35, color=C_REF, lw=0, rasterized=True, label=f'samples ({len(idx)} of {len(v)} shown)'
    )
    c = None
    if a.mode == 'hil':
        c = a.param(C.NODE_BENCH_PLANT, 'damping')
        label = f'imposed damping c = {c:g} Ns/m (start)' if c is not None else ''
    elif a.param(C.NODE_RRSA_CONTROLLER, 'strategy') == 'passive':
        c = a.param(C.NODE_RRSA_CONTROLLER, 'c')
        label = f'passive c = {c:g} Ns/m' if c is not None else ''
    if c:
        vv = np.array([-vmax, vmax])
        ax.plot(vv, c * vv, color='k', lw=0.8, ls='--', label=label)
    ax.legend(loc='lower center', fontsize=8, markerscale=3)
    ax.axhline(0.0, color='k', lw=0.6)
    ax.axvline(0.0, color='k', lw=0.6)
    ax.set_xlim(-vmax, vmax)
    ax.set_ylim(-fmax, fmax)
    box = {'boxstyle': 'round', 'fc': 'white', 'alpha': 0.8, 'lw': 0.5}
    for (x, y, ha, va), name, frac in (
        ((0.98, 0.97, 'right', 'top'), 'I regenerative', q.q1),
        ((0.02, 0.97, 'left', 'top'), 'II active', q.q2),
        ((0.02, 0.03, 'left', 'bottom'), 'III regenerative', q.q3),
        ((0.98, 0.03, 'right', 'bottom'), 'IV active', q.q4),
    ):
        ax.text(
            x,
            y,
            f'{name}\n{100 * frac:.1f} % of samples',
            transform=ax.transAxes,
            ha=ha,
            va=va,
            fontsize=9,
            bbox=box,
            color='darkgreen' if 'regen' in name else 'darkred',
        )
    if a.mode == 'hil':
        ax.set_xlabel(r'relative speed $v_{rel} = \omega_{out}\,\tau_{qc}$ (m/s)')
        ax.set_ylabel(r'RRSA damper force $F_{damp} = T/\tau_{qc}$ (N)')
        what = 'RRSA on the bench seen from the suspension'
    else:
        ax.set_xlabel(r'relative speed $v_{rel} = \dot z_s - \dot z_u$ (m/s)')
        ax.set_ylabel(r'damper force $F_{damp}$ (N, resisting; $-F$ on the sprung mass)')
        what = 'RRSA damper'
    ax.set_title(
        _title(
            a,
            f'Four-quadrant map, {what}\nregenerative {100 * q.regenerative:.1f} % of the time, '
            f'active {100 * q.active:.1f} % (regenerative: F_damp·v_rel > 0, power absorbed)',
        ),
        fontsize=10,
    )
    return _save(fig, path)


def plot_suspension(a: Analysis, path: Path) -> Path:
    s, t = a.run.signals, a.t
    fig, (ax, axd) = _figure(2)
    for name, label, color in (('zr', 'road $z_r$', C_AUX), ('zu', 'unsprung $z_u$', C_OUT), ('zs', 'sprung $z_s$', C_REF)):
        if name in s:
            _line(ax, t, 1e3 * s[name], color=color, lw=0.8, label=label)
    ax.set_ylabel('displacement from equilibrium (mm)')
    ax.legend(loc='upper right', fontsize=8)
    _line(axd, t, 1e3 * (s['zs'] - s['zu']), color=C_REF, lw=0.8)
    axd.set_ylabel('suspension deflection $z_s - z_u$ (mm)')
    axd.set_xlabel('time t (s)')
    ax.set_title(_title(a, 'Road, sprung and unsprung displacements'), fontsize=10)
    return _save(fig, path)


#: name -> (plot function, signals it needs).
PLOTS: dict[str, tuple[Callable[[Any, Path], Path], tuple[str, ...]]] = {
    'tracking': (plot_tracking, ('theta_ref', 'theta_out')),
    'load_cell': (plot_load_cell, ('load_cell',)),
    'kollmorgen_current': (plot_kollmorgen_current, ('koll_current',)),
    'accelerations': (plot_accelerations, ('acc_s', 'acc_u')),
    'comfort': (plot_comfort, ('acc_s',)),
    'power': (plot_power, ('p_mech',)),
    'four_quadrant': (plot_four_quadrant, ()),
    'suspension': (plot_suspension, ('zs', 'zu')),
}


def expected_plots(mode: str) -> list[str]:
    """File names of the plots of a run in ``mode``."""
    hil_only = ('tracking', 'load_cell', 'kollmorgen_current')
    return [f'{n}.png' for n in PLOTS if mode == 'hil' or n not in hil_only]


def make_plots(a: Analysis, out_dir: Path) -> list[Path]:
    """Every plot that applies to the run (its signals are in the bag), into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    sig = a.run.signals
    four_q = ('rrsa_torque', 'omega_out') if a.mode == 'hil' else ('force', 'vs', 'vu')
    paths = []
    for name, (fn, needs) in PLOTS.items():
        if name == 'four_quadrant':
            needs = four_q
        if all(n in sig for n in needs) and f'{name}.png' in expected_plots(a.mode):
            paths.append(fn(a, out_dir / f'{name}.png'))
    return paths
