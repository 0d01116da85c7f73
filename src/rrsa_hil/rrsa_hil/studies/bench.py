"""Bench and HIL studies (Jeep quarter car): Bode plots and pole maps, robustness, sensor noise,
continuous vs discrete bench.

The HIL runs start from scenario ``iso_b_70`` (ISO-B 70 km/h, inverse compensation f_cut 250 Hz
designed at 0 Ns/m, bench damping 1000 Ns/m, road seed 1). The compensator is always designed
on the nominal bench model (the engine's behaviour), so perturbing the simulated bench tests
the design's robustness. Frequency responses and poles come from the composed discrete loop
of :mod:`rrsa_hil.sim.linear` (the very blocks the engine steps).

Each study is a compute function returning a frozen result (``bode`` -> :class:`BodeResult`, ...)
and ``render_NAME(result, out)`` writing its CSV, PNG and Markdown files.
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
from rrsa_hil.config import scenario
from rrsa_hil.config.run import RunConfig
from rrsa_hil.output import fmt, pct
from rrsa_hil.sim.linear import build_loop
from rrsa_hil.sim.metrics import METRIC_LABELS
from rrsa_hil.sim.spectral import predict
from rrsa_hil.sim.stability import analyse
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

HIL_SCENARIO = 'iso_b_70'
DESIGN = {'compensator.design_damping': 0.0}


def _cfg(overrides: dict[str, Any]) -> RunConfig:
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
        fc: predict(_cfg({'compensator.kind': 'inverse', 'compensator.f_cut': fc}))['kollmorgen_current_rms'] for fc in FCUTS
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
            ['f_cut, Hz', f'time domain ({r.duration:g} s), A', 'spectral prediction, A'],
            [
                ['250', fmt(i250, 4), fmt(p250, 4)],
                ['500', fmt(i500, 4), fmt(p500, 4)],
                ['250 vs 500', pct(rel(i250, i500), 1), pct(rel(p250, p500), 1)],
            ],
        )
        + '\n\nSPEC section 5 reports about −28 % for the lab bench.',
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


def elasticity(dev: Mapping[float, float]) -> float:
    """d ln y / d ln x from the deviations at x * 0.9 and x * 1.1 (central difference)."""
    return (math.log1p(dev[1.1]) - math.log1p(dev[0.9])) / (math.log(1.1) - math.log(0.9))


def _nominal(cfg: Any, name: str) -> float:
    node, _, field = name.partition('.')
    return float(getattr(cfg.by_node()[node], field))


@dataclass(frozen=True)
class RobustnessResult:
    """One factor at a time, +-10 %: HIL time runs and their spectral expectation.

    ``nominal``: each factor's nominal value; ``metrics``: the metrics JSON of every run, the
    nominal first, then each factor of :data:`FACTORS` at each of :data:`SCALES`; ``expected``: the
    spectral Kollmorgen current RMS (A) of the same configurations; ``deviation[factor][scale][q]``:
    relative change of :data:`ROBUST_KEYS` from the nominal run (None where undefined);
    ``expected_deviation[factor][scale]``: the spectral one of the current; ``ratios[factor]``: the
    unsprung mass's worst current deviation over the factor's; ``rows``: ``robustness.csv``.
    """

    duration: float
    seed: int
    nominal: Mapping[str, float]
    metrics: Sequence[Mapping[str, Any]]
    expected: Sequence[float]
    deviation: Mapping[str, Mapping[float, Mapping[str, float | None]]]
    expected_deviation: Mapping[str, Mapping[float, float]]
    ratios: Mapping[str, float]
    rows: Sequence[Mapping[str, Any]]

    @property
    def nominal_metrics(self) -> Mapping[str, Any]:
        return self.metrics[0]

    def worst(self, name: str, q: str = 'kollmorgen_current_rms') -> float:
        """Largest |relative change| of ``q`` over the scales of factor ``name``."""
        return max(abs(self.deviation[name][s][q] or 0.0) for s in SCALES)

    @property
    def deviation_rows(self) -> list[dict[str, Any]]:
        """``robustness_deviation.csv``: factor, scale, value, the deviations in %, the expected one."""
        out = []
        for name, _ in FACTORS:
            for s in SCALES:
                out.append(
                    {
                        'parameter': name,
                        'scale': s,
                        'value': self.nominal[name] * s,
                        **{f'{q}_dev_pct': None if (d := self.deviation[name][s][q]) is None else 100.0 * d for q in ROBUST_KEYS},
                        'kollmorgen_current_rms_expected_dev_pct': 100.0 * self.expected_deviation[name][s],
                    }
                )
        return out

    @property
    def summary(self) -> list[str]:
        devs = self.deviation
        return [
            'robustness: kollmorgen_current_rms deviation for -10 % / +10 %: '
            + '; '.join(
                f'{n.split(".")[1]} {pct(devs[n][0.9]["kollmorgen_current_rms"])} / {pct(devs[n][1.1]["kollmorgen_current_rms"])}'
                for n, _ in FACTORS
            ),
            'robustness: unsprung mass effect on Kollmorgen current vs '
            + ', '.join(f'{n.split(".")[1]} {v:.1f}x' for n, v in self.ratios.items()),
        ]


def robustness(duration: float | None = None, jobs: int = 1, log: Log | None = None) -> RobustnessResult:
    """One factor at a time, +-10 %, HIL iso_b_70 with inverse compensation, same road seed; the
    Kollmorgen current's deviation also as the spectral expectation (no seed)."""
    log = log or Log('robustness')
    duration = DEFAULT_DURATION if duration is None else duration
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
        float(predict(scenario.load(t.scenario, dict(t.overrides)), points=6000)['kollmorgen_current_rms']) for t in tasks
    ]
    metrics = [r['metrics'] for r in runs]
    rows = [{**nominal, **{k: v for k, v in t.overrides.items() if k in nominal}, **m} for t, m in zip(tasks, metrics)]
    nom = metrics[0]
    devs: dict[str, dict[float, dict[str, float | None]]] = {}
    edevs: dict[str, dict[float, float]] = {name: {} for name, _ in FACTORS}
    k = 1
    for name, _ in FACTORS:
        devs[name] = {}
        for s in SCALES:
            devs[name][s] = {q: rel(metrics[k][q], nom[q]) for q in ROBUST_KEYS}
            edevs[name][s] = (expected[k] - expected[0]) / expected[0]
            k += 1

    def worst(name: str) -> float:
        return max(abs(devs[name][s]['kollmorgen_current_rms'] or 0.0) for s in SCALES)

    ratios = {
        name: worst('quarter_car.unsprung_mass') / max(worst(name), 1e-12)
        for name, _ in FACTORS
        if name != 'quarter_car.unsprung_mass'
    }
    return RobustnessResult(duration, int(base_cfg.seed), nominal, metrics, expected, devs, edevs, ratios, rows)


