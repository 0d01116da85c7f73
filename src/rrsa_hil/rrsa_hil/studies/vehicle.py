"""Vehicle-mode studies (Stelvio, no bench): sky-hook grid, spring-negation sweep, strategy comparison.

Each study is a compute function returning a frozen result (``skyhook`` -> :class:`SkyhookResult`, ...)
and ``render_NAME(result, out)`` writing its CSV, PNG and Markdown files.

The grids are batched: one :func:`rrsa_hil.sim.engine.run_vehicle` call per RRSA model steps every
configuration of the grid as one array (the two models run in parallel processes when
``jobs > 1``). The loss-map RRSA is ``power_monitor.model = loss_map`` with the realistic
mechanical values of :meth:`rrsa_bench_sim.rrsa_electric.RrsaParams.refined` (rotor inertia,
viscous drag and Coulomb friction at the machine shaft).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rrsa_bench_sim.rrsa_electric import RrsaParams
from rrsa_hil.analysis.figures import figure, save
from rrsa_hil.config import scenario
from rrsa_hil.output import fmt, pct
from rrsa_hil.sim import engine
from rrsa_hil.sim.metrics import METRIC_LABELS, METRICS
from rrsa_hil.studies.common import (
    DEFAULT_DURATION,
    Log,
    RunTask,
    md_table,
    pmap,
    rel,
    run_task,
    write_csv,
    write_md,
)

VEHICLE_SCENARIO = 'vehicle_iso_b_70'
BUMP_SCENARIO = 'bump_30mm_50'
#: docs/modelling.md sky-hook grid, Ns/m.
SKYHOOK_C = (100.0, 200.0, 500.0, 1000.0, 1200.0, 1500.0, 2000.0, 2500.0, 3000.0)
SKYHOOK_CS = (1000.0, 2000.0, 3000.0, 5000.0, 10000.0, 20000.0, 30000.0, 40000.0, 50000.0)
TRADE_OFF = (1200.0, 10000.0)
#: docs/modelling.md spring-negation sweep, Ns/m.
SPRING_NEGATION_C = (0.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 1200.0, 1500.0, 2000.0, 2500.0, 3000.0, 5000.0)
MODELS = ('ideal', 'loss_map')
MAP_METRICS = ('comfort_rms', 'road_holding', 'mean_power_mech', 'conversion_efficiency')
TABLE_KEYS = ('comfort_rms', 'road_holding', 'mean_power_mech', 'rrsa_current_rms')

#: docs/modelling.md, vehicle mode, Stelvio, ISO-B 70 km/h, 30 s, ideal RRSA.
SPEC_TABLE: dict[str, dict[str, float | None]] = {
    'passive c=2500': {'comfort_rms': 0.54, 'road_holding': 0.090, 'mean_power_mech': 29.6, 'rrsa_current_rms': None},
    'sky-hook c=1200, c_s=10000': {
        'comfort_rms': 0.356,
        'road_holding': 0.098,
        'mean_power_mech': 28.2,
        'rrsa_current_rms': 8.14,
    },
    'spring negation c=2000': {'comfort_rms': 0.43, 'road_holding': 0.090, 'mean_power_mech': 28.6, 'rrsa_current_rms': 9.4},
    'spring negation c=1000': {'comfort_rms': 0.30, 'road_holding': 0.114, 'mean_power_mech': 27.5, 'rrsa_current_rms': 9.9},
    'spring negation c=500': {'comfort_rms': 0.215, 'road_holding': 0.157, 'mean_power_mech': 27.6, 'rrsa_current_rms': 11.8},
}
SPEC_TRADE_OFF = SPEC_TABLE['sky-hook c=1200, c_s=10000']


def model_overrides(model: str) -> dict[str, Any]:
    """``power_monitor.*`` overrides of an RRSA model name (ideal | loss_map)."""
    if model == 'ideal':
        return {'power_monitor.model': 'ideal'}
    r = RrsaParams.refined()
    return {
        'power_monitor.model': 'loss_map',
        'power_monitor.inertia': r.inertia,
        'power_monitor.viscous': r.viscous,
        'power_monitor.friction_torque': r.friction_torque,
    }


@dataclass(frozen=True)
class BatchTask:
    """One batched vehicle run: ``c`` (and ``c_s``) arrays of one RRSA model."""

    study: str
    label: str
    overrides: dict[str, Any]
    c: tuple[float, ...]
    c_s: tuple[float, ...] | None = None
    #: perf_counter epoch of the study's log (CLOCK_MONOTONIC: shared by the worker processes).
    t0: float | None = None


def run_batch(task: BatchTask) -> dict[str, Any]:
    """Run a batch (in a worker process; progress lines on the inherited stderr)."""
    cfg = scenario.load(VEHICLE_SCENARIO, task.overrides)
    log = Log(task.study, t0=task.t0)
    res = engine.run_vehicle(
        cfg,
        c=np.asarray(task.c),
        c_s=None if task.c_s is None else np.asarray(task.c_s),
        progress=log.batch_progress(f'{task.label} ({len(task.c)} configurations)'),
    )
    return {
        'metrics': res.metrics,
        'steps': res.steps,
        'diverged': res.diverged,
        'wall_time': res.wall_time,
        'duration': (res.steps - 1) / cfg.fs,
    }


def _metric_list(res: dict[str, Any]) -> list[dict[str, Any]]:
    m = res['metrics']
    return m if isinstance(m, list) else [m]


# --- sky-hook grid ------------------------------------------------------------------------------


def monotonic_fraction(a: np.ndarray, axis: int, increasing: bool) -> float:
    """Fraction of adjacent steps along ``axis`` that go the stated way."""
    d = np.diff(a, axis=axis)
    return float(np.mean(d > 0.0 if increasing else d < 0.0))


def skyhook_trends(g: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Trend measures of a sky-hook grid (rows: c, columns: c_s)."""
    c = np.asarray(SKYHOOK_C)
    hi = c >= 1000.0
    com, rh, pw = g['comfort_rms'], g['road_holding'], g['mean_power_mech']
    return {
        'comfort_down_with_cs': monotonic_fraction(com, 1, increasing=False),
        'comfort_up_with_c': monotonic_fraction(com, 0, increasing=True),
        'comfort_up_with_c_from_1000': monotonic_fraction(com[hi], 0, increasing=True),
        'comfort_c_end_points_up': float(np.mean(com[-1] > com[0])),
        'road_holding_down_with_c': monotonic_fraction(rh, 0, increasing=False),
        'road_holding_c_end_points_down': float(np.mean(rh[-1] < rh[0])),
        'power_up_with_c': monotonic_fraction(pw, 0, increasing=True),
    }


