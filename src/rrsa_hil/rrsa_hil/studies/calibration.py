"""Bench calibration study: what the garbled bench figures (Jm, Ap, V) do to the HIL figures.

The study leaves three bench values to a reading of the study's garbled units: the motor
inertia Jm, the piston area Ap and the compressed oil volume V. This study sweeps them around
the study's checked reading (4e-4 kg m^2, 9.2e-4 m^2, 1e-4 m^3) and, for each calibration, computes
without any time simulation (linearised loop, road PSD; the compensator designed on that
calibrated bench at 0 Ns/m, as the lab would):

- the study's stability pattern: the bench alone stable; the uncompensated loop unstable
  at 1000 and 2000 Ns/m with mu = 40 kg and stable with mu = 320 kg; inverse (f_cut 250 and
  500 Hz) stable at 1000 and 2000 Ns/m; model following stable from 0 to 3000 Ns/m;
- the uncompensated growth rates (study: about 0.24 and 1.6 1/s), the bench's -3 dB bandwidth
  and phase at 12.5 Hz (about 7 Hz and -115 deg), the oil mode (the study: "around 15 Hz");
- the Kollmorgen current RMS, ISO-B 70 km/h, inverse f_cut 250 Hz, bench at 1000 Ns/m (study:
  about 19 A), and its change from f_cut 500 to 250 Hz (study: about -28 %);
- the robustness figures: worst deviation of that current for +-10 % on each factor of the
  robustness study (the lab asks tens of percent for the unsprung mass, below 1 % for piston
  mass and bench dissipation).

The current is ``G_p^-1 theta_out`` (plant inverse times the measured rotation). The unsprung mass
enters only through the quarter car's rotation: around the wheel hop its contribution scales
as mu^-0.5 (white road velocity, rigid bench inertia), above it as 1/mu (the wheel follows the
road as kt zr / (mu w^2)). A calibration gets near 1/mu (+11 % / -9 %) only when the current is
dominated by the band above the wheel hop up to f_cut, which is also what makes f_cut matter.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rrsa_bench_sim.bench import BenchParams, linear_model
from rrsa_hil.analysis.figures import figure, save
from rrsa_hil.config import scenario
from rrsa_hil.config.run import RunConfig
from rrsa_hil.output import fmt
from rrsa_hil.sim.linear import build_loop
from rrsa_hil.sim.spectral import predict
from rrsa_hil.sim.stability import analyse
from rrsa_hil.studies.bench_common import DESIGN, HIL_SCENARIO
from rrsa_hil.studies.common import Log, md_table, pmap, write_csv, write_md
from rrsa_hil.studies.robustness import FACTORS, SCALES, elasticity

MOTOR_INERTIA = (2e-4, 4e-4, 8e-4)
PISTON_AREA = (4.6e-4, 9.2e-4, 1.84e-3)
OIL_VOLUME = (1e-4, 2.5e-4, 1e-3, 3e-3)
SWEPT = ('bench_plant.motor_inertia', 'bench_plant.piston_area', 'bench_plant.oil_volume')
#: The study's checked reading (docs/modelling.md).
SPEC_READING = {'bench_plant.motor_inertia': 4e-4, 'bench_plant.piston_area': 9.2e-4, 'bench_plant.oil_volume': 1e-4}
#: The study's figures (docs/modelling.md) and the lab's robustness wish the calibration is measured against.
SPEC_TARGETS = {
    'growth_1000_per_s': 0.24,
    'growth_2000_per_s': 1.6,
    'bench_bandwidth_hz': 7.0,
    'bench_phase_12_5hz_deg': -115.0,
    'oil_mode_hz': 15.0,
    'kollmorgen_current_rms': 19.0,
    'fcut_250_vs_500_pct': -28.0,
    'mu_dev_pct': 10.0,
}
SHORT = {
    'quarter_car.unsprung_mass': 'mu',
    'bench_plant.piston_mass': 'mp',
    'bench_plant.piston_viscous': 'cp',
    'bench_plant.rrsa_viscous': 'ceq',
    'bench_plant.motor_viscous': 'cg',
}
KEYS = (
    'oil_mode_hz',
    'bench_stable',
    'bench_bandwidth_hz',
    'bench_phase_12_5hz_deg',
    'growth_1000_per_s',
    'growth_2000_per_s',
    'stable_mu320',
    'stable_compensated',
    'stability_pattern',
    'kollmorgen_current_rms',
    'within_drive_limit',
    'fcut_250_vs_500_pct',
    *(f'{SHORT[n]}_dev_pct' for n, _ in FACTORS),
    'mu_elasticity',
)
#: A Gaussian current with RMS below a third of the 90 A limit saturates < 0.3 % of the time: the
#: linear prediction stands. Above it the real drive saturates and the figures are optimistic.
#: Frequency-grid size of the spectral predictor in the sweep (same RMS as the default to 1e-6).
POINTS = 6000


def oil_mode_hz(bench: BenchParams) -> float:
    """Frequency of the bench plant's highest complex pole pair (the oil column), Hz."""
    ev = np.linalg.eigvals(linear_model(bench.replace(damping=0.0))[0])
    return float(np.max(np.abs(ev.imag))) / (2.0 * math.pi)


