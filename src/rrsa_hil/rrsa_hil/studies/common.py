"""Shared machinery of the lab's studies (:mod:`rrsa_hil.studies.registry`): progress, runs, pools, files.

A study is two functions: a compute function (``skyhook(duration=, jobs=, log=)``) that runs the
engine or the linear analyses and returns a frozen result object with named fields (numbers,
arrays, rows; no matplotlib), and ``render_NAME(result, out)`` that writes its CSV (the swept
parameters by their ``node.parameter`` names, then :data:`rrsa_hil.sim.metrics.METRIC_KEYS`),
PNG figures (:mod:`rrsa_hil.analysis.figures`) and Markdown report. Every CSV row carries the
run's ``complete``, ``steps``, ``duration_reached`` and ``trip`` columns (of METRIC_KEYS): a point
that did not complete is marked there, and :func:`pmap` warns of it on stderr. Each result's ``summary``
holds the lines the CLI prints on stdout; progress goes to stderr through :class:`Log`.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from rrsa_hil.config import scenario
from rrsa_hil.sim import engine
from rrsa_hil.sim.metrics import METRIC_KEYS, trip_text

#: Default duration of the random-road runs, s (the study's 30 s).
DEFAULT_DURATION = 30.0


class StudyOutcome(Protocol):
    """What every study's compute function returns: a frozen result with its stdout summary lines."""

    @property
    def summary(self) -> list[str]: ...


class Log:
    """Progress lines on stderr, prefixed with the study's name."""

    def __init__(self, name: str, stream: Any = None, t0: float | None = None) -> None:
        self.name = name
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = time.perf_counter() if t0 is None else t0

    def __call__(self, msg: str) -> None:
        self.stream.write(f'[study {self.name} {time.perf_counter() - self.t0:6.1f} s] {msg}\n')
        self.stream.flush()

    def batch_progress(self, label: str) -> Callable[[int, int], None]:
        """An engine progress callback printing at every quarter of the run."""
        marks: set[int] = set()

        def cb(k: int, n: int) -> None:
            q = int(4 * k / max(n, 1))
            if q not in marks:
                marks.add(q)
                self(f'{label}: {100.0 * k / max(n, 1):3.0f} % of the steps')

        return cb


# --- engine runs in worker processes ------------------------------------------------------------


@dataclass(frozen=True)
class RunTask:
    """One engine run: a scenario with ``node.parameter`` overrides.

    ``keep`` names signals to return, cut to ``window`` (t0, t1 in s) and decimated by ``decimate``.
    """

    scenario: str
    overrides: Mapping[str, Any]
    label: str
    keep: tuple[str, ...] = ()
    window: tuple[float, float] | None = None
    decimate: int = 1


def run_task(task: RunTask) -> dict[str, Any]:
    """Run ``task`` (in a worker process): metrics, steps, divergence, bench interlock trip
    (None or cause/time/message), wall time, kept signals."""
    cfg = scenario.load(task.scenario, dict(task.overrides))
    res = engine.run(cfg)
    out: dict[str, Any] = {
        'metrics': res.metrics,
        'steps': res.steps,
        'diverged': res.diverged,
        'wall_time': res.wall_time,
        'duration': (res.steps - 1) / cfg.fs,
        'signals': {},
        'trip': None,
    }
    trip = getattr(res, 'trip', None)
    if trip is not None:
        out['trip'] = {'cause': trip.cause, 'time': trip.time, 'message': trip.message}
    if task.keep:
        t = res.t
        sel = np.ones(len(t), dtype=bool)
        if task.window is not None:
            sel = (t >= task.window[0]) & (t <= task.window[1])
        idx = np.flatnonzero(sel)[:: max(task.decimate, 1)]
        out['signals'] = {'t': t[idx], **{k: np.asarray(res.signals[k])[idx] for k in task.keep}}
    return out


def pmap(fn: Callable[[Any], Any], tasks: Sequence[Any], jobs: int, log: Log, label: Callable[[Any], str] = str) -> list[Any]:
    """``[fn(t) for t in tasks]`` over ``jobs`` worker processes, a stderr line per finished task."""
    n = len(tasks)
    results: list[Any] = [None] * n
    t0 = time.perf_counter()
    if jobs <= 1 or n <= 1:
        for i, t in enumerate(tasks):
            results[i] = fn(t)
            log(f'{i + 1}/{n} done: {label(t)} ({time.perf_counter() - t0:.1f} s)')
        return results
    with ProcessPoolExecutor(max_workers=min(jobs, n)) as pool:
        futs = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
        for done, fut in enumerate(as_completed(futs), 1):
            i = futs[fut]
            results[i] = fut.result()
            log(f'{done}/{n} done: {label(tasks[i])} ({time.perf_counter() - t0:.1f} s)')
    for t, r in zip(tasks, results):
        if isinstance(r, dict) and r.get('trip'):
            log(f'WARNING: {label(t)}: {r["trip"]["message"]}')
        elif isinstance(r, dict) and r.get('diverged'):
            log(f'WARNING: {label(t)}: left the physical range after {r.get("duration", 0.0):.3f} s')
    return results


# --- files --------------------------------------------------------------------------------------


def _cell(v: Any) -> str:
    if v is None:
        return ''
    if isinstance(v, Mapping):  # the trip of the metrics JSON
        return trip_text(v)
    if isinstance(v, (bool, np.bool_)):
        return 'true' if v else 'false'
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return '' if not math.isfinite(float(v)) else repr(float(v))
    return str(v)


def write_csv(
    path: Path, params: Sequence[str], rows: Iterable[Mapping[str, Any]], metric_keys: Sequence[str] = METRIC_KEYS
) -> Path:
    """CSV with columns ``params`` (node.parameter names) then ``metric_keys``."""
    cols = [*params, *metric_keys]
    with open(path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow([_cell(r.get(c)) for c in cols])
    return path


def read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """(header, rows) of a study CSV."""
    with open(path, newline='') as fh:
        rd = csv.DictReader(fh)
        rows = list(rd)
        return list(rd.fieldnames or []), rows


def md_table(headers: Sequence[str], rows: Sequence[Sequence[str]], bold: Iterable[int] = ()) -> str:
    """A Markdown table; rows whose index is in ``bold`` are set in bold."""
    bset = set(bold)
    lines = ['| ' + ' | '.join(headers) + ' |', '|' + '|'.join('---' for _ in headers) + '|']
    for i, r in enumerate(rows):
        cells = [f'**{c}**' if i in bset and c else c for c in r]
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


#: What every study report says of its comfort figures (the studies run the default weighting).
COMFORT_NOTE = (
    "Comfort figures (comfort_*) use the study's third-order ISO 2631 filter (comfort_weighting = thesis), "
    "with which the study's tables reproduce; ISO 2631-1's Wk is `--set comfort_weighting=iso2631` in "
    '`rrsa simulate` and the run script.'
)


def write_md(path: Path, title: str, sections: Sequence[str]) -> Path:
    path.write_text(f'# {title}\n\n' + '\n\n'.join(s.strip() for s in [*sections, COMFORT_NOTE]) + '\n')
    return path


def rel(x: Any, ref: Any) -> float | None:
    """(x - ref) / ref, or None when either is missing or ref is 0."""
    if x is None or ref is None:
        return None
    x, ref = float(x), float(ref)
    if not (math.isfinite(x) and math.isfinite(ref)) or ref == 0.0:
        return None
    return (x - ref) / ref