TREND_TEXT = {
    'comfort_down_with_cs': 'comfort RMS decreases with c_s at fixed c (adjacent steps)',
    'comfort_up_with_c': 'comfort RMS increases with c at fixed c_s (adjacent steps, all c)',
    'comfort_up_with_c_from_1000': 'comfort RMS increases with c at fixed c_s (adjacent steps, c >= 1000)',
    'comfort_c_end_points_up': 'comfort RMS at c = 3000 above c = 100 (columns)',
    'road_holding_down_with_c': 'road holding eta_rh decreases (improves) with c at fixed c_s (adjacent steps)',
    'road_holding_c_end_points_down': 'eta_rh at c = 3000 below c = 100 (columns)',
    'power_up_with_c': 'mean power rises with c at fixed c_s (adjacent steps)',
}


def _heatmaps(path: Path, grid: Mapping[str, np.ndarray], title: str) -> Path:
    fig, axes = figure(2, 2, (13.0, 10.0))
    nc, ns = len(SKYHOOK_C), len(SKYHOOK_CS)
    i0, j0 = SKYHOOK_C.index(TRADE_OFF[0]), SKYHOOK_CS.index(TRADE_OFF[1])
    cmaps = {
        'comfort_rms': 'viridis_r',
        'road_holding': 'viridis_r',
        'mean_power_mech': 'magma',
        'conversion_efficiency': 'cividis',
    }
    for ax, key in zip(axes.ravel(), MAP_METRICS):
        z = grid[key]
        lo, hi = float(np.nanmin(z)), float(np.nanmax(z))
        if hi - lo < 1e-9:
            lo, hi = lo - 0.05, hi + 0.05
        mesh = ax.pcolormesh(
            np.arange(ns + 1) - 0.5, np.arange(nc + 1) - 0.5, z, cmap=cmaps[key], vmin=lo, vmax=hi, shading='flat'
        )
        for i in range(nc):
            for j in range(ns):
                v = z[i, j]
                shade = (v - lo) / (hi - lo)
                dark = shade > 0.5 if cmaps[key].endswith('_r') else shade < 0.5
                ax.text(j, i, fmt(v, 3), ha='center', va='center', fontsize=6.5, color='white' if dark else 'black')
        ax.add_patch(_rect(j0, i0))
        ax.set_xticks(range(ns), [f'{v:g}' for v in SKYHOOK_CS], rotation=45)
        ax.set_yticks(range(nc), [f'{v:g}' for v in SKYHOOK_C])
        ax.set_xlabel('sky-hook damping c_s, Ns/m')
        ax.set_ylabel('relative damping c, Ns/m')
        ax.set_title(METRIC_LABELS[key].split(',')[0])
        fig.colorbar(mesh, ax=ax, label=METRIC_LABELS[key])
    fig.suptitle(title + ' (red box: trade-off point c = 1200, c_s = 10000 Ns/m)')
    return save(fig, path)


