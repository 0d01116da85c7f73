"""Continuous vs discrete bench: the bench plant integrated exactly (zero-order hold), by Tustin
or by forward Euler at 4 kHz, HIL time runs on :mod:`.bench_common`'s scenario and the linear
analysis of each. ``discrete`` returns a :class:`DiscreteResult`, ``render_discrete(result, out)``
writes its files.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rrsa_hil.analysis.figures import figure, save
from rrsa_hil.output import fmt, pct
from rrsa_hil.sim.stability import analyse
from rrsa_hil.studies.bench_common import (
    DESIGN,
    HIL_SCENARIO,
    TRACE_SIGNALS,
    CasesResult,
    cases_table,
    hil_config,
    plot_traces,
    run_status,
)
from rrsa_hil.studies.common import DEFAULT_DURATION, Log, RunTask, md_table, pmap, rel, run_task, write_csv, write_md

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
                    f'; {run_status(r)}, HIL max real part {st["hil"]["max_real_part"]:+.2f} 1/s '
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
    stab = [analyse(hil_config({**base, 'bench_plant.integration': key})) for key, _ in INTEGRATIONS]
    names = tuple(n for _, n in INTEGRATIONS)
    return DiscreteResult(duration, window, names, runs, hil_config({}).controller.current_limit, stab)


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
            run_status(run),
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
        '## Metrics\n\n' + cases_table(r.names, r.runs),
    ]
    return [
        write_csv(
            out / 'discrete.csv',
            ('bench_plant.integration',),
            [{'bench_plant.integration': key, **run['metrics']} for (key, _), run in zip(INTEGRATIONS, r.runs)],
        ),
        plot_traces(
            out / 'discrete.png',
            r.runs,
            r.names,
            f'Bench plant integration at 4 kHz, HIL ISO-B 70 km/h, first {r.window[1]:g} s',
            r.current_limit,
        ),
        _plot_discrete_poles(r, out / 'discrete_poles.png'),
        write_md(out / 'discrete.md', 'Continuous vs discrete bench', sections),
    ]