def calibration_point(cal: dict[str, float]) -> dict[str, Any]:
    """Every figure of one calibration (``node.parameter`` -> value of :data:`SWEPT`)."""

    def cfg(**ov: Any) -> RunConfig:
        return scenario.load(HIL_SCENARIO, {**cal, **DESIGN, **ov})

    base = cfg()
    design = base.bench  # the compensator is designed on the calibrated bench (at design_damping)
    out: dict[str, Any] = {'oil_mode_hz': oil_mode_hz(design)}
    alone = cfg(**{'compensator.kind': 'none', 'bench_plant.damping': 0.0})
    out['bench_stable'] = bool(analyse(alone, design)['bench']['stable'])
    out['bench_bandwidth_hz'] = out['bench_phase_12_5hz_deg'] = None  # meaningless for an unstable bench
    if out['bench_stable']:
        f = np.logspace(-1.0, 3.0, 4001)
        h = build_loop(alone, 'bench', design).freqresp(f, ['theta_out'])['theta_out']
        mag = np.abs(h) / abs(h[0])
        below = np.flatnonzero(mag < 10.0 ** (-3.0 / 20.0))
        out['bench_bandwidth_hz'] = float(f[below[0]]) if len(below) else None
        out['bench_phase_12_5hz_deg'] = float(np.degrees(np.interp(12.5, f, np.unwrap(np.angle(h)))))

    def growth(**ov: Any) -> float:
        return float(analyse(cfg(**ov), design)['hil']['max_real_part'])

    none = {'compensator.kind': 'none'}
    out['growth_1000_per_s'] = growth(**none, **{'bench_plant.damping': 1000.0})
    out['growth_2000_per_s'] = growth(**none, **{'bench_plant.damping': 2000.0})
    out['stable_mu320'] = all(
        growth(**none, **{'bench_plant.damping': c, 'quarter_car.unsprung_mass': 320.0}) < 0.0 for c in (1000.0, 2000.0)
    )
    comp = [
        growth(**{'compensator.kind': 'inverse', 'compensator.f_cut': fc, 'bench_plant.damping': c})
        for fc in (250.0, 500.0)
        for c in (1000.0, 2000.0)
    ]
    comp += [growth(**{'compensator.kind': 'model_following', 'bench_plant.damping': c}) for c in (0.0, 1000.0, 2000.0, 3000.0)]
    out['stable_compensated'] = max(comp) < 0.0
    out['stability_pattern'] = (
        out['bench_stable']
        and out['growth_1000_per_s'] > 0.0
        and out['growth_2000_per_s'] > 0.0
        and out['stable_mu320']
        and out['stable_compensated']
    )

    def current(**ov: Any) -> float:
        return float(predict(cfg(**ov), design, points=POINTS)['kollmorgen_current_rms'])

    i0 = current()
    out['kollmorgen_current_rms'] = i0
    out['within_drive_limit'] = i0 < base.controller.current_limit / 3.0
    out['fcut_250_vs_500_pct'] = 100.0 * (i0 / current(**{'compensator.f_cut': 500.0}) - 1.0)
    nominal = base.by_node()
    for name, _ in FACTORS:
        node, _, field = name.partition('.')
        x0 = float(getattr(nominal[node], field))
        dev = {s: current(**{name: x0 * s}) / i0 - 1.0 for s in SCALES}
        out[f'{SHORT[name]}_dev_pct'] = 100.0 * max(abs(v) for v in dev.values())
        if name == 'quarter_car.unsprung_mass':
            out['mu_elasticity'] = elasticity(dev)
    return out