def _rect(j: int, i: int) -> Any:
    from matplotlib.patches import Rectangle  # lazy: matplotlib only when drawing, never in the compute functions

    return Rectangle((j - 0.5, i - 0.5), 1.0, 1.0, fill=False, edgecolor='red', linewidth=2.5)


#: Metrics of the sky-hook and spring-negation grid tables (and the grids of the result).
GRID_KEYS = ('comfort_rms', 'road_holding', 'mean_power_mech', 'mean_power_elec', 'conversion_efficiency', 'rrsa_current_rms')
SKYHOOK_SWEPT = ('power_monitor.model', 'rrsa_controller.c', 'rrsa_controller.c_s')


def _skyhook_mesh() -> tuple[np.ndarray, np.ndarray]:
    """(c, c_s) of every grid configuration, rows: c, columns: c_s."""
    return np.meshgrid(SKYHOOK_C, SKYHOOK_CS, indexing='ij')


def _skyhook_pairs() -> list[tuple[float, float]]:
    """(c, c_s) of the configurations in the batch's (and the CSV's) order: c major."""
    cc, ss = _skyhook_mesh()
    return list(zip(cc.ravel(), ss.ravel()))


@dataclass(frozen=True)
class SkyhookResult:
    """The sky-hook grid of each RRSA model.

    ``metrics[model]``: the metrics JSON of every configuration in :func:`_skyhook_pairs` order;
    ``grids[model][key]``: the :data:`GRID_KEYS` as len(SKYHOOK_C) x len(SKYHOOK_CS) arrays (NaN where
    None); ``trends[model]``: :func:`skyhook_trends`; ``trade_off[model]``: the metrics at
    :data:`TRADE_OFF`; ``rows``: the CSV rows (swept parameters, then the metrics).
    """

    duration: float
    models: tuple[str, ...]
    metrics: Mapping[str, Sequence[Mapping[str, Any]]]
    grids: Mapping[str, Mapping[str, np.ndarray]]
    trends: Mapping[str, Mapping[str, float]]
    trade_off: Mapping[str, Mapping[str, Any]]
    rows: Sequence[Mapping[str, Any]]

    @property
    def summary(self) -> list[str]:
        out = []
        for model in self.models:
            m = self.trade_off[model]
            line = (
                f'skyhook {model}: trade-off c=1200 c_s=10000: comfort {m["comfort_rms"]:.3f} m/s^2, '
                f'eta_rh {m["road_holding"]:.4f}, P_mech {m["mean_power_mech"]:.2f} W, '
                f'I_rrsa {m["rrsa_current_rms"]:.2f} A, efficiency {fmt(m["conversion_efficiency"], 3)}'
            )
            if model == 'ideal':
                line += ' (vs study: ' + ', '.join(f'{k} {pct(rel(m[k], SPEC_TRADE_OFF[k]), 1)}' for k in TABLE_KEYS) + ')'
            out.append(line)
            tr = self.trends[model]
            out.append(
                f'skyhook {model}: trends: comfort down with c_s {tr["comfort_down_with_cs"]:.2f}, '
                f'up with c {tr["comfort_up_with_c"]:.2f} (c>=1000: {tr["comfort_up_with_c_from_1000"]:.2f}), '
                f'eta_rh down with c {tr["road_holding_down_with_c"]:.2f}, '
                f'power up with c {tr["power_up_with_c"]:.2f}'
            )
        return out


