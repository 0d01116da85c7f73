"""``rrsa study NAME --out DIR [--duration S] [--jobs N | --scheduler ADDR]``: the lab's studies (docs/studies.md).

Each study computes a result object (numbers, arrays, rows; no matplotlib), then renders it into
DIR: a CSV (swept parameters by their ``node.parameter`` names, then the metric keys of
:data:`rrsa_hil.sim.metrics.METRIC_KEYS`), PNG figures and a Markdown report; progress goes to
stderr, the result's summary to stdout.

=================  ==========================================================================
study              content
=================  ==========================================================================
skyhook            9 x 9 sky-hook grid (c, c_s), Stelvio ISO-B 70 km/h vehicle mode, ideal and
                   loss-map RRSA: heat maps of comfort, road holding, mean power, efficiency
spring_negation    spring-negation damping sweep c = 0..5000 Ns/m, each metric vs c
comparison         passive / sky-hook / spring negation on ISO-B 70 km/h and the bump sequence
bode               bench and compensated-bench Bode, HIL pole maps and stability verdicts,
                   Kollmorgen current at inverse f_cut 250 vs 500 Hz
robustness         one factor at a time +-10 % (unsprung mass, piston mass, bench dissipation),
                   time domain and spectral expectation
noise              sensor noise (load cell +-250 N, position +-1.5 mm) vs noiseless
discrete           continuous (exact) vs discrete (forward Euler) bench
calibration        bench calibrations (Jm, Ap, V): stability pattern, growth rates, current,
                   f_cut effect and robustness figures for each (spectral, no time runs)
margins            stable region and gain / phase / delay margins per compensator kind over
                   (design damping, bench damping), over the transport delay and over the
                   encoder / load-cell cut-off (linearised loop, no time runs)
following          damping sweep 0..5000 Ns/m, design 0: fixed inverse / model following against
                   scheduled and adaptive (on both bases), damping set at the start and changed
                   mid-run (a staircase); J2, trips, current, delay margin (engine; the graph's
                   staircase through the parameter service: python -m rrsa_hil.tools.following_graph)
all                every study, each into DIR/NAME
=================  ==========================================================================

``--duration`` sets the length of the time-domain runs on random roads (default 30 s, the
study's); the bump sequence always runs its scenario's 6 s. ``--jobs`` worker processes run
independent engine runs in parallel (default: the number of cores); the vehicle grids stay
batched (one engine call per RRSA model). ``--scheduler`` runs those runs on a dask.distributed
cluster instead (:func:`rrsa_hil.studies.common.on_scheduler`); the files are the same.
"""

from __future__ import annotations

import importlib
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rrsa_hil.errors import HilError

if TYPE_CHECKING:
    from rrsa_hil.studies.common import StudyOutcome

#: study name -> module of rrsa_hil.studies holding its compute function of the same name and its
#: ``render_NAME`` (imported on use, so that ``rrsa study --help`` starts without numpy/scipy/matplotlib).
STUDIES: dict[str, str] = {
    'skyhook': 'vehicle',
    'spring_negation': 'vehicle',
    'comparison': 'vehicle',
    'bode': 'bode',
    'robustness': 'robustness',
    'noise': 'noise',
    'discrete': 'discrete',
    'calibration': 'calibration',
    'margins': 'margins',
    'following': 'following',
}


@dataclass(frozen=True)
class Study:
    """A study's two halves: ``compute(duration=, jobs=, log=) -> result`` (no matplotlib) and
    ``render(result, out) -> files`` (CSV, PNG, Markdown)."""

    name: str
    compute: Callable[..., StudyOutcome]
    render: Callable[[Any, Path], list[Path]]


def study(name: str) -> Study:
    """The compute and render functions of study ``name`` (imports its module)."""
    module = importlib.import_module(f'.{STUDIES[name]}', __package__)
    return Study(name, getattr(module, name), getattr(module, f'render_{name}'))


@dataclass(frozen=True)
class StudyRun:
    """One study run by :func:`run_study`: its result object, the files it wrote into ``out`` and
    its wall time, s."""

    name: str
    out: Path
    result: StudyOutcome
    files: list[Path]
    wall_time: float

    @property
    def summary(self) -> list[str]:
        return self.result.summary


class StudyError(HilError):
    """A study cannot run with the given options (exit code 2 from the CLI)."""


def _out_dir(path: Path) -> Path:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        msg = f'cannot create output folder {path}: {exc.strerror or exc}'
        raise StudyError(msg) from None
    return path


def run_study(
    name: str, out: Path, duration: float | None = None, jobs: int | None = None, scheduler: str | None = None
) -> list[StudyRun]:
    """Run study ``name`` (or 'all', each into ``out/NAME``): compute, then render into the folder.

    ``scheduler`` (``tcp://HOST:PORT``): the points run on that dask.distributed scheduler's workers,
    not in ``jobs`` local processes."""
    if duration is not None and (not math.isfinite(duration) or not 0.0 < duration <= 3600.0):
        msg = f'--duration must be in (0, 3600] s, got {duration:g}'
        raise StudyError(msg)
    if jobs is not None and jobs < 1:
        msg = f'--jobs must be at least 1, got {jobs}'
        raise StudyError(msg)
    if jobs is not None and scheduler is not None:
        msg = "--jobs/--workers sets local processes; with --scheduler the cluster's `dask worker --nworkers` does"
        raise StudyError(msg)
    if name != 'all' and name not in STUDIES:
        msg = f'unknown study {name!r}; available: {", ".join(STUDIES)}, all'
        raise StudyError(msg)
    # lazy: common imports numpy and the engine; rrsa study --help needs only the names above
    from rrsa_hil.studies.common import FINISHED, PARTIAL_CSV, PARTIAL_JSON, Log, on_scheduler, write_partial

    jobs = (os.cpu_count() or 1) if jobs is None else jobs
    names = list(STUDIES) if name == 'all' else [name]
    runs: list[StudyRun] = []
    with on_scheduler(scheduler) as cluster:
        for n in names:
            folder = _out_dir(out / n if name == 'all' else out)
            t0 = time.perf_counter()
            log = Log(n)
            log(f'start, output in {folder}, {cluster.describe() if cluster else f"{jobs} worker process(es)"}')
            s = study(n)
            FINISHED.clear()
            try:
                result = s.compute(duration=duration, jobs=jobs, log=log)
                files = s.render(result, folder)
            except KeyboardInterrupt:
                # Ctrl-C: the points finished so far are kept, marked incomplete; the CLI exits 130.
                write_partial(folder, n, 'interrupted (Ctrl-C)')
                done = ', '.join(r.name for r in runs)
                log(
                    f'INTERRUPTED after {time.perf_counter() - t0:.1f} s: study INCOMPLETE; '
                    f'{len(FINISHED.points)} point(s) finished, kept in {folder / PARTIAL_CSV} '
                    f'(and {PARTIAL_JSON})' + (f'; studies complete before it: {done}' if done else '')
                )
                raise
            wall_time = time.perf_counter() - t0
            log(f'done in {wall_time:.1f} s: {", ".join(p.name for p in files)}')
            runs.append(StudyRun(n, folder, result, files, wall_time))
    return runs