def _label(cal: Mapping[str, Any]) -> str:
    return 'Jm {:g}, Ap {:g}, V {:g}'.format(*(cal[k] for k in SWEPT))


@dataclass(frozen=True)
class CalibrationResult:
    """``rows``: one per calibration, the :data:`SWEPT` values then :data:`KEYS` (:func:`calibration_point`)."""

    rows: Sequence[Mapping[str, Any]]

    @property
    def spec(self) -> Mapping[str, Any]:
        """The row of the study's checked reading."""
        return next(r for r in self.rows if all(r[k] == v for k, v in SPEC_READING.items()))

    @property
    def kept(self) -> list[Mapping[str, Any]]:
        """The calibrations keeping the study's stability pattern."""
        return [r for r in self.rows if r['stability_pattern']]

    @property
    def strong(self) -> list[Mapping[str, Any]]:
        """Those of :attr:`kept` with an unsprung-mass effect of at least SPEC_TARGETS['mu_dev_pct']."""
        return [r for r in self.kept if r['mu_dev_pct'] >= SPEC_TARGETS['mu_dev_pct']]

    @property
    def best(self) -> Mapping[str, Any]:
        """Largest unsprung-mass effect among :attr:`kept` (among all when none keeps the pattern)."""
        return max(self.kept or self.rows, key=lambda r: r['mu_dev_pct'])

    @property
    def best_all(self) -> Mapping[str, Any]:
        """Largest unsprung-mass effect over every calibration."""
        return max(self.rows, key=lambda r: r['mu_dev_pct'])

    @property
    def summary(self) -> list[str]:
        best, best_all, spec, strong = self.best, self.best_all, self.spec, self.strong
        return [
            f'calibration: {len(self.rows)} calibrations, {len(self.kept)} keep the stability pattern; largest '
            f'unsprung-mass effect on the Kollmorgen current among them {best["mu_dev_pct"]:.1f} % '
            f'({_label(best)}), {best_all["mu_dev_pct"]:.1f} % over all; study reading '
            f'{spec["mu_dev_pct"]:.1f} %',
            f'calibration: pattern kept and unsprung-mass effect >= {SPEC_TARGETS["mu_dev_pct"]:g} %: '
            f'{len(strong)} calibrations'
            + ('' if not strong else f', f_cut 500 -> 250 Hz {_range(strong, "fcut_250_vs_500_pct")} % (study -28 %)'),
        ]


def _range(rs: Sequence[Mapping[str, Any]], key: str, digits: int = 3) -> str:
    vals = [r[key] for r in rs if r[key] is not None]
    return f'{fmt(min(vals), digits)} .. {fmt(max(vals), digits)}' if vals else '-'


def calibration(
    duration: float | None = None,
    jobs: int = 1,
    log: Log | None = None,
    grid: Sequence[Sequence[float]] = (MOTOR_INERTIA, PISTON_AREA, OIL_VOLUME),
) -> CalibrationResult:
    """Sweep (Jm, Ap, V); ``duration`` is unused (no time simulation)."""
    log = log or Log('calibration')
    cals = [dict(zip(SWEPT, v)) for v in itertools.product(*grid)]
    if SPEC_READING not in cals:
        cals.insert(0, dict(SPEC_READING))
    figs = pmap(calibration_point, cals, jobs, log, label=_label)
    return CalibrationResult([{**c, **r} for c, r in zip(cals, figs)])