def _grid_of(ms: Sequence[Mapping[str, Any]], keys: Sequence[str], shape: tuple[int, ...]) -> dict[str, np.ndarray]:
    return {k: np.array([np.nan if m[k] is None else float(m[k]) for m in ms]).reshape(shape) for k in keys}


def skyhook(
    duration: float | None = None, jobs: int = 1, log: Log | None = None, models: Sequence[str] = MODELS
) -> SkyhookResult:
    """Sky-hook grid (the study): c x c_s, Stelvio ISO-B 70 km/h vehicle mode, ideal and loss-map RRSA."""
    log = log or Log('skyhook')
    duration = DEFAULT_DURATION if duration is None else duration
    cc, ss = _skyhook_mesh()
    tasks = [
        BatchTask(
            'skyhook',
            f'sky-hook {m} RRSA',
            {'rrsa_controller.strategy': 'skyhook', 'duration': duration, **model_overrides(m)},
            tuple(cc.ravel()),
            tuple(ss.ravel()),
            log.t0,
        )
        for m in models
    ]
    log(f'{len(models)} batched runs of {cc.size} configurations, {duration:g} s each')
    batches = pmap(run_batch, tasks, jobs, log, label=lambda t: t.label)
    i0, j0 = SKYHOOK_C.index(TRADE_OFF[0]), SKYHOOK_CS.index(TRADE_OFF[1])
    rows: list[dict[str, Any]] = []
    metrics, grids, trends, trade = {}, {}, {}, {}
    for model, b in zip(models, batches):
        ms = _metric_list(b)
        if b['diverged']:
            log(f'WARNING: {model} batch left the physical range at {b["duration"]:.2f} s')
        for (c, cs), m in zip(_skyhook_pairs(), ms):
            rows.append({'power_monitor.model': model, 'rrsa_controller.c': c, 'rrsa_controller.c_s': cs, **m})
        metrics[model] = ms
        grids[model] = _grid_of(ms, GRID_KEYS, cc.shape)
        trends[model] = skyhook_trends(grids[model])
        trade[model] = ms[i0 * len(SKYHOOK_CS) + j0]
    return SkyhookResult(duration, tuple(models), metrics, grids, trends, trade, rows)


