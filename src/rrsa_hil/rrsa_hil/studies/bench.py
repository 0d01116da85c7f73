"""Bench and HIL studies (Jeep quarter car): Bode plots and pole maps, robustness, sensor noise,
continuous vs discrete bench.

The HIL runs start from scenario ``iso_b_70`` (ISO-B 70 km/h, inverse compensation f_cut 250 Hz
designed at 0 Ns/m, bench damping 1000 Ns/m, road seed 1). The compensator is always designed
on the nominal bench model (the engine's behaviour), so perturbing the simulated bench tests
the design's robustness. Frequency responses and poles come from the composed discrete loop
of :mod:`rrsa_hil.sim.linear` (the very blocks the engine steps).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy.signal as sig

from rrsa_hil.studies.common import (
    DEFAULT_DURATION,
    METRIC_LABELS,
    Log,
    RunTask,
    StudyResult,
    figure,
    fmt,
    md_table,
    pct,
    pmap,
    rel,
    run_task,
    save,
    write_csv,
    write_md,
)

HIL_SCENARIO = 'iso_b_70'
DESIGN = {'compensator.design_damping': 0.0}


def _cfg(overrides: dict[str, Any]) -> Any:
    from rrsa_hil.config import scenario

    return scenario.load(HIL_SCENARIO, {**DESIGN, **overrides})


# --- Bode plots and pole maps -------------------------------------------------------------------

BODE_DAMPINGS = (0.0, 500.0, 1000.0)
COMPENSATED: tuple[tuple[str, dict[str, Any]], ...] = (
    ('inverse, f_cut 250 Hz', {'compensator.kind': 'inverse', 'compensator.f_cut': 250.0}),
    ('inverse, f_cut 500 Hz', {'compensator.kind': 'inverse', 'compensator.f_cut': 500.0}),
    ('model following, Bessel 500 Hz', {'compensator.kind': 'model_following'}),
)
POLE_COMPENSATORS: tuple[tuple[str, float | None], ...] = (
    ('none', None),
    ('inverse', 250.0),
    ('inverse', 500.0),
    ('model_following', None),
)
POLE_DAMPINGS = (0.0, 500.0, 1000.0, 1500.0, 2000.0, 2500.0, 3000.0)
POLE_MU = (40.0, 320.0)
STABILITY_KEYS = ('max_real_part', 'stable', 'dominant_frequency_hz')
#: Frequency band over which the compensated bench is compared with its desired response, Hz.
DESIRED_BAND = 50.0


def bench_response(overrides: dict[str, Any], f_hz: np.ndarray) -> np.ndarray:
    """theta_out / theta_ref of the discrete bench loop (compensator + PID + plant) at f_hz."""
    from rrsa_hil.sim.linear import build_loop

    return build_loop(_cfg(overrides), 'bench').freqresp(f_hz, ['theta_out'])['theta_out']


def desired_response(overrides: dict[str, Any], f_hz: np.ndarray) -> np.ndarray:
    """The response the compensator aims at: (1/(tau s + 1))^4 (inverse) or the Bessel G_des."""
    cfg = _cfg(overrides)
    w = 2.0 * math.pi * np.asarray(f_hz)
    if cfg.controller.kind == 'inverse':
        return 1.0 / (1j * w / (2.0 * math.pi * cfg.controller.f_cut) + 1.0) ** 4
    z, p, k = sig.bessel(4, 2.0 * math.pi * cfg.controller.bessel_frequency, analog=True, norm='phase', output='zpk')
    return sig.freqs_zpk(z, p, k, w)[1]


def stability_task(task: tuple[str, float | None, float]) -> list[dict[str, Any]]:
    """HIL poles over :data:`POLE_DAMPINGS` for one (compensator, f_cut, unsprung mass)."""
    from rrsa_hil.sim.stability import analyse

    kind, f_cut, mu = task
    out = []
    for d in POLE_DAMPINGS:
        ov: dict[str, Any] = {'compensator.kind': kind, 'bench_plant.damping': d, 'quarter_car.unsprung_mass': mu}
        if f_cut is not None:
            ov['compensator.f_cut'] = f_cut
        h = analyse(_cfg(ov))['hil']
        out.append(
            {
                'compensator.kind': kind,
                'compensator.f_cut': f_cut,
                'bench_plant.damping': d,
                'quarter_car.unsprung_mass': mu,
                'max_real_part': h['max_real_part'],
                'stable': h['stable'],
                'dominant_frequency_hz': h['dominant_frequency_hz'],
                'poles': h['poles'],
            }
        )
    return out


def _bandwidth(f: np.ndarray, h: np.ndarray) -> float | None:
    below = np.flatnonzero(np.abs(h) < 10.0 ** (-3.0 / 20.0))
    return float(f[below[0]]) if len(below) else None


def _phase_at(f: np.ndarray, h: np.ndarray, f0: float) -> float:
    ph = np.unwrap(np.angle(h))
    return float(np.degrees(np.interp(f0, f, ph)))


def _bode_axes(axm: Any, axp: Any, f: np.ndarray, h: np.ndarray, label: str, style: str = '-') -> None:
    axm.semilogx(f, 20.0 * np.log10(np.abs(h)), style, label=label)
    axp.semilogx(f, np.degrees(np.unwrap(np.angle(h))), style, label=label)


def _finish_bode(axm: Any, axp: Any, title: str) -> None:
    axm.set_ylabel('|theta_out/theta_ref|, dB')
    axm.set_title(title, fontsize=10)
    axm.axhline(-3.0, color='gray', lw=0.8, ls=':')
    axm.set_ylim(-40.0, 10.0)
    axp.set_ylabel('phase, deg')
    axp.set_xlabel('frequency, Hz')
    axp.set_ylim(-360.0, 45.0)
    for ax in (axm, axp):
        ax.axvline(12.5, color='gray', lw=0.8, ls='--')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=8)


def bode(out: Path, duration: float | None = None, jobs: int = 1, log: Log | None = None) -> StudyResult:
    """Bench and compensated-bench Bode plots, HIL pole maps and stability verdicts, f_cut current."""
    from rrsa_hil.sim.spectral import predict

    log = log or Log('bode')
    duration = DEFAULT_DURATION if duration is None else duration
    res = StudyResult('bode', out)
    f = np.logspace(-1.0, 3.0, 500)
    resp_rows: list[dict[str, Any]] = []
    bench_rows, comp_rows = [], []
    # Bench alone (PID + plant).
    fig, axes = figure(2, 1, (8.0, 7.5), sharex=True)
    for d in BODE_DAMPINGS:
        h = bench_response({'compensator.kind': 'none', 'bench_plant.damping': d}, f)
        _bode_axes(axes[0, 0], axes[1, 0], f, h, f'bench damping {d:g} Ns/m')
        bench_rows.append(
            [
                f'{d:g}',
                fmt(_bandwidth(f, h), 3),
                fmt(_phase_at(f, h, 12.5), 4),
                fmt(20 * math.log10(abs(np.interp(12.5, f, np.abs(h)))), 3),
            ]
        )
        resp_rows += [
            {
                'compensator.kind': 'none',
                'compensator.f_cut': None,
                'bench_plant.damping': d,
                'frequency_hz': fi,
                'magnitude_db': 20 * math.log10(abs(hi)),
                'phase_deg': math.degrees(ph),
            }
            for fi, hi, ph in zip(f, h, np.unwrap(np.angle(h)))
        ]
    _finish_bode(axes[0, 0], axes[1, 0], 'Bench theta_out/theta_ref (PID + plant, no compensator)')
    res.files.append(save(fig, out / 'bode_bench.png'))
    log('bench Bode done')
    # Compensated bench, compensator designed at 0 Ns/m.
    fig, axes = figure(2, len(COMPENSATED), (16.0, 7.5), sharex=True)
    dev: dict[str, dict[float, float]] = {}
    for col, (name, ov) in enumerate(COMPENSATED):
        hd = desired_response(ov, f)
        _bode_axes(axes[0, col], axes[1, col], f, hd, 'desired response', 'k--')
        band = f <= DESIRED_BAND
        for d in BODE_DAMPINGS:
            h = bench_response({**ov, 'bench_plant.damping': d}, f)
            _bode_axes(axes[0, col], axes[1, col], f, h, f'bench damping {d:g} Ns/m')
            err = float(np.max(np.abs(h[band] - hd[band])))
            dev.setdefault(name, {})[d] = err
            comp_rows.append(
                [
                    name,
                    f'{d:g}',
                    fmt(_bandwidth(f, h), 3),
                    fmt(_phase_at(f, h, 12.5), 3),
                    fmt(20 * math.log10(abs(np.interp(12.5, f, np.abs(h)))), 3),
                    fmt(err, 3),
                ]
            )
            resp_rows += [
                {
                    'compensator.kind': ov['compensator.kind'],
                    'compensator.f_cut': ov.get('compensator.f_cut'),
                    'bench_plant.damping': d,
                    'frequency_hz': fi,
                    'magnitude_db': 20 * math.log10(abs(hi)),
                    'phase_deg': math.degrees(ph),
                }
                for fi, hi, ph in zip(f, h, np.unwrap(np.angle(h)))
            ]
        _finish_bode(axes[0, col], axes[1, col], f'Compensated bench: {name}\n(designed at 0 Ns/m)')
    res.files.append(save(fig, out / 'bode_compensated.png'))
    log('compensated-bench Bode done')
    # HIL pole maps.
    tasks = [(k, fc, mu) for mu in POLE_MU for k, fc in POLE_COMPENSATORS]
    grids = pmap(
        stability_task,
        tasks,
        jobs,
        log,
        label=lambda t: f'HIL poles {t[0]}{"" if t[1] is None else f" f_cut {t[1]:g}"} mu {t[2]:g} kg',
    )
    stab = [r for g in grids for r in g]
    from matplotlib import colormaps

    cmap = colormaps['plasma']
    fig, axes = figure(len(POLE_MU), len(POLE_COMPENSATORS), (17.0, 8.5), sharex=True, sharey=True)
    xlim, ylim = (-150.0, 20.0), (0.0, 20.0)
    for (kind, fc, mu), g in zip(tasks, grids):
        ax = axes[POLE_MU.index(mu), POLE_COMPENSATORS.index((kind, fc))]
        hidden = 0
        for r in g:
            p = np.array(r['poles'])
            up = p[p[:, 1] >= 0.0]
            x, y = up[:, 0], up[:, 1] / (2.0 * math.pi)
            vis = (x >= xlim[0]) & (x <= xlim[1]) & (y <= ylim[1])
            hidden += int(np.sum(~vis))
            ax.scatter(
                x[vis],
                y[vis],
                s=26,
                marker='x',
                color=cmap(r['bench_plant.damping'] / 3000.0 * 0.9),
                label=f'{r["bench_plant.damping"]:g} Ns/m' + ('' if r['stable'] else ' (unstable)'),
            )
        unstable = [f'{r["bench_plant.damping"]:g}' for r in g if not r['stable']]
        ax.axvline(0.0, color='red', lw=1.0)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.grid(True, alpha=0.3)
        name = kind + ('' if fc is None else f' f_cut {fc:g} Hz')
        verdict = f'unstable at {", ".join(unstable)} Ns/m' if unstable else 'stable at every damping'
        ax.set_title(f'{name}, mu = {mu:g} kg\n{verdict}; {hidden} poles off view', fontsize=9)
        ax.set_xlabel('real part, 1/s')
        ax.set_ylabel('imaginary part / 2π, Hz')
        ax.legend(fontsize=6.5, loc='upper left', title='bench damping', title_fontsize=7)
    fig.suptitle('HIL loop poles (s = ln z / dt, upper half plane; compensators designed at 0 Ns/m)')
    res.files.append(save(fig, out / 'hil_poles.png'))
    # f_cut 250 vs 500 Hz: Kollmorgen current.
    fc_tasks = [
        RunTask(
            HIL_SCENARIO,
            {**DESIGN, 'compensator.kind': 'inverse', 'compensator.f_cut': fc, 'duration': duration},
            f'HIL iso_b_70 inverse f_cut {fc:g} Hz',
        )
        for fc in (250.0, 500.0)
    ]
    fc_runs = pmap(run_task, fc_tasks, jobs, log, label=lambda t: t.label)
    fc_pred = [predict(_cfg({'compensator.kind': 'inverse', 'compensator.f_cut': fc})) for fc in (250.0, 500.0)]
    i250, i500 = (r['metrics']['kollmorgen_current_rms'] for r in fc_runs)
    p250, p500 = (p['kollmorgen_current_rms'] for p in fc_pred)
    res.files.append(
        write_csv(
            out / 'stability.csv',
            ('compensator.kind', 'compensator.f_cut', 'bench_plant.damping', 'quarter_car.unsprung_mass'),
            stab,
            STABILITY_KEYS,
        )
    )
    res.files.append(
        write_csv(
            out / 'bode.csv',
            ('compensator.kind', 'compensator.f_cut', 'bench_plant.damping', 'frequency_hz'),
            resp_rows,
            ('magnitude_db', 'phase_deg'),
        )
    )
    res.files.append(
        write_csv(
            out / 'fcut_current.csv',
            ('compensator.f_cut',),
            [{'compensator.f_cut': fc, **r['metrics']} for fc, r in zip((250.0, 500.0), fc_runs)],
        )
    )
    srows = [
        [
            r['compensator.kind'],
            '-' if r['compensator.f_cut'] is None else f'{r["compensator.f_cut"]:g}',
            f'{r["bench_plant.damping"]:g}',
            f'{r["quarter_car.unsprung_mass"]:g}',
            f'{r["max_real_part"]:+.3f}',
            'yes' if r['stable'] else 'NO',
            fmt(r['dominant_frequency_hz'], 3),
        ]
        for r in stab
    ]
    sections = [
        (
            'Jeep quarter car, bench model of SPEC section 2, loop at 4 kHz. Responses and poles of the composed '
            'discrete loop (`rrsa_hil.sim.linear`), compensators designed at 0 Ns/m (`compensator.design_damping`).'
        ),
        '## Bench alone (PID + plant), `bode_bench.png`\n\n'
        + md_table(['bench damping, Ns/m', '-3 dB bandwidth, Hz', 'phase at 12.5 Hz, deg', 'gain at 12.5 Hz, dB'], bench_rows),
        f'## Compensated bench, `bode_compensated.png`\n\nmax |H − H_des| for f <= {DESIRED_BAND:g} Hz: distance '
        'from the response the compensator aims at (4th-order low-pass at f_cut, or the Bessel G_des).\n\n'
        + md_table(
            [
                'compensator',
                'bench damping, Ns/m',
                '-3 dB bandwidth, Hz',
                'phase at 12.5 Hz, deg',
                'gain at 12.5 Hz, dB',
                'max abs(H - H_des)',
            ],
            comp_rows,
        ),
        '## HIL stability (`stability.csv`, `hil_poles.png`)\n\n'
        + md_table(
            [
                'compensator',
                'f_cut, Hz',
                'bench damping, Ns/m',
                'mu, kg',
                'max real part, 1/s',
                'stable',
                'dominant frequency, Hz',
            ],
            srows,
        ),
        '## Kollmorgen current: inverse f_cut 250 vs 500 Hz (`fcut_current.csv`)\n\n'
        + md_table(
            ['f_cut, Hz', f'time domain ({duration:g} s), A', 'spectral prediction, A'],
            [
                ['250', fmt(i250, 4), fmt(p250, 4)],
                ['500', fmt(i500, 4), fmt(p500, 4)],
                ['250 vs 500', pct(rel(i250, i500), 1), pct(rel(p250, p500), 1)],
            ],
        )
        + '\n\nSPEC section 5 reports about −28 % for the lab bench.',
    ]
    res.files.append(write_md(out / 'bode.md', 'Bode plots and HIL pole maps', sections))
    res.data.update(
        {
            'stability': stab,
            'deviation': dev,
            'fcut_current': {250.0: i250, 500.0: i500},
            'fcut_current_predicted': {250.0: p250, 500.0: p500},
        }
    )
    unst = [
        f'{r["compensator.kind"]}{"" if r["compensator.f_cut"] is None else "/" + format(r["compensator.f_cut"], "g")}'
        f'@{r["bench_plant.damping"]:g}Ns/m,mu{r["quarter_car.unsprung_mass"]:g}'
        for r in stab
        if not r['stable']
    ]
    res.summary.append(f'bode: {len(stab)} HIL configurations, {len(unst)} unstable: {", ".join(unst) or "none"}')
    res.summary.append(
        f'bode: Kollmorgen current RMS inverse f_cut 250 / 500 Hz: {i250:.2f} / {i500:.2f} A '
        f'({pct(rel(i250, i500), 1)}; spectral {p250:.2f} / {p500:.2f} A, {pct(rel(p250, p500), 1)})'
    )
    res.summary.append(
        'bode: max |H - H_des| (f <= 50 Hz) at bench damping 0/500/1000 Ns/m: '
        + '; '.join(f'{n}: ' + '/'.join(f'{v:.3f}' for v in dv.values()) for n, dv in dev.items())
    )
    return res


# --- robustness ---------------------------------------------------------------------------------

FACTORS: tuple[tuple[str, str], ...] = (
    ('quarter_car.unsprung_mass', 'unsprung mass mu'),
    ('bench_plant.piston_mass', 'piston mass mp'),
    ('bench_plant.piston_viscous', 'piston viscous cp (bench dissipation)'),
    ('bench_plant.rrsa_viscous', 'RRSA viscous ceq (bench dissipation)'),
    # cg is the bench's largest dissipation: 0.01 Nms/rad is 74.9 kNs/m at the piston through (Ap/Dg)^2.
    ('bench_plant.motor_viscous', 'motor viscous cg (bench dissipation)'),
)
ROBUST_KEYS = ('kollmorgen_current_rms', 'comfort_rms', 'tracking_error_nrms', 'load_cell_peak')
SCALES = (0.9, 1.1)


def elasticity(dev: dict[float, float]) -> float:
    """d ln y / d ln x from the deviations at x * 0.9 and x * 1.1 (central difference)."""
    return (math.log1p(dev[1.1]) - math.log1p(dev[0.9])) / (math.log(1.1) - math.log(0.9))


def _nominal(cfg: Any, name: str) -> float:
    node, _, field = name.partition('.')
    return float(getattr(cfg.by_node()[node], field))


def robustness(out: Path, duration: float | None = None, jobs: int = 1, log: Log | None = None) -> StudyResult:
    """One factor at a time, +-10 %, HIL iso_b_70 with inverse compensation, same road seed; the
    Kollmorgen current's deviation also as the spectral expectation (no seed)."""
    from rrsa_hil.config import scenario
    from rrsa_hil.sim.spectral import predict as spectral_predict

    log = log or Log('robustness')
    duration = DEFAULT_DURATION if duration is None else duration
    res = StudyResult('robustness', out)
    base_cfg = _cfg({'compensator.kind': 'inverse'})
    nominal = {name: _nominal(base_cfg, name) for name, _ in FACTORS}
    base = {**DESIGN, 'compensator.kind': 'inverse', 'duration': duration, 'seed': base_cfg.seed}
    tasks = [RunTask(HIL_SCENARIO, base, 'nominal')]
    for name, _ in FACTORS:
        for s in SCALES:
            tasks.append(RunTask(HIL_SCENARIO, {**base, name: nominal[name] * s}, f'{name} x {s:g}'))
    runs = pmap(run_task, tasks, jobs, log, label=lambda t: t.label)
    # The spectral expectation of the same configurations: the deviation without the road seed's luck.
    expected = [
        spectral_predict(scenario.load(t.scenario, dict(t.overrides)), points=6000)['kollmorgen_current_rms'] for t in tasks
    ]
    rows = []
    for t, r in zip(tasks, runs):
        rows.append({**nominal, **{k: v for k, v in t.overrides.items() if k in nominal}, **r['metrics']})
    nom = runs[0]['metrics']
    devs: dict[str, dict[float, dict[str, float | None]]] = {}
    edevs: dict[str, dict[float, float]] = {name: {} for name, _ in FACTORS}
    drows = []
    k = 1
    for name, _ in FACTORS:
        devs[name] = {}
        for s in SCALES:
            m = runs[k]['metrics']
            devs[name][s] = {q: rel(m[q], nom[q]) for q in ROBUST_KEYS}
            edevs[name][s] = (expected[k] - expected[0]) / expected[0]
            k += 1
            drows.append(
                {
                    'parameter': name,
                    'scale': s,
                    'value': nominal[name] * s,
                    **{f'{q}_dev_pct': None if (d := devs[name][s][q]) is None else 100.0 * d for q in ROBUST_KEYS},
                    'kollmorgen_current_rms_expected_dev_pct': 100.0 * edevs[name][s],
                }
            )

    def worst(name: str, q: str = 'kollmorgen_current_rms') -> float:
        return max(abs(devs[name][s][q] or 0.0) for s in SCALES)

    ratios = {
        name: worst('quarter_car.unsprung_mass') / max(worst(name), 1e-12)
        for name, _ in FACTORS
        if name != 'quarter_car.unsprung_mass'
    }
    res.files.append(write_csv(out / 'robustness.csv', tuple(nominal), rows))
    res.files.append(
        write_csv(
            out / 'robustness_deviation.csv',
            ('parameter', 'scale', 'value'),
            drows,
            (*(f'{q}_dev_pct' for q in ROBUST_KEYS), 'kollmorgen_current_rms_expected_dev_pct'),
        )
    )
    fig, axes = figure(1, len(ROBUST_KEYS), (17.0, 5.5))
    x = np.arange(len(FACTORS))
    for ax, q in zip(axes[0], ROBUST_KEYS):
        for off, s, color in ((-0.2, 0.9, 'tab:blue'), (0.2, 1.1, 'tab:red')):
            vals = [100.0 * (devs[n][s][q] or 0.0) for n, _ in FACTORS]
            ax.bar(x + off, vals, 0.4, color=color, label=f'{100 * (s - 1):+.0f} %')
        ax.axhline(0.0, color='black', lw=0.8)
        ax.set_xticks(
            x,
            ['mu\nunsprung\nmass', 'mp\npiston\nmass', 'cp\npiston\nviscous', 'ceq\nRRSA\nviscous', 'cg\nmotor\nviscous'],
            fontsize=8,
        )
        ax.set_xlabel('perturbed parameter (cp, ceq, cg: bench dissipation)')
        ax.set_ylabel(f'relative deviation of {q}, %')
        ax.set_title(METRIC_LABELS[q].split(',')[0], fontsize=10)
        ax.grid(True, axis='y', alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(
        f'Robustness, one factor at a time, HIL ISO-B 70 km/h, inverse compensation (nominal design), '
        f'{duration:g} s, road seed {base_cfg.seed}'
    )
    res.files.append(save(fig, out / 'robustness.png'))
    trows = [['nominal', '-', *[fmt(nom[q], 4) for q in ROBUST_KEYS]]]
    for name, label in FACTORS:
        for s in SCALES:
            trows.append(
                [label, f'{nominal[name] * s:g} ({100 * (s - 1):+.0f} %)', *[pct(devs[name][s][q], 2) for q in ROBUST_KEYS]]
            )
    sections = [
        (
            f'HIL, Jeep, ISO-B 70 km/h, {duration:g} s, road seed {base_cfg.seed} for every run, inverse compensation '
            'f_cut 250 Hz designed at 0 Ns/m on the nominal bench model, bench damping 1000 Ns/m. One factor at a '
            'time by +-10 %; nominal row in absolute values, the others as deviation from nominal.'
        ),
        md_table(['factor', 'value', *ROBUST_KEYS], trows),
        '## Influence on the Kollmorgen current\n\n'
        + md_table(
            [
                'factor',
                'max abs deviation',
                'unsprung mass / factor',
                'expected (spectral) -10 % / +10 %',
                'elasticity d ln I / d ln x',
            ],
            [
                [
                    lab,
                    pct(worst(n), 3),
                    '-' if n not in ratios else f'{ratios[n]:.1f}x',
                    f'{pct(edevs[n][0.9], 2)} / {pct(edevs[n][1.1], 2)}',
                    f'{elasticity(edevs[n]):+.3f}',
                ]
                for n, lab in FACTORS
            ],
        ),
        (
            'The expected deviation comes from the spectral predictor (road PSD and the linearised loop, no road '
            'seed). Scaling behind the unsprung-mass figure: with the nominal bench the current is a rigid reflected '
            'motor inertia (Jm (Ap/Dg)^2, about 3000 kg at the piston) times the piston acceleration, and most of its '
            'variance sits around the wheel hop, where for a white road velocity the acceleration variance scales as '
            f'1/(c mu): elasticity -0.5 (here {elasticity(edevs["quarter_car.unsprung_mass"]):+.2f}). Above the wheel '
            'hop the wheel follows the road as kt zr/(mu w^2): elasticity -1, +11 % / -9 % for -/+10 %. A bench whose '
            'current is dominated by that band (soft oil column) gets there, at the price of the f_cut effect and the '
            'growth rates; the `calibration` study maps that trade-off.'
        ),
    ]
    res.files.append(write_md(out / 'robustness.md', 'Robustness (one factor at a time)', sections))
    res.data.update({'nominal': nom, 'deviation': devs, 'expected_deviation': edevs, 'ratios': ratios, 'rows': rows})
    res.summary.append(
        'robustness: kollmorgen_current_rms deviation for -10 % / +10 %: '
        + '; '.join(
            f'{n.split(".")[1]} {pct(devs[n][0.9]["kollmorgen_current_rms"])} / {pct(devs[n][1.1]["kollmorgen_current_rms"])}'
            for n, _ in FACTORS
        )
    )
    res.summary.append(
        'robustness: unsprung mass effect on Kollmorgen current vs '
        + ', '.join(f'{n.split(".")[1]} {v:.1f}x' for n, v in ratios.items())
    )
    return res


# --- sensor noise and continuous vs discrete ------------------------------------------------------

TRACE_SIGNALS = ('theta_ref', 'theta_out', 'load_cell', 'koll_current')
COMPARE_KEYS = (
    'comfort_rms',
    'road_holding',
    'mean_power_mech',
    'rrsa_current_rms',
    'kollmorgen_current_rms',
    'kollmorgen_saturation_fraction',
    'load_cell_peak',
    'tracking_error_rms',
    'tracking_delay_ms',
    'tracking_error_nrms',
    'tracking_error_peak',
)


def _status(r: dict[str, Any]) -> str:
    if r.get('trip'):
        return f'interlock trip at {r["trip"]["time"]:.3f} s ({r["trip"]["cause"]})'
    if r['diverged']:
        return f'diverged at {r["duration"]:.3f} s'
    return f'ran {r["duration"]:g} s'


def _cases_table(names: Sequence[str], runs: Sequence[dict[str, Any]]) -> str:
    """Metrics of each case and, for the others, the relative difference from the first."""
    ms = [r['metrics'] for r in runs]
    hdr = ['metric', *names, *[f'{n} vs {names[0]}' for n in names[1:]]]
    rows = [[q, *[fmt(m[q], 4) for m in ms], *[pct(rel(m[q], ms[0][q]), 2) for m in ms[1:]]] for q in COMPARE_KEYS]
    rows.append(['run', *[_status(r) for r in runs], *['' for _ in runs[1:]]])
    return md_table(hdr, rows)


def _traces(path: Path, runs: Sequence[dict[str, Any]], names: Sequence[str], title: str, limit: float | None = None) -> Path:
    fig, axes = figure(3, 1, (10.0, 9.0), sharex=True)
    s0 = runs[0]['signals']
    axes[0, 0].plot(s0['t'], np.degrees(s0['theta_ref']), 'k-', lw=1.6, label='theta_ref', zorder=4)
    for i, (r, n, st) in enumerate(zip(runs, names, ('-', '--', ':', '-.'))):
        s = r['signals']
        lab = n + ('' if not r.get('trip') else f' (trip at {r["trip"]["time"]:.2f} s)')
        # The reference case (first) on top, the others underneath and lighter.
        kw = {'lw': 1.3, 'zorder': 3} if i == 0 else {'lw': 0.9, 'alpha': 0.75, 'zorder': 2}
        axes[0, 0].plot(s['t'], np.degrees(s['theta_out']), st, label=f'theta_out, {lab}', **kw)
        axes[1, 0].plot(s['t'], s['load_cell'], st, label=lab, **kw)
        axes[2, 0].plot(s['t'], s['koll_current'], st, label=lab, **kw)
    ref = np.degrees(s0['theta_ref'])
    span = max(float(np.ptp(ref)), 1e-3)
    axes[0, 0].set_ylim(float(np.min(ref)) - span, float(np.max(ref)) + span)
    axes[0, 0].set_ylabel('RRSA rotation, deg')
    axes[1, 0].set_ylabel('load-cell force, N')
    lc = max(float(np.max(np.abs(s0['load_cell']))), 1.0)
    axes[1, 0].set_ylim(-3.0 * lc, 3.0 * lc)
    axes[2, 0].set_ylabel('Kollmorgen current, A')
    if limit is not None:
        for sgn in (-1.0, 1.0):
            axes[2, 0].axhline(sgn * limit, color='red', lw=0.8, ls=':')
        axes[2, 0].set_ylim(-1.1 * limit, 1.1 * limit)
    axes[2, 0].set_xlabel('time, s')
    for ax in axes[:, 0]:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc='upper right')
    fig.suptitle(title)
    return save(fig, path)


