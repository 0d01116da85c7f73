"""Shared machinery of the lab's studies (:mod:`rrsa_hil.studies.registry`): progress, runs, pools, files.

A study is two functions: a compute function (``skyhook(duration=, jobs=, log=)``) that runs the
engine or the linear analyses and returns a frozen result object with named fields (numbers,
arrays, rows; no matplotlib), and ``render_NAME(result, out)`` that writes its CSV (the swept
parameters by their ``node.parameter`` names, then :data:`rrsa_hil.sim.metrics.METRIC_KEYS`),
PNG figures (:mod:`rrsa_hil.analysis.figures`) and Markdown report. Every CSV row carries the
run's ``complete``, ``steps``, ``duration_reached`` and ``trip`` columns (of METRIC_KEYS): a point
that did not complete is marked there, and :func:`pmap` warns of it on stderr. Each result's ``summary``
holds the lines the CLI prints on stdout; progress goes to stderr through :class:`Log`.

The points of :func:`pmap` run in local worker processes, or, inside :func:`on_scheduler`, on a
dask.distributed cluster (``rrsa study NAME --scheduler tcp://HOST:8786``) through
``Client.get_executor(pure=False)``; the results come back in task order either way, so the files
are the same. A point whose worker dies is rerun by the scheduler on another worker (up to the
scheduler's ``distributed.scheduler.allowed-failures`` deaths, default 3); a point lost beyond that
fails the study with a :class:`ClusterError` naming it, never a CSV with a hole.

Ctrl-C (SIGINT to the process group): the worker processes ignore it (:func:`_worker_init`); the
study's process stops its pool at once (the local workers are killed, the cluster's futures
cancelled, nothing waits for a point in progress), and every point finished so far stays in
:data:`FINISHED`, from which :func:`write_partial` writes ``points_done.csv`` and
``incomplete.json``, both marked incomplete (:mod:`rrsa_hil.studies.registry` does it before the
CLI exits 130).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import CancelledError, ProcessPoolExecutor, as_completed
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from rrsa_hil.config import scenario
from rrsa_hil.errors import HilError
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


# --- where the points run: local processes or a dask.distributed cluster ---------------------


class ClusterError(HilError):
    """The points cannot run on the dask.distributed scheduler: it cannot be reached, a worker lacks
    the project, or points were lost with their workers (exit code 2 from the CLI)."""


@dataclass(frozen=True)
class Cluster:
    """The dask.distributed client :func:`pmap` submits to inside :func:`on_scheduler`."""

    address: str
    client: Any  # distributed.Client (typed Any: dask is imported only for --scheduler)

    def describe(self) -> str:
        """Workers and threads now connected, for the progress log."""
        nthreads = self.client.nthreads()
        return f'points on the dask scheduler {self.address} ({len(nthreads)} worker(s), {sum(nthreads.values())} thread(s))'


#: Longest the client's close may take after Ctrl-C, s (the study must end within 1 s).
CLOSE_ON_INTERRUPT_S = 0.5
#: The cluster of the innermost :func:`on_scheduler` block (None: local worker processes).
_cluster: Cluster | None = None


def _silence_cluster_logs() -> None:
    """Drop every logging record from now on: the process is about to exit, and the dask client's
    event-loop thread would log a traceback per pending request. Process-wide on purpose: the client
    configures levels for each of its child loggers (``distributed.client``, ``tornado.application``, ...),
    so no one logger's level or ``disabled`` covers them all; the study's own lines are not logging."""
    logging.disable(logging.CRITICAL)


@contextmanager
def on_scheduler(address: str | None, timeout: float = 10.0) -> Iterator[Cluster | None]:
    """Inside the block, :func:`pmap` runs its points on the dask.distributed scheduler at ``address``
    (``tcp://HOST:PORT``; None: local worker processes as before). Connects within ``timeout`` s."""
    global _cluster
    if address is None:
        yield None
        return
    # lazy: dask.distributed is needed only with --scheduler; rrsa --help and local studies never load it
    from distributed import Client
    from distributed.comm.addressing import get_address_host_port  # lazy: as above

    try:
        get_address_host_port(address)
    except ValueError as exc:
        # checked before Client(): a Client that failed on a bad address hangs 20 s in __del__
        msg = f'--scheduler wants tcp://HOST:PORT, got {address!r}: {exc}'
        raise ClusterError(msg) from None
    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        msg = f'cannot reach the dask scheduler at {address} within {timeout:g} s: {exc}'
        raise ClusterError(msg) from None
    outer = _cluster
    try:
        _cluster = Cluster(address, client)
        yield _cluster
    except KeyboardInterrupt:
        # Ctrl-C: leave the cluster at once (a clean close waits for the scheduler's answers). The
        # points' gathers still pending in the client's event-loop thread then fail with "Stream is
        # closed", which tornado logs with a traceback per point: the study is ending, so silence them.
        _cluster = outer
        _silence_cluster_logs()
        with suppress(Exception):
            client.close(timeout=CLOSE_ON_INTERRUPT_S)
        raise
    finally:
        _cluster = outer
        if client.status not in ('closed', 'closing'):
            client.close()


@dataclass
class Finished:
    """The points a study has finished so far (every :func:`pmap` of it), for an interrupted study's
    files: ``(label, result)`` in the order they finished, and the points of the :func:`pmap` running."""

    points: list[tuple[str, Any]]
    running_total: int = 0

    def clear(self) -> None:
        self.points.clear()
        self.running_total = 0


#: The points finished by the study now running (cleared by :func:`rrsa_hil.studies.registry.run_study`).
FINISHED = Finished([])


def _worker_init() -> None:
    """A worker process ignores Ctrl-C: the study's process stops the pool (a KeyboardInterrupt in
    each worker printed a traceback per worker and the pool waited for the points in progress)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _kill_pool(pool: ProcessPoolExecutor) -> None:
    """Stop ``pool`` now: cancel what has not started, kill the workers of the points in progress.
    ``shutdown`` alone waits for the running points (seconds each); the workers are only reachable
    through the pool's ``_processes`` (CPython's concurrent.futures: pid -> Process)."""
    procs = list(getattr(pool, '_processes', None) or {})
    for pid in procs:
        with suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    pool.shutdown(wait=False, cancel_futures=True)


def pmap(fn: Callable[[Any], Any], tasks: Sequence[Any], jobs: int, log: Log, label: Callable[[Any], str] = str) -> list[Any]:
    """``[fn(t) for t in tasks]`` over ``jobs`` worker processes (or the cluster of :func:`on_scheduler`,
    whatever ``jobs``), a stderr line per finished task; results in task order. Each finished point
    also goes to :data:`FINISHED` (what an interrupted study keeps)."""
    n = len(tasks)
    results: list[Any] = [None] * n
    t0 = time.perf_counter()
    FINISHED.running_total = n
    if _cluster is not None:
        results = _pmap_cluster(_cluster, fn, tasks, log, label, t0)
    elif jobs <= 1 or n <= 1:
        for i, t in enumerate(tasks):
            results[i] = fn(t)
            FINISHED.points.append((label(t), results[i]))
            log(f'{i + 1}/{n} done: {label(t)} ({time.perf_counter() - t0:.1f} s)')
        return results
    else:
        pool = ProcessPoolExecutor(max_workers=min(jobs, n), initializer=_worker_init)
        try:
            futs = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
            for done, fut in enumerate(as_completed(futs), 1):
                i = futs[fut]
                results[i] = fut.result()
                FINISHED.points.append((label(tasks[i]), results[i]))
                log(f'{done}/{n} done: {label(tasks[i])} ({time.perf_counter() - t0:.1f} s)')
        except BaseException:
            _kill_pool(pool)  # Ctrl-C or a failed point: nothing waits for the others
            raise
        pool.shutdown(wait=True)
    for t, r in zip(tasks, results):
        if isinstance(r, dict) and r.get('trip'):
            log(f'WARNING: {label(t)}: {r["trip"]["message"]}')
        elif isinstance(r, dict) and r.get('diverged'):
            log(f'WARNING: {label(t)}: left the physical range after {r.get("duration", 0.0):.3f} s')
    return results


def _pmap_cluster(
    cluster: Cluster, fn: Callable[[Any], Any], tasks: Sequence[Any], log: Log, label: Callable[[Any], str], t0: float
) -> list[Any]:
    """:func:`pmap` on the cluster: every point, or a :class:`ClusterError` naming the lost ones."""
    # lazy: only reached inside on_scheduler, which has imported distributed already
    from distributed import KilledWorker

    n = len(tasks)
    results: list[Any] = [None] * n
    lost: dict[int, str] = {}
    # pure=False: two equal tasks are two points, as in the local pool. A worker's death is not a task
    # error: the scheduler reruns the points it was running elsewhere (allowed-failures), so no retries=.
    pool = cluster.client.get_executor(pure=False)
    futs: dict[Any, int] = {}
    try:
        futs = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
        done = 0
        for fut in as_completed(futs):
            i = futs[fut]
            try:
                results[i] = fut.result()
            except KilledWorker as exc:
                lost[i] = f'its worker died {exc.allowed_failures + 1} time(s)'
            except CancelledError:
                lost[i] = 'cancelled: the connection to the scheduler was lost'
            except ImportError as exc:
                msg = (
                    f'a dask worker of {cluster.address} cannot import the study code ({exc}); '
                    'install the project on every worker host the same way (scripts/setup.sh) and start '
                    '`dask worker` from its .venv'
                )
                raise ClusterError(msg) from None
            else:
                done += 1
                FINISHED.points.append((label(tasks[i]), results[i]))
                log(f'{done}/{n} done: {label(tasks[i])} ({time.perf_counter() - t0:.1f} s)')
                continue
            log(f'LOST: {label(tasks[i])}: {lost[i]}')
    except BaseException:
        # Ctrl-C: the points not finished are cancelled on the scheduler; nothing waits for them
        # (the executor's shutdown(wait=True) would wait for every point submitted).
        for fut in futs:
            fut.cancel()
        pool.shutdown(wait=False)
        raise
    pool.shutdown(wait=True)
    if lost:
        names = '; '.join(f'{label(tasks[i])} ({why})' for i, why in sorted(lost.items()))
        msg = f'{len(lost)} of {n} points lost on the dask cluster at {cluster.address}: {names}'
        raise ClusterError(msg)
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


#: Files of an interrupted study: its finished points, and what it reached.
PARTIAL_CSV = 'points_done.csv'
PARTIAL_JSON = 'incomplete.json'


def _flat(result: Any) -> dict[str, Any]:
    """The scalar fields of one point's result (a run's metrics, steps, trip; a dataclass's numbers)."""
    if isinstance(result, Mapping):
        items: dict[str, Any] = {}
        for k, v in result.items():
            if k == 'metrics' and isinstance(v, Mapping):
                items.update({mk: mv for mk, mv in v.items() if not isinstance(mv, (Mapping, list, tuple, np.ndarray))})
            elif k == 'trip':
                items['trip'] = v
            elif isinstance(v, (int, float, str, bool, np.integer, np.floating, np.bool_)) or v is None:
                items[k] = v
        return items
    if hasattr(result, '__dataclass_fields__'):
        return _flat({k: getattr(result, k) for k in result.__dataclass_fields__})
    if isinstance(result, (int, float, str, bool, np.integer, np.floating)):
        return {'value': result}
    return {}


def write_partial(out: Path, name: str, reason: str, finished: Finished = FINISHED) -> tuple[Path, Path]:
    """The files of study ``name`` interrupted (``reason``) in ``out``: ``points_done.csv`` (one row per
    finished point: ``point``, ``study_complete`` = false, then the point's scalar results) and
    ``incomplete.json`` (``complete: false``, the points done, the reason)."""
    out.mkdir(parents=True, exist_ok=True)
    rows = [{'point': lbl, 'study_complete': False, **_flat(r)} for lbl, r in finished.points]
    cols: list[str] = []
    for r in rows:
        cols += [c for c in r if c not in cols]
    csv_path = out / PARTIAL_CSV
    with open(csv_path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(cols or ['point', 'study_complete'])
        for r in rows:
            w.writerow([_cell(r.get(c)) for c in cols])
    info = {
        'study': name,
        'complete': False,
        'reason': reason,
        'points_done': len(rows),
        'points_of_the_step_running': finished.running_total,
        'points_csv': csv_path.name,
    }
    json_path = out / PARTIAL_JSON
    json_path.write_text(json.dumps(info, indent=1) + '\n')
    return csv_path, json_path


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