def render_skyhook(r: SkyhookResult, out: Path) -> list[Path]:
    """``skyhook.csv``, a heat-map PNG per RRSA model and ``skyhook.md``."""
    sections = [
        (
            f'Stelvio quarter car, ISO-B road at 70 km/h, vehicle mode, {r.duration:g} s, road seed 1, '
            f"sky-hook `F = -c_s zs' - c (zs' - zu')`. Grid of docs/modelling.md "
            f'({len(SKYHOOK_C)} x {len(SKYHOOK_CS)}), one batched engine run per RRSA model. '
            'loss_map: `power_monitor.model = loss_map` with the refined inertia, viscous drag and '
            'friction of `RrsaParams.refined()`.'
        )
    ]
    pngs = []
    for model in r.models:
        ms = r.metrics[model]
        title = f'Sky-hook grid, Stelvio ISO-B 70 km/h, {model} RRSA, {r.duration:g} s'
        pngs.append(_heatmaps(out / f'skyhook_{model}.png', r.grids[model], title))
        sections.append(
            f'## {model} RRSA: trends\n\n'
            + md_table(['trend', 'fraction'], [[TREND_TEXT[k], f'{v:.2f}'] for k, v in r.trends[model].items()])
        )
        if model == 'ideal':
            m = r.trade_off[model]
            sections.append(
                '## Trade-off point c = 1200, c_s = 10000 Ns/m vs docs/modelling.md (ideal RRSA)\n\n'
                + md_table(
                    ['metric', 'this run', 'study', 'deviation'],
                    [[k, fmt(m[k], 4), fmt(SPEC_TRADE_OFF[k], 4), pct(rel(m[k], SPEC_TRADE_OFF[k]), 1)] for k in TABLE_KEYS],
                )
            )
        trows, bold = [], []
        for n, ((c, cs), m) in enumerate(zip(_skyhook_pairs(), ms)):
            mark = ' (trade-off)' if (c, cs) == TRADE_OFF else ''
            if mark:
                bold.append(n)
            trows.append([f'{c:g}{mark}', f'{cs:g}', *[fmt(m[k], 3) for k in GRID_KEYS]])
        sections.append(
            f'## {model} RRSA: grid (`skyhook.csv`, `skyhook_{model}.png`)\n\n'
            + md_table(
                ['c, Ns/m', 'c_s, Ns/m', 'comfort, m/s^2', 'eta_rh', 'P_mech, W', 'P_elec, W', 'efficiency', 'I_rrsa, A'],
                trows,
                bold,
            )
        )
    csv = write_csv(out / 'skyhook.csv', SKYHOOK_SWEPT, r.rows)
    return [csv, *pngs, write_md(out / 'skyhook.md', 'Sky-hook grid study', sections)]


# --- spring negation ----------------------------------------------------------------------------

#: Metrics of the spring-negation figure's panels.
SPRING_NEGATION_PLOT = (
    'comfort_rms',
    'road_holding',
    'mean_power_mech',
    'conversion_efficiency',
    'rrsa_current_rms',
    'unsprung_acc_rms',
)


@dataclass(frozen=True)
class SpringNegationResult:
    """The spring-negation sweep of each RRSA model.

    ``metrics[model]``: the metrics JSON at each c of :data:`SPRING_NEGATION_C`; ``curves[model][key]``:
    every numeric metric as an array over c (NaN where None); ``rows``: the CSV rows.
    """

    duration: float
    models: tuple[str, ...]
    metrics: Mapping[str, Sequence[Mapping[str, Any]]]
    curves: Mapping[str, Mapping[str, np.ndarray]]
    rows: Sequence[Mapping[str, Any]]

    @property
    def summary(self) -> list[str]:
        out = []
        i = SPRING_NEGATION_C.index(1000.0)
        for model in self.models:
            k = self.curves[model]
            out.append(
                f'spring_negation {model}: c=1000: comfort {k["comfort_rms"][i]:.3f} m/s^2, eta_rh '
                f'{k["road_holding"][i]:.4f}, P_mech {k["mean_power_mech"][i]:.2f} W, I_rrsa '
                f'{k["rrsa_current_rms"][i]:.2f} A; comfort {k["comfort_rms"][1]:.3f} (c=50) .. '
                f'{k["comfort_rms"][-1]:.3f} (c=5000)'
            )
        return out


