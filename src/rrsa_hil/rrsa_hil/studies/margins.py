"""Margins study (docs/studies.md): where each compensator keeps the HIL loop stable, and by how much.

For each compensator kind (none, inverse, model following, scheduled, adaptive) on the HIL scenario
(ISO-B 70 km/h, the jeep), from the linearised discrete loop (:mod:`rrsa_hil.sim.stability`, loop
broken at the Kollmorgen current where it enters the bench; scheduled: the design for the bench's
damping; adaptive: the ATS at its initial coefficients, in front of the base design):

- ``damping``: the stable region and the gain, phase and delay margins over a grid of design
  damping (``compensator.design_damping``) x bench damping (``bench_plant.damping``); ``none`` has
  no design, its row is the same for every design damping;
- ``delay``: the growth rate of the loop (largest real part of its poles, 1/s) against
  ``compensator.delay_steps`` (k steps each way) at bench damping 1000 and 2000 Ns/m, design 0,
  and ``delay_limit``: the largest k with a stable loop (found step by step upwards from the
  margin's estimate; None when the loop is unstable without delay), checked by ``delay_time``: time
  runs of the engine (``sine_1hz_10mm``, 20 s: a slow road, so that the delay's own tracking error
  stays below the tracking interlock) at the limit and 5 % beyond (:func:`beyond`); the verdict is the growth
  of the tracking error (RMS of its last 2 s over that of 2-4 s), a limit cycle at the current limit, or a trip;
- ``sensor``: the margins against the encoder and the load-cell cut-off (2nd-order Butterworth,
  ``bench_plant.encoder_cutoff`` / ``load_cell_cutoff``) at bench damping 1000 Ns/m, design 0.

Files: ``margins.csv`` (every point, the swept parameters by their ``node.parameter`` names and
``sweep``), ``margins.png`` and ``margins.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rrsa_hil.analysis.figures import figure, save
from rrsa_hil.config import scenario
from rrsa_hil.sim import stability
from rrsa_hil.sim.linear import build_loop
from rrsa_hil.studies.bench_common import HIL_SCENARIO
from rrsa_hil.studies.common import Log, md_table, pmap, write_csv, write_md

#: Compensator kinds mapped (those of compensator.kind the linear loop models).
KINDS = ('none', 'inverse', 'model_following', 'scheduled', 'adaptive')
#: Kinds whose loop does not depend on compensator.design_damping (none: no design; scheduled: designed for the bench).
DESIGN_FREE = ('none', 'scheduled')
#: Time runs of the delay limits: scenario, length (s), growth beyond which the loop is called unstable.
TIME_SCENARIO = 'sine_1hz_10mm'
TIME_S = 20.0
GROWTH_UNSTABLE = 1.5
DESIGN_DAMPINGS = (0.0, 1000.0, 2000.0, 3000.0, 4000.0, 5000.0)
BENCH_DAMPINGS = tuple(float(c) for c in np.arange(0.0, 5001.0, 500.0))
#: Bench dampings of the delay sweep and of the README's delay-margin table, Ns/m.
TABLE_DAMPINGS = (1000.0, 2000.0)
DELAYS = tuple(range(0, 101, 5))
CUTOFFS = (50.0, 100.0, 200.0, 400.0, 800.0, 1600.0)
SENSOR_ORDER = 2
SENSORS = {'encoder': 'bench_plant.encoder', 'load_cell': 'bench_plant.load_cell'}
PARAMS = (
    'sweep',
    'compensator.kind',
    'compensator.design_damping',
    'bench_plant.damping',
    'compensator.delay_steps',
    'bench_plant.encoder_filter_order',
    'bench_plant.encoder_cutoff',
    'bench_plant.load_cell_filter_order',
    'bench_plant.load_cell_cutoff',
)
KEYS = (
    'stable',
    'max_real_part',
    'gain_margin_db',
    'lower_gain_margin',
    'phase_margin_deg',
    'gain_crossover_hz',
    'delay_margin_ms',
    'delay_margin_steps',
    'delay_limit_steps',
    'delay_limit_source',
    'growth',
    'tripped',
    'diverged',
    'saturated',
)


def _overrides(task: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in task.items() if k != 'sweep' and v is not None}


def _poles(task: Mapping[str, Any]) -> stability.StabilityResult:
    cfg = scenario.load(HIL_SCENARIO, _overrides(task))
    loop = build_loop(cfg, 'hil')
    zp = loop.poles()
    zp = zp[np.abs(zp) > 1e-9]
    s = np.log(zp.astype(complex)) * cfg.fs
    return stability.StabilityResult(s, float(np.max(s.real)), bool(np.all(np.abs(zp) < 1.0)))


def margin_point(task: Mapping[str, Any]) -> dict[str, Any]:
    """One point: stability and margins of the HIL loop with ``task``'s overrides."""
    loop = build_loop(scenario.load(HIL_SCENARIO, _overrides(task)), 'hil')
    m = stability.margins(loop)
    d = m.as_dict()
    zp = loop.poles()
    zp = zp[np.abs(zp) > 1e-9]
    return {
        **task,
        'stable': m.closed_loop_stable,
        'max_real_part': float(np.max(np.log(np.abs(zp)))) / loop.dt,
        **{k: d[k] for k in ('gain_margin_db', 'lower_gain_margin', 'phase_margin_deg', 'gain_crossover_hz')},
        'delay_margin_ms': m.delay_margin_ms if m.closed_loop_stable else None,
        'delay_margin_steps': m.delay_margin_steps if m.closed_loop_stable else None,
    }


