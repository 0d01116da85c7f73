"""Bode plots and pole maps of the bench and the compensated bench (Jeep quarter car), HIL
stability verdicts, and the Kollmorgen current at inverse f_cut 250 vs 500 Hz.

Frequency responses and poles come from the composed discrete loop of :mod:`rrsa_hil.sim.linear`
(the very blocks the engine steps); the HIL setting is :mod:`.bench_common`'s. ``bode`` returns a
:class:`BodeResult`, ``render_bode(result, out)`` writes its CSV, PNG and Markdown files.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.signal as sig

from rrsa_hil.analysis.figures import figure, save
from rrsa_hil.output import fmt, pct
from rrsa_hil.sim.linear import build_loop
from rrsa_hil.sim.spectral import predict
from rrsa_hil.sim.stability import analyse
from rrsa_hil.studies.bench_common import DESIGN, HIL_SCENARIO, hil_config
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
    return build_loop(hil_config(overrides), 'bench').freqresp(f_hz, ['theta_out'])['theta_out']


def desired_response(overrides: dict[str, Any], f_hz: np.ndarray) -> np.ndarray:
    """The response the compensator aims at: (1/(tau s + 1))^4 (inverse) or the Bessel G_des."""
    cfg = hil_config(overrides)
    w = 2.0 * math.pi * np.asarray(f_hz)
    if cfg.controller.kind == 'inverse':
        return 1.0 / (1j * w / (2.0 * math.pi * cfg.controller.f_cut) + 1.0) ** 4
    z, p, k = sig.bessel(4, 2.0 * math.pi * cfg.controller.bessel_frequency, analog=True, norm='phase', output='zpk')
    return sig.freqs_zpk(z, p, k, w)[1]


def stability_task(task: tuple[str, float | None, float]) -> list[dict[str, Any]]:
    """HIL poles over :data:`POLE_DAMPINGS` for one (compensator, f_cut, unsprung mass)."""
    kind, f_cut, mu = task
    out = []
    for d in POLE_DAMPINGS:
        ov: dict[str, Any] = {'compensator.kind': kind, 'bench_plant.damping': d, 'quarter_car.unsprung_mass': mu}
        if f_cut is not None:
            ov['compensator.f_cut'] = f_cut
        h = analyse(hil_config(ov))['hil']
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


@dataclass(frozen=True)
class ResponseFigures:
    """Figures of a bench response theta_out / theta_ref: -3 dB bandwidth (None when it never drops
    below), phase and gain at the 12.5 Hz wheel-hop region."""

    bandwidth_hz: float | None
    phase_12_5hz_deg: float
    gain_12_5hz_db: float


def response_figures(f: np.ndarray, h: np.ndarray) -> ResponseFigures:
    """:class:`ResponseFigures` of the response ``h`` at frequencies ``f`` (Hz)."""
    return ResponseFigures(_bandwidth(f, h), _phase_at(f, h, 12.5), 20 * math.log10(abs(np.interp(12.5, f, np.abs(h)))))


def _pole_tasks() -> list[tuple[str, float | None, float]]:
    """(compensator, f_cut, unsprung mass) of each pole map, mu major."""
    return [(k, fc, mu) for mu in POLE_MU for k, fc in POLE_COMPENSATORS]


def _pole_label(t: tuple[str, float | None, float]) -> str:
    return f'HIL poles {t[0]}{"" if t[1] is None else f" f_cut {t[1]:g}"} mu {t[2]:g} kg'


FCUTS = (250.0, 500.0)


@dataclass(frozen=True)
class BodeResult:
    """Bench and compensated-bench responses, HIL stability, f_cut current.

    ``f``: frequencies, Hz; ``bench[d]``: theta_out/theta_ref of the bench alone at damping d Ns/m;
    ``desired[name]`` and ``compensated[name][d]``: each compensator of :data:`COMPENSATED`'s aim and
    achieved response; ``deviation[name][d]``: max |H - H_des| for f <= :data:`DESIRED_BAND`;
    ``stability``: one row per (compensator, f_cut, mu, damping) in :func:`_pole_tasks` order with
    the verdict and the poles (s = ln z / dt, [re, im] rows); ``fcut_metrics[f_cut]``: metrics JSON of
    the time run, ``fcut_predicted[f_cut]``: spectral Kollmorgen current RMS, A.
    """

    duration: float
    f: np.ndarray
    bench: Mapping[float, np.ndarray]
    desired: Mapping[str, np.ndarray]
    compensated: Mapping[str, Mapping[float, np.ndarray]]
    deviation: Mapping[str, Mapping[float, float]]
    stability: Sequence[Mapping[str, Any]]
    fcut_metrics: Mapping[float, Mapping[str, Any]]
    fcut_predicted: Mapping[float, float]

    @property
    def fcut_current(self) -> dict[float, float]:
        """Kollmorgen current RMS of the time runs, A, by f_cut."""
        return {fc: m['kollmorgen_current_rms'] for fc, m in self.fcut_metrics.items()}

    def poles_of(self, kind: str, f_cut: float | None, mu: float) -> list[Mapping[str, Any]]:
        """The stability rows of one pole map (one per bench damping)."""
        return [
            r
            for r in self.stability
            if (r['compensator.kind'], r['compensator.f_cut'], r['quarter_car.unsprung_mass']) == (kind, f_cut, mu)
        ]

    @property
    def summary(self) -> list[str]:
        i250, i500 = (self.fcut_current[fc] for fc in FCUTS)
        p250, p500 = (self.fcut_predicted[fc] for fc in FCUTS)
        unst = [
            f'{r["compensator.kind"]}{"" if r["compensator.f_cut"] is None else "/" + format(r["compensator.f_cut"], "g")}'
            f'@{r["bench_plant.damping"]:g}Ns/m,mu{r["quarter_car.unsprung_mass"]:g}'
            for r in self.stability
            if not r['stable']
        ]
        return [
            f'bode: {len(self.stability)} HIL configurations, {len(unst)} unstable: {", ".join(unst) or "none"}',
            f'bode: Kollmorgen current RMS inverse f_cut 250 / 500 Hz: {i250:.2f} / {i500:.2f} A '
            f'({pct(rel(i250, i500), 1)}; spectral {p250:.2f} / {p500:.2f} A, {pct(rel(p250, p500), 1)})',
            'bode: max |H - H_des| (f <= 50 Hz) at bench damping 0/500/1000 Ns/m: '
            + '; '.join(f'{n}: ' + '/'.join(f'{v:.3f}' for v in dv.values()) for n, dv in self.deviation.items()),
        ]


def bode(duration: float | None = None, jobs: int = 1, log: Log | None = None) -> BodeResult:
    """Bench and compensated-bench responses, HIL poles and stability verdicts, f_cut current."""
    log = log or Log('bode')
    duration = DEFAULT_DURATION if duration is None else duration
    f = np.logspace(-1.0, 3.0, 500)
    # Bench alone (PID + plant).
    bench = {d: bench_response({'compensator.kind': 'none', 'bench_plant.damping': d}, f) for d in BODE_DAMPINGS}
    log('bench Bode done')
    # Compensated bench, compensator designed at 0 Ns/m.
    band = f <= DESIRED_BAND
    desired: dict[str, np.ndarray] = {}
    compensated: dict[str, dict[float, np.ndarray]] = {}
    dev: dict[str, dict[float, float]] = {}
    for name, ov in COMPENSATED:
        hd = desired[name] = desired_response(ov, f)
        compensated[name] = {d: bench_response({**ov, 'bench_plant.damping': d}, f) for d in BODE_DAMPINGS}
        dev[name] = {d: float(np.max(np.abs(h[band] - hd[band]))) for d, h in compensated[name].items()}
    log('compensated-bench Bode done')
    # HIL poles.
    grids = pmap(stability_task, _pole_tasks(), jobs, log, label=_pole_label)
    stab = [r for g in grids for r in g]
    # f_cut 250 vs 500 Hz: Kollmorgen current.
    fc_tasks = [
        RunTask(
            HIL_SCENARIO,
            {**DESIGN, 'compensator.kind': 'inverse', 'compensator.f_cut': fc, 'duration': duration},
            f'HIL iso_b_70 inverse f_cut {fc:g} Hz',
        )
        for fc in FCUTS
    ]
    fc_runs = pmap(run_task, fc_tasks, jobs, log, label=lambda t: t.label)
    fc_pred = {
        fc: predict(hil_config({'compensator.kind': 'inverse', 'compensator.f_cut': fc}))['kollmorgen_current_rms']
        for fc in FCUTS
    }
    return BodeResult(
        duration, f, bench, desired, compensated, dev, stab, {fc: r['metrics'] for fc, r in zip(FCUTS, fc_runs)}, fc_pred
    )


def _response_rows(kind: str, f_cut: float | None, d: float, f: np.ndarray, h: np.ndarray) -> list[dict[str, Any]]:
    """``bode.csv`` rows of one response: magnitude, dB, and unwrapped phase, deg, at each frequency."""
    return [
        {
            'compensator.kind': kind,
            'compensator.f_cut': f_cut,
            'bench_plant.damping': d,
            'frequency_hz': fi,
            'magnitude_db': 20 * math.log10(abs(hi)),
            'phase_deg': math.degrees(ph),
        }
        for fi, hi, ph in zip(f, h, np.unwrap(np.angle(h)))
    ]


def _plot_bench_bode(r: BodeResult, path: Path) -> Path:
    fig, axes = figure(2, 1, (8.0, 7.5), sharex=True)
    for d, h in r.bench.items():
        _bode_axes(axes[0, 0], axes[1, 0], r.f, h, f'bench damping {d:g} Ns/m')
    _finish_bode(axes[0, 0], axes[1, 0], 'Bench theta_out/theta_ref (PID + plant, no compensator)')
    return save(fig, path)


def _plot_compensated_bode(r: BodeResult, path: Path) -> Path:
    fig, axes = figure(2, len(COMPENSATED), (16.0, 7.5), sharex=True)
    for col, (name, _) in enumerate(COMPENSATED):
        _bode_axes(axes[0, col], axes[1, col], r.f, r.desired[name], 'desired response', 'k--')
        for d, h in r.compensated[name].items():
            _bode_axes(axes[0, col], axes[1, col], r.f, h, f'bench damping {d:g} Ns/m')
        _finish_bode(axes[0, col], axes[1, col], f'Compensated bench: {name}\n(designed at 0 Ns/m)')
    return save(fig, path)


def _plot_hil_poles(r: BodeResult, path: Path) -> Path:
    from matplotlib import colormaps  # lazy: matplotlib only when drawing, never in the compute functions

    cmap = colormaps['plasma']
    fig, axes = figure(len(POLE_MU), len(POLE_COMPENSATORS), (17.0, 8.5), sharex=True, sharey=True)
    xlim, ylim = (-150.0, 20.0), (0.0, 20.0)
    for kind, fc, mu in _pole_tasks():
        g = r.poles_of(kind, fc, mu)
        ax = axes[POLE_MU.index(mu), POLE_COMPENSATORS.index((kind, fc))]
        hidden = 0
        for row in g:
            p = np.array(row['poles'])
            up = p[p[:, 1] >= 0.0]
            x, y = up[:, 0], up[:, 1] / (2.0 * math.pi)
            vis = (x >= xlim[0]) & (x <= xlim[1]) & (y <= ylim[1])
            hidden += int(np.sum(~vis))
            ax.scatter(
                x[vis],
                y[vis],
                s=26,
                marker='x',
                color=cmap(row['bench_plant.damping'] / 3000.0 * 0.9),
                label=f'{row["bench_plant.damping"]:g} Ns/m' + ('' if row['stable'] else ' (unstable)'),
            )
        unstable = [f'{row["bench_plant.damping"]:g}' for row in g if not row['stable']]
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
    return save(fig, path)


def _bode_markdown(r: BodeResult, path: Path) -> Path:
    bench_rows = []
    for d, h in r.bench.items():
        rf = response_figures(r.f, h)
        bench_rows.append([f'{d:g}', fmt(rf.bandwidth_hz, 3), fmt(rf.phase_12_5hz_deg, 4), fmt(rf.gain_12_5hz_db, 3)])
    comp_rows = []
    for name, _ in COMPENSATED:
        for d, h in r.compensated[name].items():
            rf = response_figures(r.f, h)
            comp_rows.append(
                [
                    name,
                    f'{d:g}',
                    fmt(rf.bandwidth_hz, 3),
                    fmt(rf.phase_12_5hz_deg, 3),
                    fmt(rf.gain_12_5hz_db, 3),
                    fmt(r.deviation[name][d], 3),
                ]
            )
    srows = [
        [
            s['compensator.kind'],
            '-' if s['compensator.f_cut'] is None else f'{s["compensator.f_cut"]:g}',
            f'{s["bench_plant.damping"]:g}',
            f'{s["quarter_car.unsprung_mass"]:g}',
            f'{s["max_real_part"]:+.3f}',
            'yes' if s['stable'] else 'NO',
            fmt(s['dominant_frequency_hz'], 3),
        ]
        for s in r.stability
    ]
    i250, i500 = (r.fcut_current[fc] for fc in FCUTS)
    p250, p500 = (r.fcut_predicted[fc] for fc in FCUTS)
    sections = [
        (
            'Jeep quarter car, bench model of docs/modelling.md, loop at 4 kHz. Responses and poles of the composed '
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
            ['f_cut, Hz', f'time domain ({r.duration:g} s), A', 'spectral prediction, A'],
            [
                ['250', fmt(i250, 4), fmt(p250, 4)],
                ['500', fmt(i500, 4), fmt(p500, 4)],
                ['250 vs 500', pct(rel(i250, i500), 1), pct(rel(p250, p500), 1)],
            ],
        )
        + '\n\nThe study reports about −28 % for the lab bench.',
    ]
    return write_md(path, 'Bode plots and HIL pole maps', sections)


def render_bode(r: BodeResult, out: Path) -> list[Path]:
    """``bode_bench.png``, ``bode_compensated.png``, ``hil_poles.png``, ``stability.csv``, ``bode.csv``
    (every response, long form), ``fcut_current.csv`` and ``bode.md``."""
    resp_rows = [row for d, h in r.bench.items() for row in _response_rows('none', None, d, r.f, h)]
    for name, ov in COMPENSATED:
        for d, h in r.compensated[name].items():
            resp_rows += _response_rows(ov['compensator.kind'], ov.get('compensator.f_cut'), d, r.f, h)
    return [
        _plot_bench_bode(r, out / 'bode_bench.png'),
        _plot_compensated_bode(r, out / 'bode_compensated.png'),
        _plot_hil_poles(r, out / 'hil_poles.png'),
        write_csv(
            out / 'stability.csv',
            ('compensator.kind', 'compensator.f_cut', 'bench_plant.damping', 'quarter_car.unsprung_mass'),
            r.stability,
            STABILITY_KEYS,
        ),
        write_csv(
            out / 'bode.csv',
            ('compensator.kind', 'compensator.f_cut', 'bench_plant.damping', 'frequency_hz'),
            resp_rows,
            ('magnitude_db', 'phase_deg'),
        ),
        write_csv(
            out / 'fcut_current.csv',
            ('compensator.f_cut',),
            [{'compensator.f_cut': fc, **m} for fc, m in r.fcut_metrics.items()],
        ),
        _bode_markdown(r, out / 'bode.md'),
    ]