def spring_negation(
    duration: float | None = None, jobs: int = 1, log: Log | None = None, models: Sequence[str] = MODELS
) -> SpringNegationResult:
    """Spring-negation damping sweep (the study): c in 0..5000 Ns/m, Stelvio ISO-B 70 km/h, vehicle mode."""
    log = log or Log('spring_negation')
    duration = DEFAULT_DURATION if duration is None else duration
    tasks = [
        BatchTask(
            'spring_negation',
            f'spring negation {m} RRSA',
            {'rrsa_controller.strategy': 'spring_negation', 'duration': duration, **model_overrides(m)},
            SPRING_NEGATION_C,
            None,
            log.t0,
        )
        for m in models
    ]
    log(f'{len(models)} batched runs of {len(SPRING_NEGATION_C)} configurations, {duration:g} s each')
    batches = pmap(run_batch, tasks, jobs, log, label=lambda t: t.label)
    rows: list[dict[str, Any]] = []
    metrics, curves = {}, {}
    numeric = [spec.key for spec in METRICS if spec.numeric]
    for model, b in zip(models, batches):
        ms = _metric_list(b)
        if b['diverged']:
            log(f'WARNING: {model} batch left the physical range at {b["duration"]:.2f} s')
        for cv, m in zip(SPRING_NEGATION_C, ms):
            rows.append({'power_monitor.model': model, 'rrsa_controller.c': cv, **m})
        metrics[model] = ms
        curves[model] = _grid_of(ms, numeric, (len(ms),))
    return SpringNegationResult(duration, tuple(models), metrics, curves, rows)


def _spec_spring_negation() -> list[tuple[float, Mapping[str, float | None]]]:
    """(c, study figures) of the spring-negation rows of :data:`SPEC_TABLE`."""
    return [(float(n.rsplit('=', 1)[1]), ref) for n, ref in SPEC_TABLE.items() if n.startswith('spring')]


def render_spring_negation(r: SpringNegationResult, out: Path) -> list[Path]:
    """``spring_negation.csv``, ``.png`` (each metric vs c) and ``.md``."""
    c = np.asarray(SPRING_NEGATION_C)
    sections = [
        (
            f'Stelvio quarter car, ISO-B 70 km/h, vehicle mode, {r.duration:g} s, road seed 1, spring negation '
            "`F = ks (zs - zu) - c (zs' - zu')`, damping sweep of docs/modelling.md."
        )
    ]
    for model in r.models:
        ms = r.metrics[model]
        sections.append(
            f'## {model} RRSA\n\n'
            + md_table(
                ['c, Ns/m', 'comfort, m/s^2', 'eta_rh', 'P_mech, W', 'P_elec, W', 'efficiency', 'I_rrsa, A'],
                [[f'{cv:g}', *[fmt(m[k], 3) for k in GRID_KEYS]] for cv, m in zip(c, ms)],
            )
        )
        if model == 'ideal':
            spec_rows = []
            for cv, ref in _spec_spring_negation():
                m = ms[SPRING_NEGATION_C.index(cv)]
                spec_rows.append(
                    [f'{cv:g}', *[f'{fmt(m[k], 3)} / {fmt(ref[k], 3)} ({pct(rel(m[k], ref[k]), 1)})' for k in TABLE_KEYS]]
                )
            sections.append(
                '## Against docs/modelling.md (ideal RRSA; this run / study (deviation))\n\n'
                + md_table(['c, Ns/m', 'comfort, m/s^2', 'eta_rh', 'P_mech, W', 'I_rrsa, A'], spec_rows)
            )
    fig, axes = figure(2, 3, (14.0, 8.0))
    for ax, key in zip(axes.ravel(), SPRING_NEGATION_PLOT):
        for model, style in zip(r.models, ('o-', 's--')):
            ax.plot(c, r.curves[model][key], style, label=f'{model} RRSA')
            if key == 'mean_power_mech' and model == 'loss_map':
                ax.plot(c, -r.curves[model]['mean_power_elec'], 'v:', label='loss_map: regenerated power −P_elec')
        if key in TABLE_KEYS:
            pts = [(cv, ref[key]) for cv, ref in _spec_spring_negation() if ref[key] is not None]
            ax.plot([p[0] for p in pts], [p[1] for p in pts], 'kx', ms=9, mew=2, label='study table (ideal)')
        ax.set_xlabel('relative damping c, Ns/m')
        ax.set_ylabel(METRIC_LABELS[key])
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f'Spring negation, Stelvio ISO-B 70 km/h, vehicle mode, {r.duration:g} s')
    return [
        write_csv(out / 'spring_negation.csv', ('power_monitor.model', 'rrsa_controller.c'), r.rows),
        save(fig, out / 'spring_negation.png'),
        write_md(out / 'spring_negation.md', 'Spring-negation damping sweep', sections),
    ]


