"""Robustness study: one factor at a time +-10 % (unsprung mass, piston mass, bench dissipation),
HIL time runs on :mod:`.bench_common`'s scenario and their spectral expectation. ``robustness``
returns a :class:`RobustnessResult`, ``render_robustness(result, out)`` writes its files.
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
from rrsa_hil.output import fmt, pct
from rrsa_hil.sim.metrics import METRIC_LABELS
from rrsa_hil.sim.spectral import predict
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
    base_cfg = hil_config({'compensator.kind': 'inverse'})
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