NOISE = {'bench_plant.load_cell_noise': 250.0, 'bench_plant.position_noise': 1.5e-3}


def noise(out: Path, duration: float | None = None, jobs: int = 1, log: Log | None = None) -> StudyResult:
    """Sensor-noise test: load cell +-250 N, piston position +-1.5 mm (uniform) vs noiseless."""
    log = log or Log('noise')
    duration = DEFAULT_DURATION if duration is None else duration
    res = StudyResult('noise', out)
    t1 = min(duration, 5.5)
    window = (max(0.0, t1 - 0.5), t1)
    base = {**DESIGN, 'compensator.kind': 'inverse', 'duration': duration}
    cases = (('noiseless', {'bench_plant.load_cell_noise': 0.0, 'bench_plant.position_noise': 0.0}), ('sensor noise', NOISE))
    tasks = [RunTask(HIL_SCENARIO, {**base, **ov}, n, TRACE_SIGNALS, window) for n, ov in cases]
    runs = pmap(run_task, tasks, jobs, log, label=lambda t: t.label)
    names = ('noiseless', 'sensor noise')
    res.files.append(
        write_csv(
            out / 'noise.csv',
            ('bench_plant.load_cell_noise', 'bench_plant.position_noise'),
            [{**ov, **r['metrics']} for (_, ov), r in zip(cases, runs)],
        )
    )
    limit = _cfg({}).controller.current_limit
    res.files.append(
        _traces(
            out / 'noise.png',
            runs,
            names,
            f'Sensor noise (load cell ±250 N, position ±1.5 mm) vs noiseless, HIL ISO-B 70 km/h, {window[0]:g}-{window[1]:g} s',
            limit,
        )
    )
    a, b = runs[0]['metrics'], runs[1]['metrics']
    sections = [
        (
            f'HIL, Jeep, ISO-B 70 km/h, {duration:g} s, road seed 1, inverse compensation f_cut 250 Hz. '
            'Noise: uniform +-250 N on the load cell, +-1.5 mm on the piston position '
            '(`bench_plant.load_cell_noise`, `bench_plant.position_noise`; noise seed fixed).'
        ),
        _cases_table(names, runs),
    ]
    res.files.append(write_md(out / 'noise.md', 'Sensor-noise test', sections))
    res.data.update({'metrics': {'noiseless': a, 'noise': b}})
    res.summary.append(
        'noise: '
        + ', '.join(
            f'{q} {fmt(a[q], 4)} -> {fmt(b[q], 4)} ({pct(rel(b[q], a[q]), 1)})'
            for q in ('kollmorgen_current_rms', 'comfort_rms', 'tracking_error_nrms', 'load_cell_peak')
        )
    )
    return res