# --- strategy comparison ------------------------------------------------------------------------

STRATEGIES: tuple[tuple[str, dict[str, Any]], ...] = (
    ('passive c=2500', {'rrsa_controller.strategy': 'passive', 'rrsa_controller.c': 2500.0}),
    (
        'sky-hook c=1200, c_s=10000',
        {'rrsa_controller.strategy': 'skyhook', 'rrsa_controller.c': 1200.0, 'rrsa_controller.c_s': 10000.0},
    ),
    ('spring negation c=1000', {'rrsa_controller.strategy': 'spring_negation', 'rrsa_controller.c': 1000.0}),
)
#: The comparison's roads: (label, scenario).
ROADS: tuple[tuple[str, str], ...] = (('ISO-B 70 km/h', VEHICLE_SCENARIO), ('3 x 30 mm bumps 50 km/h', BUMP_SCENARIO))
COMPARISON_SWEPT = ('road_profile.kind', 'rrsa_controller.strategy', 'rrsa_controller.c', 'rrsa_controller.c_s')


def _road_overrides(scen: str, duration: float) -> dict[str, Any]:
    """The random road runs ``duration``; the bump sequence its scenario's own 6 s, on the Stelvio."""
    return {'duration': duration} if scen == VEHICLE_SCENARIO else {'mode': 'vehicle', 'vehicle': 'stelvio'}


@dataclass(frozen=True)
class ComparisonResult:
    """``table[road][strategy]``: the metrics JSON of each strategy of :data:`STRATEGIES` on each road
    of :data:`ROADS`; ``rows``: the CSV rows."""

    duration: float
    table: Mapping[str, Mapping[str, Mapping[str, Any]]]
    rows: Sequence[Mapping[str, Any]]

    @property
    def summary(self) -> list[str]:
        names = [n for n, _ in STRATEGIES]
        return [
            f'comparison {road}: '
            + '; '.join(
                f'{n}: comfort {self.table[road][n]["comfort_rms"]:.3f}, eta_rh {self.table[road][n]["road_holding"]:.3f}, '
                f'P {self.table[road][n]["mean_power_mech"]:.1f} W'
                for n in names
            )
            for road, _ in ROADS
        ]