def render_calibration(res: CalibrationResult, out: Path) -> list[Path]:
    """``calibration.csv``, ``calibration.png`` and ``calibration.md``."""
    rows, spec, kept, strong, best, best_all = res.rows, res.spec, res.kept, res.strong, res.best, res.best_all
    files = [write_csv(out / 'calibration.csv', SWEPT, rows, KEYS), _plot(out / 'calibration.png', rows, spec)]
    findings = [
        f"- {len(rows)} calibrations, {len(kept)} keep the study's stability pattern, "
        f'{sum(1 for r in kept if r["within_drive_limit"])} of these with a current RMS below a third of the '
        'drive limit (where the linear figures stand).',
        f"- the study's checked reading: unsprung mass {spec['mu_dev_pct']:.2f} %, piston mass {spec['mp_dev_pct']:.2f} %, "
        f'cp {spec["cp_dev_pct"]:.2f} %, ceq {spec["ceq_dev_pct"]:.2f} %, cg {spec["cg_dev_pct"]:.2f} % '
        f'(worst of +-10 %); current {spec["kollmorgen_current_rms"]:.1f} A, f_cut 500 -> 250 Hz '
        f'{spec["fcut_250_vs_500_pct"]:+.1f} %, growth {spec["growth_1000_per_s"]:.2f} / '
        f'{spec["growth_2000_per_s"]:.2f} 1/s.',
        f'- Largest unsprung-mass effect among calibrations keeping the pattern: {best["mu_dev_pct"]:.2f} % '
        f'({_label(best)}, elasticity {best["mu_elasticity"]:+.2f}; 1/mu would be -1, i.e. +11.1 % for -10 %); '
        f'over every calibration {best_all["mu_dev_pct"]:.2f} % ({_label(best_all)}, '
        f'{"pattern kept" if best_all["stability_pattern"] else "pattern broken"}, '
        f'{best_all["kollmorgen_current_rms"]:.0f} A).',
        f'- Calibrations keeping the pattern with an unsprung-mass effect of at least '
        f'{SPEC_TARGETS["mu_dev_pct"]:g} %: {len(strong)}'
        + (
            '.'
            if not strong
            else f'; there f_cut 500 -> 250 Hz changes the current by {_range(strong, "fcut_250_vs_500_pct")} % '
            f'(study about -28 %), the current is {_range(strong, "kollmorgen_current_rms")} A (study about 19 A), '
            f'the growth rates {_range(strong, "growth_1000_per_s")} / {_range(strong, "growth_2000_per_s")} 1/s '
            '(study about 0.24 / 1.6).'
        ),
    ]
    headers = [
        'Jm kg m²',
        'Ap m²',
        'V m³',
        'oil mode Hz',
        'bw Hz',
        'phase 12.5 Hz',
        'growth 1000 / 2000 1/s',
        'pattern',
        'I_koll A',
        'f_cut 250 vs 500',
        'mu',
        'mp',
        'cp',
        'ceq',
        'cg',
    ]
    table = [
        [
            f'{r[SWEPT[0]]:g}',
            f'{r[SWEPT[1]]:g}',
            f'{r[SWEPT[2]]:g}',
            fmt(r['oil_mode_hz'], 3),
            fmt(r['bench_bandwidth_hz'], 3) if r['bench_stable'] else 'unstable',
            '-' if r['bench_phase_12_5hz_deg'] is None else f'{r["bench_phase_12_5hz_deg"]:.0f}°',
            f'{r["growth_1000_per_s"]:.2f} / {r["growth_2000_per_s"]:.2f}',
            'yes' if r['stability_pattern'] else 'no',
            fmt(r['kollmorgen_current_rms'], 3) + ('' if r['within_drive_limit'] else ' *'),
            f'{r["fcut_250_vs_500_pct"]:+.1f} %',
            *(f'{r[f"{SHORT[n]}_dev_pct"]:.2f} %' for n, _ in FACTORS),
        ]
        for r in sorted(rows, key=lambda r: -r['mu_dev_pct'])
    ]
    sections = [
        (
            "Bench calibrations (Jm, Ap, V) around the study's checked reading, each with the compensator designed "
            'on that bench at 0 Ns/m. Figures from the linearised loop and the ISO-B 70 km/h road PSD (no time '
            'simulation). Current: Kollmorgen RMS, inverse f_cut 250 Hz, bench at 1000 Ns/m. mu, mp, cp, ceq, cg: '
            'worst |relative change| of that current for -10 % / +10 % on the unsprung mass, piston mass, piston '
            "viscous, RRSA viscous and motor viscous coefficient. Pattern: the study's stability pattern kept "
            '(uncompensated unstable at 1000 and 2000 Ns/m with mu 40 kg, stable with 320 kg; inverse 250/500 Hz '
            'stable at 1000 and 2000 Ns/m; model following stable 0..3000 Ns/m; the bench alone stable). '
            '* after the current: RMS above a third of the 90 A limit, the drive would saturate and the linear '
            'figures are optimistic. Sorted by the unsprung-mass effect.'
        ),
        '## Findings\n\n' + '\n'.join(findings),
        md_table(headers, table),
    ]
    files.append(write_md(out / 'calibration.md', 'Bench calibration (Jm, Ap, V)', sections))
    return files


