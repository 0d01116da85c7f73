"""Sensor-noise study: load cell +-250 N, piston position +-1.5 mm (uniform) vs noiseless, HIL
time runs on :mod:`.bench_common`'s scenario. ``noise`` returns a :class:`NoiseResult`,
``render_noise(result, out)`` writes its files.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rrsa_hil.output import fmt, pct
from rrsa_hil.studies.bench_common import (
    DESIGN,
    HIL_SCENARIO,
    TRACE_SIGNALS,
    CasesResult,
    cases_table,
    hil_config,
    plot_traces,
)
from rrsa_hil.studies.common import DEFAULT_DURATION, Log, RunTask, pmap, rel, run_task, write_csv, write_md

NOISE = {'bench_plant.load_cell_noise': 250.0, 'bench_plant.position_noise': 1.5e-3}
NOISE_CASES: tuple[tuple[str, dict[str, float]], ...] = (
    ('noiseless', {'bench_plant.load_cell_noise': 0.0, 'bench_plant.position_noise': 0.0}),
    ('sensor noise', NOISE),
)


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
    return NoiseResult(duration, window, tuple(n for n, _ in NOISE_CASES), runs, hil_config({}).controller.current_limit)


def render_noise(r: NoiseResult, out: Path) -> list[Path]:
    """``noise.csv``, ``noise.png`` (traces in the window) and ``noise.md``."""
    w0, w1 = r.window
    sections = [
        (
            f'HIL, Jeep, ISO-B 70 km/h, {r.duration:g} s, road seed 1, inverse compensation f_cut 250 Hz. '
            'Noise: uniform +-250 N on the load cell, +-1.5 mm on the piston position '
            '(`bench_plant.load_cell_noise`, `bench_plant.position_noise`; noise seed fixed).'
        ),
        cases_table(r.names, r.runs),
    ]
    return [
        write_csv(
            out / 'noise.csv',
            ('bench_plant.load_cell_noise', 'bench_plant.position_noise'),
            [{**ov, **run['metrics']} for (_, ov), run in zip(NOISE_CASES, r.runs)],
        ),
        plot_traces(
            out / 'noise.png',
            r.runs,
            r.names,
            f'Sensor noise (load cell ±250 N, position ±1.5 mm) vs noiseless, HIL ISO-B 70 km/h, {w0:g}-{w1:g} s',
            r.current_limit,
        ),
        write_md(out / 'noise.md', 'Sensor-noise test', sections),
    ]