def comparison(duration: float | None = None, jobs: int = 1, log: Log | None = None) -> ComparisonResult:
    """Passive / sky-hook / spring negation on ISO-B 70 km/h and on the bump sequence (vehicle mode)."""
    log = log or Log('comparison')
    duration = DEFAULT_DURATION if duration is None else duration
    tasks = [
        RunTask(scen, {**_road_overrides(scen, duration), **ov}, f'{road}: {name}')
        for road, scen in ROADS
        for name, ov in STRATEGIES
    ]
    results = iter(pmap(run_task, tasks, jobs, log, label=lambda t: t.label))
    rows: list[dict[str, Any]] = []
    table: dict[str, dict[str, Mapping[str, Any]]] = {}
    for road, scen in ROADS:
        table[road] = {}
        for name, ov in STRATEGIES:
            m = next(results)['metrics']
            table[road][name] = m
            rows.append(
                {
                    'road_profile.kind': 'iso' if scen == VEHICLE_SCENARIO else 'bump',
                    'rrsa_controller.strategy': ov['rrsa_controller.strategy'],
                    'rrsa_controller.c': ov['rrsa_controller.c'],
                    'rrsa_controller.c_s': ov.get('rrsa_controller.c_s'),
                    **m,
                }
            )
    return ComparisonResult(duration, table, rows)


def render_comparison(r: ComparisonResult, out: Path) -> list[Path]:
    """``comparison.csv``, ``.png`` (bars against the study table) and ``.md``."""
    sections = [
        (
            'Stelvio quarter car, vehicle mode, ideal RRSA. ISO-B at 70 km/h: '
            f'{r.duration:g} s, road seed 1; bump sequence: scenario `bump_30mm_50` with mode = vehicle, '
            'vehicle = stelvio (its own 6 s, three 30 mm bumps).'
        )
    ]
    for road, scen in ROADS:
        trows = []
        for name, _ in STRATEGIES:
            m = r.table[road][name]
            cells = [
                name,
                fmt(m['comfort_rms'], 3),
                m['comfort_class'] or '-',
                fmt(m['road_holding'], 3),
                fmt(m['mean_power_mech'], 3),
                fmt(m['rrsa_current_rms'], 3),
                fmt(m['unsprung_acc_rms'], 3),
            ]
            if scen == VEHICLE_SCENARIO:
                ref = SPEC_TABLE[name]
                cells.append(', '.join(f'{pct(rel(m[q], ref[q]), 1)}' for q in TABLE_KEYS))
            trows.append(cells)
        hdr = ['strategy', 'comfort, m/s^2', 'comfort class', 'eta_rh', 'P_mech, W', 'I_rrsa, A', 'unsprung acc, m/s^2']
        if scen == VEHICLE_SCENARIO:
            hdr.append('vs study (comfort, eta_rh, P, I)')
        sections.append(f'## {road}\n\n' + md_table(hdr, trows))
    fig, axes = figure(2, 4, (15.0, 7.5))
    names = [n for n, _ in STRATEGIES]
    x = np.arange(len(names))
    for row, (road, scen) in enumerate(ROADS):
        for col, key in enumerate(TABLE_KEYS):
            ax = axes[row, col]
            vals = [r.table[road][n][key] for n in names]
            ax.bar(x, vals, color=['tab:gray', 'tab:blue', 'tab:orange'], label='this run')
            if scen == VEHICLE_SCENARIO:
                refs = [SPEC_TABLE[n][key] for n in names]
                ax.plot(
                    [i for i, ref in enumerate(refs) if ref is not None],
                    [ref for ref in refs if ref is not None],
                    'k_',
                    ms=30,
                    mew=2.5,
                    label='study table',
                )
                ax.legend(fontsize=7, loc='lower right', framealpha=0.9)
            ax.set_xticks(x, ['passive', 'sky-hook', 'spring neg.'])
            ax.set_ylabel(METRIC_LABELS[key])
            ax.set_title(road, fontsize=10)
            ax.grid(True, axis='y', alpha=0.3)
    fig.suptitle('RRSA control strategies, Stelvio, vehicle mode, ideal RRSA')
    return [
        write_csv(out / 'comparison.csv', COMPARISON_SWEPT, r.rows),
        save(fig, out / 'comparison.png'),
        write_md(out / 'comparison.md', 'Control-strategy comparison', sections),
    ]