def delay_point(task: Mapping[str, Any]) -> dict[str, Any]:
    """One point of the delay sweep: growth rate and verdict of the poles (no margins)."""
    r = _poles(task)
    return {**task, 'stable': r.stable, 'max_real_part': r.max_real_part}


def delay_limit(task: Mapping[str, Any]) -> dict[str, Any]:
    """The largest ``compensator.delay_steps`` with a stable loop (None: unstable without delay),
    searched upwards from the break-point margin's round-trip estimate (delay margin / 2)."""
    m = margin_point(task)
    if not m['stable']:
        return {**m, 'delay_limit_steps': None}
    k = max(0, math.floor(m['delay_margin_steps'] / 2.0) - 1)
    while k > 0 and not _poles({**task, 'compensator.delay_steps': k}).stable:
        k -= 1
    while _poles({**task, 'compensator.delay_steps': k + 1}).stable and k < 4000:
        k += 1
    return {**m, 'delay_limit_steps': k, 'delay_limit_source': 'poles'}


#: Steps above the poles' limit the adaptive search goes at most.
SEARCH_UP = 20


def adaptive_time_limit(row: Mapping[str, Any]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """``row`` (a ``delay_limit`` row) with ``delay_limit_steps`` the largest k whose time run is stable, searched
    from the poles' limit (down while unstable, up while stable; ``delay_limit_source`` 'time runs'), and the runs."""
    base = _task('delay_time', row['compensator.kind'], 0.0, row['bench_plant.damping'])
    runs: list[dict[str, Any]] = []

    def stable(k: int) -> bool:
        r = delay_time({**base, 'compensator.delay_steps': k})
        runs.append(r)
        return bool(r['stable'])

    k = int(row['delay_limit_steps'])
    if stable(k):
        # It may retune itself stable beyond the poles' limit: up while stable (at most SEARCH_UP steps).
        while k < row['delay_limit_steps'] + SEARCH_UP and stable(k + 1):
            k += 1
        return {**row, 'delay_limit_steps': k, 'delay_limit_source': 'time runs'}, runs
    while k > 0:
        k -= 1
        if stable(k):
            return {**row, 'delay_limit_steps': k, 'delay_limit_source': 'time runs'}, runs
    return {**row, 'delay_limit_steps': None, 'delay_limit_source': 'time runs: none stable'}, runs


def beyond(limit: int) -> int:
    """The delay of the "just beyond" time run: 5 % (at least 2 steps) past the limit. One step past
    it, the growth rate is so small (inverse at 1000 Ns/m: x1.4 in 16 s) that a 20 s run cannot tell."""
    return limit + max(2, math.ceil(0.05 * limit))


def delay_time(task: Mapping[str, Any]) -> dict[str, Any]:
    """A time run of the engine at ``task``'s delay on :data:`TIME_SCENARIO`: growth of the tracking
    error (RMS of the last 2 s over that of 2-4 s), trip, and the verdict (stable: no trip and growth
    below :data:`GROWTH_UNSTABLE`)."""
    # lazy: the engine is needed by this sweep only (the others are linear)
    from rrsa_hil.sim.engine import run

    cfg = scenario.load(TIME_SCENARIO, {**_overrides(task), 'duration': TIME_S})
    r = run(cfg)
    e = r.signals['theta_out'] - r.signals['theta_ref']
    w = round(2.0 * cfg.fs)
    early = float(np.sqrt(np.mean(e[w : 2 * w] ** 2))) if len(e) >= 2 * w else math.nan
    late = float(np.sqrt(np.mean(e[-w:] ** 2)))
    growth = late / early if early > 0.0 else math.inf
    tripped = r.trip is not None
    # A fast instability reaches the current limit within 2 s and stays in a limit cycle there:
    # no growth left to see, so saturation in the last 2 s counts as unstable too.
    at_limit = bool(np.any(np.abs(r.signals['koll_current'][-w:]) >= cfg.controller.current_limit))
    return {
        **task,
        'growth': growth,
        'tripped': tripped,
        'diverged': r.diverged,
        'saturated': at_limit,
        'stable': not tripped and not r.diverged and not at_limit and growth < GROWTH_UNSTABLE,
    }


def _task(sweep: str, kind: str, design: float, bench: float, **extra: Any) -> dict[str, Any]:
    return {
        'sweep': sweep,
        'compensator.kind': kind,
        'compensator.design_damping': design,
        'bench_plant.damping': bench,
        **extra,
    }


def _label(t: Mapping[str, Any]) -> str:
    extra = ', '.join(
        f'{k.split(".")[1]} {v:g}' for k, v in t.items() if k.startswith(('compensator.delay', 'bench_plant.e', 'bench_plant.l'))
    )
    return (
        f'{t["sweep"]}: {t["compensator.kind"]}, design {t["compensator.design_damping"]:g}, '
        f'bench {t["bench_plant.damping"]:g} Ns/m' + (f', {extra}' if extra else '')
    )


@dataclass(frozen=True)
class MarginsResult:
    """Rows (dicts of :data:`PARAMS` and :data:`KEYS`) of each sweep; ``limits`` one per kind and
    bench damping of :data:`TABLE_DAMPINGS`, with ``delay_limit_steps``."""

    damping: Sequence[Mapping[str, Any]]
    delay: Sequence[Mapping[str, Any]]
    limits: Sequence[Mapping[str, Any]]
    sensor: Sequence[Mapping[str, Any]]
    dt: float
    #: Time runs at each delay limit (``compensator.delay_steps`` = limit) and just beyond (:func:`beyond`),
    #: and the adaptive search's.
    times: Sequence[Mapping[str, Any]] = ()

    def limit(self, kind: str, damping: float) -> Mapping[str, Any]:
        return next(r for r in self.limits if r['compensator.kind'] == kind and r['bench_plant.damping'] == damping)

    def time_run(self, kind: str, damping: float, steps: int) -> Mapping[str, Any] | None:
        return next(
            (
                r
                for r in self.times
                if r['compensator.kind'] == kind and r['bench_plant.damping'] == damping and r['compensator.delay_steps'] == steps
            ),
            None,
        )

    @property
    def summary(self) -> list[str]:
        lines = []
        for kind in KINDS:
            cells = []
            for c in TABLE_DAMPINGS:
                r = self.limit(kind, c)
                cells.append(
                    f'{c:g} Ns/m: '
                    + (
                        'unstable'
                        if not r['stable']
                        else f'{r["delay_margin_ms"]:.2f} ms, k <= {r["delay_limit_steps"]} '
                        f'(time runs: {_time_cell(self, kind, c, r["delay_limit_steps"])})'
                    )
                )
            n_st = sum(1 for r in self.damping if r['compensator.kind'] == kind and r['stable'])
            lines.append(f'margins: {kind}: stable at {n_st}/{sum(1 for r in self.damping if r["compensator.kind"] == kind)} '
                         f'(design, bench) points; delay margin {"; ".join(cells)}')  # fmt: skip
        return lines


def margins(duration: float | None = None, jobs: int = 1, log: Log | None = None) -> MarginsResult:
    """Compute the sweeps; ``duration`` is unused (no time simulation)."""
    log = log or Log('margins')
    damping_tasks = [
        _task('damping', kind, design, bench)
        for kind in KINDS
        for design in (DESIGN_DAMPINGS if kind not in DESIGN_FREE else (0.0,))
        for bench in BENCH_DAMPINGS
    ]
    rows = pmap(margin_point, damping_tasks, jobs, log, label=_label)
    # The same loop for every design damping.
    rows += [
        {**r, 'compensator.design_damping': design}
        for r in rows
        if r['compensator.kind'] in DESIGN_FREE
        for design in DESIGN_DAMPINGS[1:]
    ]
    delay_tasks = [
        _task('delay', kind, 0.0, c, **{'compensator.delay_steps': k}) for kind in KINDS for c in TABLE_DAMPINGS for k in DELAYS
    ]
    delay = pmap(delay_point, delay_tasks, jobs, log, label=_label)
    limits = pmap(
        delay_limit, [_task('delay_limit', kind, 0.0, c) for kind in KINDS for c in TABLE_DAMPINGS], jobs, log, label=_label
    )
    sensor_tasks = [
        _task('sensor', kind, 0.0, 1000.0, **{f'{prefix}_filter_order': SENSOR_ORDER, f'{prefix}_cutoff': fc})
        for kind in KINDS
        for prefix in SENSORS.values()
        for fc in CUTOFFS
    ]
    sensor = pmap(margin_point, sensor_tasks, jobs, log, label=_label)
    # The adaptive loop's poles are those at its initial coefficients; it adapts away from them, so its
    # limit is searched with time runs from the poles' (measured: within a few steps, either way).
    adaptive = [r for r in limits if r['compensator.kind'] == 'adaptive' and r['delay_limit_steps'] is not None]
    searched = pmap(adaptive_time_limit, adaptive, jobs, log, label=_label)
    by_key = {(r['compensator.kind'], r['bench_plant.damping']): r for r, _ in searched}
    limits = [by_key.get((r['compensator.kind'], r['bench_plant.damping']), r) for r in limits]
    time_tasks = [
        {**_task('delay_time', r['compensator.kind'], 0.0, r['bench_plant.damping']), 'compensator.delay_steps': k}
        for r in limits
        if r['delay_limit_steps'] is not None
        for k in (r['delay_limit_steps'], beyond(r['delay_limit_steps']))
    ]
    times = pmap(delay_time, time_tasks, jobs, log, label=_label)
    # The search's other runs, unless a time task ran the same delay (the limit and the one beyond it).
    done = {(t['compensator.kind'], t['bench_plant.damping'], t['compensator.delay_steps']) for t in times}
    times += [
        t
        for _, runs in searched
        for t in runs
        if (t['compensator.kind'], t['bench_plant.damping'], t['compensator.delay_steps']) not in done
    ]
    dt = 1.0 / scenario.load(HIL_SCENARIO).fs
    return MarginsResult(rows, delay, limits, sensor, dt, times)


def _ms(v: Any) -> str:
    return 'unstable' if v is None else f'{v:.2f}'


def delay_table(res: MarginsResult) -> tuple[list[str], list[list[str]]]:
    """Headers and rows of the delay-margin table (the README's): per kind and bench damping."""
    headers = [
        'compensator',
        *(f'{c:g} Ns/m: delay margin ms' for c in TABLE_DAMPINGS),
        *(f'{c:g} Ns/m: delay_steps limit' for c in TABLE_DAMPINGS),
        *(f'{c:g} Ns/m: time run at limit / beyond' for c in TABLE_DAMPINGS),
    ]
    rows = []
    for kind in KINDS:
        lim = [res.limit(kind, c) for c in TABLE_DAMPINGS]
        rows.append(
            [
                kind,
                *(_ms(r['delay_margin_ms']) for r in lim),
                *(
                    '-'
                    if r['delay_limit_steps'] is None
                    else f'{r["delay_limit_steps"]} ({2e3 * r["delay_limit_steps"] * res.dt:.1f} ms round trip'
                    + (', from time runs)' if r.get('delay_limit_source') == 'time runs' else ')')
                    for r in lim
                ),
                *(_time_cell(res, kind, c, r['delay_limit_steps']) for c, r in zip(TABLE_DAMPINGS, lim)),
            ]
        )
    return headers, rows


def _verdict(r: Mapping[str, Any] | None) -> str:
    if r is None:
        return 'not run'
    if r['tripped']:
        return 'trips'
    if r['diverged']:
        return 'diverges'
    if r['saturated']:
        return f'limit cycle at the current limit (x{r["growth"]:.2f})'
    return f'{"stable" if r["stable"] else "grows"} (x{r["growth"]:.2f})'


def _time_cell(res: MarginsResult, kind: str, damping: float, limit: int | None) -> str:
    if limit is None:
        return '-'
    return f'{_verdict(res.time_run(kind, damping, limit))} / {_verdict(res.time_run(kind, damping, beyond(limit)))}'


def render_margins(res: MarginsResult, out: Path) -> list[Path]:
    """``margins.csv``, ``margins.png`` and ``margins.md``."""
    all_rows = [*res.damping, *res.delay, *res.limits, *res.sensor, *res.times]
    files = [write_csv(out / 'margins.csv', PARAMS, all_rows, KEYS), _plot(out / 'margins.png', res)]
    dh, drows = delay_table(res)
    sections = [
        'HIL loop (ISO-B 70 km/h scenario, the jeep) linearised at the loop rate, broken at the Kollmorgen current '
        'where it enters the bench (after the transport delay). Delay margin: the smallest PM / w over the gain '
        'crossovers, the extra delay at that point the loop tolerates. `compensator.delay_steps` = k puts k steps '
        'into each direction (current out, theta_out back); its limit is the largest k with a stable loop (poles). '
        f'Time runs: the engine on {TIME_SCENARIO} for {TIME_S:g} s at the limit and 5 % (at least 2 steps) beyond; '
        '"grows (xG)": the '
        'tracking error RMS of the last 2 s is G times that of 2-4 s (unstable above '
        f'{GROWTH_UNSTABLE:g}); "limit cycle": the current reaches its limit in the last 2 s; "trips": a bench interlock '
        'ended the run. Scheduled: the design for the bench damping; adaptive: linearised at its initial ATS '
        'coefficients, which it adapts away from: its delay_steps limit is searched with time runs from the '
        "poles' limit, either way (its delay margin in ms is still the linearised one).",
        '## Delay margins, design damping 0\n\n' + md_table(dh, drows),
    ]
    for kind in KINDS:
        grid = {
            (r['compensator.design_damping'], r['bench_plant.damping']): r for r in res.damping if r['compensator.kind'] == kind
        }
        table = [[f'{d:g}', *(_ms(grid[(d, c)]['delay_margin_ms']) for c in BENCH_DAMPINGS)] for d in DESIGN_DAMPINGS]
        sections.append(
            f'## {kind}: delay margin, ms, over design damping (rows) x bench damping (columns), Ns/m\n\n'
            + md_table(['design \\ bench', *(f'{c:g}' for c in BENCH_DAMPINGS)], table)
        )
    sens = []
    for kind in KINDS:
        for name, prefix in SENSORS.items():
            pts = sorted(
                (r for r in res.sensor if r['compensator.kind'] == kind and r.get(f'{prefix}_cutoff') is not None),
                key=lambda r: r[f'{prefix}_cutoff'],
            )
            sens.append([kind, name, *(_ms(r['delay_margin_ms']) for r in pts)])
    base = {k: res.limit(k, 1000.0)['delay_margin_ms'] for k in KINDS}
    sections.append(
        f'## Delay margin, ms, against the sensor cut-off (Butterworth order {SENSOR_ORDER}), bench 1000 Ns/m\n\n'
        + md_table(['compensator', 'sensor', *(f'{fc:g} Hz' for fc in CUTOFFS)], sens)
        + '\n\nWithout sensor filters: '
        + ', '.join(f'{k} {_ms(v)} ms' for k, v in base.items())
        + '.'
    )
    files.append(write_md(out / 'margins.md', 'Margins: stable region, delay and sensor bandwidth', sections))
    return files


def _plot(path: Path, res: MarginsResult) -> Path:
    fig, grid_axes = figure(3, 3, (17.0, 15.0))
    flat = [a for row in grid_axes for a in row]
    for ax, kind in zip(flat, KINDS):
        grid = {
            (r['compensator.design_damping'], r['bench_plant.damping']): r for r in res.damping if r['compensator.kind'] == kind
        }
        z = np.array(
            [
                [np.nan if grid[(d, c)]['delay_margin_ms'] is None else grid[(d, c)]['delay_margin_ms'] for c in BENCH_DAMPINGS]
                for d in DESIGN_DAMPINGS
            ]
        )
        ax.set_facecolor('0.75')  # unstable points: gray
        mesh = ax.pcolormesh(BENCH_DAMPINGS, DESIGN_DAMPINGS, np.ma.masked_invalid(z), shading='nearest', cmap='viridis')
        fig.colorbar(mesh, ax=ax, label='delay margin, ms')
        ax.set_xlabel('bench damping, Ns/m')
        ax.set_ylabel('design damping, Ns/m')
        ax.set_title(f'{kind}: delay margin (gray: unstable)')
    ax = flat[len(KINDS)]
    for kind in KINDS:
        for c, ls in zip(TABLE_DAMPINGS, ('-', '--')):
            pts = [r for r in res.delay if r['compensator.kind'] == kind and r['bench_plant.damping'] == c]
            ax.plot(
                [r['compensator.delay_steps'] for r in pts], [r['max_real_part'] for r in pts], ls, label=f'{kind}, {c:g} Ns/m'
            )
    ax.axhline(0.0, color='black', lw=0.8)
    ax.set_xlabel('compensator.delay_steps (each way)')
    ax.set_ylabel('largest pole real part, 1/s')
    ax.set_yscale('symlog', linthresh=0.1)
    ax.set_title('growth rate vs transport delay (design 0)')
    ax.legend(fontsize=7)
    for ax, (name, prefix) in zip(flat[len(KINDS) + 1 :], SENSORS.items()):
        for kind in KINDS:
            pts = sorted(
                (r for r in res.sensor if r['compensator.kind'] == kind and r.get(f'{prefix}_cutoff') is not None),
                key=lambda r: r[f'{prefix}_cutoff'],
            )
            y = [np.nan if r['delay_margin_ms'] is None else r['delay_margin_ms'] for r in pts]
            ax.plot([r[f'{prefix}_cutoff'] for r in pts], y, 'o-', label=kind)
            base = res.limit(kind, 1000.0)['delay_margin_ms']
            if base is not None:
                ax.axhline(base, ls=':', lw=0.8, color=ax.lines[-1].get_color())
        ax.set_xscale('log')
        ax.set_xlabel(f'{name} cut-off, Hz (Butterworth order {SENSOR_ORDER})')
        ax.set_ylabel('delay margin, ms')
        ax.set_title(f'{name} bandwidth (bench 1000 Ns/m; dotted: no filter)')
        ax.legend(fontsize=7)
    for a in flat:
        a.grid(True, alpha=0.3)
    fig.suptitle('HIL loop margins, broken at the Kollmorgen current (linearised, ISO-B 70 km/h scenario)')
    return save(fig, path)