def render_robustness(r: RobustnessResult, out: Path) -> list[Path]:
    """``robustness.csv`` (every run), ``robustness_deviation.csv``, ``robustness.png`` and ``.md``."""
    files = [
        write_csv(out / 'robustness.csv', tuple(r.nominal), r.rows),
        write_csv(
            out / 'robustness_deviation.csv',
            ('parameter', 'scale', 'value'),
            r.deviation_rows,
            (*(f'{q}_dev_pct' for q in ROBUST_KEYS), 'kollmorgen_current_rms_expected_dev_pct'),
        ),
    ]
    devs, edevs = r.deviation, r.expected_deviation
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
        f'{r.duration:g} s, road seed {r.seed}'
    )
    files.append(save(fig, out / 'robustness.png'))
    nom = r.nominal_metrics
    trows = [['nominal', '-', *[fmt(nom[q], 4) for q in ROBUST_KEYS]]]
    for name, label in FACTORS:
        for s in SCALES:
            trows.append(
                [label, f'{r.nominal[name] * s:g} ({100 * (s - 1):+.0f} %)', *[pct(devs[name][s][q], 2) for q in ROBUST_KEYS]]
            )
    sections = [
        (
            f'HIL, Jeep, ISO-B 70 km/h, {r.duration:g} s, road seed {r.seed} for every run, inverse compensation '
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
                    pct(r.worst(n), 3),
                    '-' if n not in r.ratios else f'{r.ratios[n]:.1f}x',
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
    files.append(write_md(out / 'robustness.md', 'Robustness (one factor at a time)', sections))
    return files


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


def _status(r: Mapping[str, Any]) -> str:
    if r.get('trip'):
        return f'interlock trip at {r["trip"]["time"]:.3f} s ({r["trip"]["cause"]})'
    if r['diverged']:
        return f'diverged at {r["duration"]:.3f} s'
    return f'ran {r["duration"]:g} s'


def _cases_table(names: Sequence[str], runs: Sequence[Mapping[str, Any]]) -> str:
    """Metrics of each case and, for the others, the relative difference from the first."""
    ms = [r['metrics'] for r in runs]
    hdr = ['metric', *names, *[f'{n} vs {names[0]}' for n in names[1:]]]
    rows = [[q, *[fmt(m[q], 4) for m in ms], *[pct(rel(m[q], ms[0][q]), 2) for m in ms[1:]]] for q in COMPARE_KEYS]
    rows.append(['run', *[_status(r) for r in runs], *['' for _ in runs[1:]]])
    return md_table(hdr, rows)


def _traces(path: Path, runs: Sequence[Mapping[str, Any]], names: Sequence[str], title: str, limit: float | None = None) -> Path:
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
NOISE_CASES: tuple[tuple[str, dict[str, float]], ...] = (
    ('noiseless', {'bench_plant.load_cell_noise': 0.0, 'bench_plant.position_noise': 0.0}),
    ('sensor noise', NOISE),
)


@dataclass(frozen=True)
class CasesResult:
    """HIL time runs of a few cases, the first the reference: ``names``; ``runs``: what
    :func:`rrsa_hil.studies.common.run_task` returned for each (metrics, trip, divergence and the
    :data:`TRACE_SIGNALS` in ``window`` (t0, t1), s); ``current_limit``: the Kollmorgen limit, A."""

    duration: float
    window: tuple[float, float]
    names: tuple[str, ...]
    runs: Sequence[Mapping[str, Any]]
    current_limit: float

    @property
    def metrics(self) -> dict[str, Mapping[str, Any]]:
        """The metrics JSON of each case, by name."""
        return {n: r['metrics'] for n, r in zip(self.names, self.runs)}


@dataclass(frozen=True)
class NoiseResult(CasesResult):
    """Noiseless vs sensor noise (:data:`NOISE_CASES`)."""

    @property
    def summary(self) -> list[str]:
        a, b = (r['metrics'] for r in self.runs)
        return [
            'noise: '
            + ', '.join(
                f'{q} {fmt(a[q], 4)} -> {fmt(b[q], 4)} ({pct(rel(b[q], a[q]), 1)})'
                for q in ('kollmorgen_current_rms', 'comfort_rms', 'tracking_error_nrms', 'load_cell_peak')
            )
        ]


def noise(duration: float | None = None, jobs: int = 1, log: Log | None = None) -> NoiseResult:
    """Sensor-noise test: load cell +-250 N, piston position +-1.5 mm (uniform) vs noiseless."""
    log = log or Log('noise')
    duration = DEFAULT_DURATION if duration is None else duration
    t1 = min(duration, 5.5)
    window = (max(0.0, t1 - 0.5), t1)
    base = {**DESIGN, 'compensator.kind': 'inverse', 'duration': duration}
    tasks = [RunTask(HIL_SCENARIO, {**base, **ov}, n, TRACE_SIGNALS, window) for n, ov in NOISE_CASES]
    runs = pmap(run_task, tasks, jobs, log, label=lambda t: t.label)
    return NoiseResult(duration, window, tuple(n for n, _ in NOISE_CASES), runs, _cfg({}).controller.current_limit)


def render_noise(r: NoiseResult, out: Path) -> list[Path]:
    """``noise.csv``, ``noise.png`` (traces in the window) and ``noise.md``."""
    w0, w1 = r.window
    sections = [
        (
            f'HIL, Jeep, ISO-B 70 km/h, {r.duration:g} s, road seed 1, inverse compensation f_cut 250 Hz. '
            'Noise: uniform +-250 N on the load cell, +-1.5 mm on the piston position '
            '(`bench_plant.load_cell_noise`, `bench_plant.position_noise`; noise seed fixed).'
        ),
        _cases_table(r.names, r.runs),
    ]
    return [
        write_csv(
            out / 'noise.csv',
            ('bench_plant.load_cell_noise', 'bench_plant.position_noise'),
            [{**ov, **run['metrics']} for (_, ov), run in zip(NOISE_CASES, r.runs)],
        ),
        _traces(
            out / 'noise.png',
            r.runs,
            r.names,
            f'Sensor noise (load cell ±250 N, position ±1.5 mm) vs noiseless, HIL ISO-B 70 km/h, {w0:g}-{w1:g} s',
            r.current_limit,
        ),
        write_md(out / 'noise.md', 'Sensor-noise test', sections),
    ]


INTEGRATIONS: tuple[tuple[str, str], ...] = (
    ('exact', 'continuous (exact ZOH)'),
    ('tustin', 'discrete (Tustin)'),
    ('euler', 'discrete (forward Euler)'),
)


@dataclass(frozen=True)
class DiscreteResult(CasesResult):
    """Bench plant integrations (:data:`INTEGRATIONS`), exact first; ``stability``: the
    :func:`rrsa_hil.sim.stability.analyse` of each (bench and HIL poles, verdicts)."""

    stability: Sequence[Mapping[str, Any]] = ()

    @property
    def by_integration(self) -> dict[str, Mapping[str, Any]]:
        """The metrics JSON of each ``bench_plant.integration`` value."""
        return {k: r['metrics'] for (k, _), r in zip(INTEGRATIONS, self.runs)}

    @property
    def summary(self) -> list[str]:
        out = []
        a = self.runs[0]['metrics']
        for (key, _), r, st in zip(INTEGRATIONS[1:], self.runs[1:], self.stability[1:]):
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
            out.append(line)
        return out


def discrete(duration: float | None = None, jobs: int = 1, log: Log | None = None) -> DiscreteResult:
    """Continuous bench (exact ZOH discretisation) vs discrete plant models (Tustin, forward Euler) at 4 kHz."""
    log = log or Log('discrete')
    duration = DEFAULT_DURATION if duration is None else duration
    base = {**DESIGN, 'compensator.kind': 'inverse', 'duration': duration}
    window = (0.0, min(duration, 2.0))
    tasks = [
        RunTask(HIL_SCENARIO, {**base, 'bench_plant.integration': key}, name, TRACE_SIGNALS, window, 2)
        for key, name in INTEGRATIONS
    ]
    runs = pmap(run_task, tasks, jobs, log, label=lambda t: t.label)
    stab = [analyse(_cfg({**base, 'bench_plant.integration': key})) for key, _ in INTEGRATIONS]
    names = tuple(n for _, n in INTEGRATIONS)
    return DiscreteResult(duration, window, names, runs, _cfg({}).controller.current_limit, stab)


def _plot_discrete_poles(r: DiscreteResult, path: Path) -> Path:
    fig, axes = figure(1, 2, (12.0, 5.0))
    for ax, part in zip(axes[0], ('bench', 'hil')):
        for name, st, mk in zip(r.names, r.stability, ('o', '+', 'x')):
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
    return save(fig, path)


def render_discrete(r: DiscreteResult, out: Path) -> list[Path]:
    """``discrete.csv``, ``discrete.png`` (traces), ``discrete_poles.png`` and ``discrete.md``."""
    srows = [
        [
            n,
            f'{st["bench"]["max_real_part"]:+.3f}',
            fmt(st['bench']['stable']),
            f'{st["hil"]["max_real_part"]:+.3f}',
            fmt(st['hil']['stable']),
            _status(run),
        ]
        for n, st, run in zip(r.names, r.stability, r.runs)
    ]
    sections = [
        (
            f'HIL, Jeep, ISO-B 70 km/h, {r.duration:g} s, road seed 1, inverse compensation f_cut 250 Hz, bench '
            'interlocks armed. `bench_plant.integration`: exact (zero-order-hold discretisation of the '
            'continuous plant, the reference), tustin (trapezoidal) or euler (forward Euler), all at the 4 kHz '
            'loop rate; the controller and compensator are the same in all. A run that trips an interlock '
            'stops there: its metrics cover only the run up to the trip.'
        ),
        '## Linear analysis\n\n'
        + md_table(
            ['plant', 'bench max real part, 1/s', 'bench stable', 'HIL max real part, 1/s', 'HIL stable', 'time run'], srows
        ),
        '## Metrics\n\n' + _cases_table(r.names, r.runs),
    ]
    return [
        write_csv(
            out / 'discrete.csv',
            ('bench_plant.integration',),
            [{'bench_plant.integration': key, **run['metrics']} for (key, _), run in zip(INTEGRATIONS, r.runs)],
        ),
        _traces(
            out / 'discrete.png',
            r.runs,
            r.names,
            f'Bench plant integration at 4 kHz, HIL ISO-B 70 km/h, first {r.window[1]:g} s',
            r.current_limit,
        ),
        _plot_discrete_poles(r, out / 'discrete_poles.png'),
        write_md(out / 'discrete.md', 'Continuous vs discrete bench', sections),
    ]