INTEGRATIONS: tuple[tuple[str, str], ...] = (
    ('exact', 'continuous (exact ZOH)'),
    ('tustin', 'discrete (Tustin)'),
    ('euler', 'discrete (forward Euler)'),
)


def discrete(out: Path, duration: float | None = None, jobs: int = 1, log: Log | None = None) -> StudyResult:
    """Continuous bench (exact ZOH discretisation) vs discrete plant models (Tustin, forward Euler) at 4 kHz."""
    from rrsa_hil.sim.stability import analyse

    log = log or Log('discrete')
    duration = DEFAULT_DURATION if duration is None else duration
    res = StudyResult('discrete', out)
    base = {**DESIGN, 'compensator.kind': 'inverse', 'duration': duration}
    window = (0.0, min(duration, 2.0))
    tasks = [
        RunTask(HIL_SCENARIO, {**base, 'bench_plant.integration': key}, name, TRACE_SIGNALS, window, 2)
        for key, name in INTEGRATIONS
    ]
    runs = pmap(run_task, tasks, jobs, log, label=lambda t: t.label)
    names = [n for _, n in INTEGRATIONS]
    stab = [analyse(_cfg({**base, 'bench_plant.integration': key})) for key, _ in INTEGRATIONS]
    res.files.append(
        write_csv(
            out / 'discrete.csv',
            ('bench_plant.integration',),
            [{'bench_plant.integration': key, **r['metrics']} for (key, _), r in zip(INTEGRATIONS, runs)],
        )
    )
    limit = _cfg({}).controller.current_limit
    res.files.append(
        _traces(
            out / 'discrete.png',
            runs,
            names,
            f'Bench plant integration at 4 kHz, HIL ISO-B 70 km/h, first {window[1]:g} s',
            limit,
        )
    )
    fig, axes = figure(1, 2, (12.0, 5.0))
    for ax, part in zip(axes[0], ('bench', 'hil')):
        for name, st, mk in zip(names, stab, ('o', '+', 'x')):
            p = np.array(st[part]['poles'])
            p = p[p[:, 1] >= 0.0]
            ax.scatter(p[:, 0], p[:, 1] / (2.0 * math.pi), marker=mk, s=50, label=name)
        ax.axvline(0.0, color='red', lw=1.0)
        ax.set_xlim(-200.0, 60.0)
        ax.set_ylim(0.0, 200.0)
        ax.set_xlabel('real part, 1/s')
        ax.set_ylabel('imaginary part / 2π, Hz')
        ax.set_title(f'{part} poles (s = ln z / dt); the oil mode is near 128 Hz')
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    res.files.append(save(fig, out / 'discrete_poles.png'))
    srows = [
        [
            n,
            f'{st["bench"]["max_real_part"]:+.3f}',
            fmt(st['bench']['stable']),
            f'{st["hil"]["max_real_part"]:+.3f}',
            fmt(st['hil']['stable']),
            _status(r),
        ]
        for n, st, r in zip(names, stab, runs)
    ]
    sections = [
        (
            f'HIL, Jeep, ISO-B 70 km/h, {duration:g} s, road seed 1, inverse compensation f_cut 250 Hz, bench '
            'interlocks armed. `bench_plant.integration`: exact (zero-order-hold discretisation of the '
            'continuous plant, the reference), tustin (trapezoidal) or euler (forward Euler), all at the 4 kHz '
            'loop rate; the controller and compensator are the same in all. A run that trips an interlock '
            'stops there: its metrics cover only the run up to the trip.'
        ),
        '## Linear analysis\n\n'
        + md_table(
            ['plant', 'bench max real part, 1/s', 'bench stable', 'HIL max real part, 1/s', 'HIL stable', 'time run'], srows
        ),
        '## Metrics\n\n' + _cases_table(names, runs),
    ]
    res.files.append(write_md(out / 'discrete.md', 'Continuous vs discrete bench', sections))
    res.data.update(
        {
            'metrics': {k: r['metrics'] for (k, _), r in zip(INTEGRATIONS, runs)},
            'runs': dict(zip((k for k, _ in INTEGRATIONS), runs)),
            'stability': stab,
        }
    )
    a = runs[0]['metrics']
    for (key, _), r, st in zip(INTEGRATIONS[1:], runs[1:], stab[1:]):
        m = r['metrics']
        line = f'discrete {key} vs exact: ' + ', '.join(
            f'{q} {fmt(a[q], 4)} -> {fmt(m[q], 4)} ({pct(rel(m[q], a[q]), 2)})'
            for q in ('kollmorgen_current_rms', 'comfort_rms', 'tracking_error_nrms', 'load_cell_peak')
        )
        if r.get('trip') or r['diverged']:
            line += (
                f'; {_status(r)}, HIL max real part {st["hil"]["max_real_part"]:+.2f} 1/s '
                f'(bench {st["bench"]["max_real_part"]:+.2f} 1/s)'
            )
        res.summary.append(line)
    return res