def _plot(path: Path, rows: Sequence[Mapping[str, Any]], spec: Mapping[str, Any]) -> Path:
    from matplotlib.colors import LogNorm  # lazy: matplotlib only when drawing, never in the compute functions

    fig, axes = figure(1, 3, (17.0, 5.5))
    oil = np.array([r['oil_mode_hz'] for r in rows])
    norm = LogNorm(vmin=float(oil.min()), vmax=float(oil.max()))
    mu = np.array([r['mu_dev_pct'] for r in rows])
    kept = np.array([bool(r['stability_pattern']) for r in rows])
    panels = (
        ('fcut_250_vs_500_pct', 'Kollmorgen current, f_cut 500 → 250 Hz, %', 'linear'),
        ('growth_1000_per_s', 'uncompensated growth rate at 1000 Ns/m, 1/s', 'symlog'),
        ('kollmorgen_current_rms', 'Kollmorgen current RMS (inverse 250 Hz, 1000 Ns/m), A', 'linear'),
    )
    sc = None
    for ax, (key, xlabel, xscale) in zip(axes[0], panels):
        x = np.array([r[key] for r in rows], dtype=float)
        sc = ax.scatter(x[kept], mu[kept], c=oil[kept], norm=norm, cmap='viridis', s=45, label='stability pattern kept')
        ax.scatter(x[~kept], mu[~kept], facecolors='none', edgecolors='gray', s=45, label='pattern broken')
        ax.scatter(
            [spec[key]],
            [spec['mu_dev_pct']],
            marker='*',
            s=260,
            facecolors='none',
            edgecolors='red',
            linewidths=1.5,
            label="the study's checked reading",
        )
        ax.axvline(SPEC_TARGETS[key], color='red', ls='--', lw=1.0, label=f'study: {SPEC_TARGETS[key]:g}')
        ax.axhline(SPEC_TARGETS['mu_dev_pct'], color='black', ls=':', lw=1.0, label='10 % (the lab: "tens of %")')
        ax.set_xscale(xscale)
        ax.set_xlabel(xlabel)
        ax.set_ylabel('unsprung mass ±10 %: worst change of the current, %')
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    if sc is not None:
        fig.colorbar(sc, ax=axes[0].tolist(), label='oil mode, Hz')
    fig.suptitle(
        'Bench calibration (Jm, Ap, V): unsprung-mass sensitivity of the Kollmorgen current vs the '
        'study figures it trades against (HIL ISO-B 70 km/h, spectral)'
    )
    return save(fig, path)
