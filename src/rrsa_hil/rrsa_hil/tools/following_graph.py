"""The damping staircase in the node graph, through the parameter service (docs/studies.md).

``python -m rrsa_hil.tools.following_graph --out DIR [--variants NAME ...] [--levels 0,1000,...] [--segment S]``

For each variant of :data:`rrsa_hil.studies.following.VARIANTS` (designed at 0 Ns/m) one graph run
(a process per node, :class:`~rrsa_hil.graph.run.GraphRun`) of ``len(levels) * segment`` simulated
seconds, the bench starting at ``levels[0]``, while a third process raises ``bench_plant.damping``
to each next level with ``rrsa param set /bench_plant damping V`` (what ``ros2 param set`` does).
A level is set when the recorder's progress (:data:`~rrsa_hil.bag.runfiles.STATS_FILE`, every 0.5 s) reaches its
step, ahead by the simulated time the previous ``rrsa param set`` took (it starts rclpy and finds
the node: about a second of wall time); ``--interval S`` sets them at fixed wall-clock intervals
instead. The damping acts from the step bench_plant applied it (the bag's /bench/damping events).

Then, from the bag: the damping events (step, value), J2 per segment (its first ``--skip`` s left
out), the interlock trip, and the engine replay of the same run with those steps as
:class:`~rrsa_hil.sim.engine.ParamChange`: the largest relative difference over the loop signals
(equal to 1e-9 is the contract). ``reference_j2``: J2 over the same window of the variant's fixed
design at its design point (engine). Files: ``following_graph.csv``, ``.png``, ``.md`` in DIR and
each run's folder in ``DIR/runs/VARIANT`` (replaced when run again). Progress on stderr, a summary
on stdout; exit code 0 when every run completed and equals its replay, 1 otherwise, 2 for bad options.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rrsa_hil.analysis.figures import figure, save
from rrsa_hil.bag.reader import read_run, read_trip
from rrsa_hil.config.run import RunConfig
from rrsa_hil.errors import HilError
from rrsa_hil.graph.progress import recorder_progress
from rrsa_hil.graph.run import GraphRun
from rrsa_hil.sim import engine
from rrsa_hil.sim.engine import LOOP_SIGNALS_HIL, ParamChange
from rrsa_hil.studies import following as fol
from rrsa_hil.studies.common import Log, md_table, write_csv, write_md
from rrsa_msgs_py import contract as C

#: Defaults: ~6 levels of ~1.5 s simulated (the graph runs at ~0.27 x real time in processes mode).
LEVELS = (0.0, 1000.0, 2000.0, 3000.0, 4000.0, 5000.0)
SEGMENT = 1.5
#: Signals compared with the engine replay.
COMPARED = (*LOOP_SIGNALS_HIL, 'theta_target', 'damping')
EQUAL = 1e-9
KEYS = (*fol.KEYS, 'event_step', 'engine_max_rel_diff')


class FollowingGraphError(HilError):
    """The staircase cannot run with the given options (exit code 2)."""


@dataclass(frozen=True)
class ParamSet:
    """One ``rrsa param set`` of the staircase: the value, the recorded step when it was started and
    when it returned, its wall time (s) and exit code, and what it printed."""

    value: float
    step_before: int
    step_after: int
    wall_time: float
    returncode: int
    output: str


@dataclass(frozen=True)
class GraphStaircase:
    """One variant's graph run: exit code and message, the damping events of its bag (step, value,
    previous), its segment rows, trip, the engine replay's largest relative difference, and the sets."""

    variant: str
    code: int
    message: str
    events: list[tuple[int, float, float]]
    rows: list[dict[str, Any]]
    trip: dict[str, Any] | None
    max_rel_diff: float
    sets: list[ParamSet]
    wall_time: float
    steps: int
    n_steps: int
    fs: float
    out: Path

    @property
    def values(self) -> list[float]:
        return [v for _, v, _ in self.events]

    @property
    def equal(self) -> bool:
        return self.max_rel_diff <= EQUAL


def param(env: Mapping[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    """``rrsa param ARGS...`` on the run's domain (a process of its own)."""
    cmd = [sys.executable, '-m', 'rrsa_hil.cli.main', 'param', *args]
    try:
        return subprocess.run(cmd, env=dict(env), capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        # A set that never answered is a failed set of the staircase (its run is then not ok), not a crash.
        return subprocess.CompletedProcess(cmd, 124, '', f'rrsa param {" ".join(args)}: no answer within 60 s')


def param_set(env: Mapping[str, str], value: float) -> subprocess.CompletedProcess[str]:
    """``rrsa param set /bench_plant damping VALUE``."""
    return param(env, 'set', f'/{C.NODE_BENCH_PLANT}', 'damping', repr(float(value)))


def max_rel_diff(a: Mapping[str, np.ndarray], g: Mapping[str, np.ndarray], names: Sequence[str] = COMPARED) -> float:
    """Largest |graph - engine| / max |engine| over ``names`` (inf when a length differs)."""
    worst = 0.0
    for n in names:
        if n not in a or n not in g:
            continue
        x, y = np.asarray(a[n], dtype=float), np.asarray(g[n], dtype=float)
        if x.shape != y.shape:
            return math.inf
        scale = float(np.max(np.abs(x))) if x.size else 0.0
        d = float(np.max(np.abs(x - y))) if x.size else 0.0
        worst = max(worst, d / scale if scale > 0.0 else d)
    return worst


def _run_staircase(
    graph: GraphRun, levels: Sequence[float], segment: float, interval: float | None, log: Log, name: str
) -> list[ParamSet]:
    """Set each next level during the run (see the module docstring for when)."""
    cfg = graph.cfg
    sets: list[ParamSet] = []
    t0 = time.monotonic()
    limit = max(600.0, 40.0 * cfg.duration)
    # Steps a call takes to land, to start the next set that much earlier: first from a get (the same
    # start-up and discovery), then from each set. Measured once the loop runs.
    before = 0
    while before == 0 and time.monotonic() - t0 < limit:
        rec = graph.recorder
        if rec is not None and rec.popen.poll() is not None:
            log(f'{name}: the run ended before its first step was recorded')
            return sets
        before = recorder_progress(graph.out) or 0
        time.sleep(0.05)
    got = param(graph.env, 'get', f'/{C.NODE_BENCH_PLANT}', 'damping')
    lead = max((recorder_progress(graph.out) or 0) - before, 0)
    log(f'{name}: rrsa param get took {lead} steps ({got.stdout.strip() or got.stderr.strip()})')
    for i, v in enumerate(levels):
        if i == 0:
            continue
        target = round(i * segment * cfg.fs)
        while True:
            rec = graph.recorder
            if rec is not None and rec.popen.poll() is not None:
                log(f'{name}: the run ended before level {v:g} Ns/m was set')
                return sets
            if time.monotonic() - t0 > limit:
                return sets
            now = recorder_progress(graph.out) or 0
            if (interval is not None and time.monotonic() - t0 >= i * interval) or (interval is None and now >= target - lead):
                break
            time.sleep(0.05)
        w0 = time.monotonic()
        done = param_set(graph.env, v)
        after = recorder_progress(graph.out) or now
        lead = max(after - now, 0)
        out = (done.stdout + done.stderr).strip()
        sets.append(ParamSet(float(v), now, after, time.monotonic() - w0, done.returncode, out))
        log(f'{name}: set damping {v:g} Ns/m at recorded step {now} ({time.monotonic() - w0:.2f} s): {out or done.returncode}')
    return sets


def graph_staircase(
    v: fol.Variant,
    levels: Sequence[float],
    segment: float,
    out: Path,
    skip: float = fol.SKIP,
    interval: float | None = None,
    env: Mapping[str, str] | None = None,
    log: Log | None = None,
) -> GraphStaircase:
    """One variant's graph run with the staircase; its bag read back and replayed in the engine."""
    log = log or Log('following_graph')
    cfg: RunConfig = fol.midrun_config(v, levels, segment)
    t0 = time.perf_counter()
    with GraphRun(cfg, out, env=dict(os.environ if env is None else env), quiet=True, force=True) as graph:
        log(f'{v.name}: graph started on ROS domain {graph.env.get("ROS_DOMAIN_ID")}, {cfg.duration:g} s simulated')
        sets = _run_staircase(graph, levels, segment, interval, log, v.name)
        code, message = graph.wait(timeout=max(600.0, 40.0 * cfg.duration))
    wall = time.perf_counter() - t0
    log(f'{v.name}: graph run {"complete" if code == 0 else "ended: " + message} ({wall:.1f} s wall)')
    bag = read_run(graph.bag)
    trip = read_trip(graph.bag)
    events = list(bag.damping_events)
    changes = [ParamChange(k, fol.DAMPING, float(val)) for k, val, _ in events[1:]]
    replay = engine.run(cfg, changes)
    diff = max_rel_diff(replay.signals, bag.signals)
    ref = fol.reference_run(v, cfg.duration)
    seg = fol.segment_rows(
        bag.signals, [(k, val) for k, val, _ in events], cfg.fs, skip, cfg.controller.current_limit, trip, ref.signals
    )
    base = {k: x for k, x in v.overrides(levels[0]).items() if k != fol.DAMPING}
    rows = [
        {'sweep': 'graph', 'variant': v.name, **base, **r, 'event_step': events[r['segment']][0], 'engine_max_rel_diff': diff}
        for r in seg
    ]
    steps = len(bag.signals['theta_ref']) if 'theta_ref' in bag.signals else 0
    log(f'{v.name}: damping events {[(k, val) for k, val, _ in events]}, engine replay max relative difference {diff:.2e}')
    return GraphStaircase(v.name, code, message, events, rows, trip, diff, sets, wall, steps, cfg.n_steps, cfg.fs, out)


@dataclass(frozen=True)
class GraphSweepResult:
    runs: list[GraphStaircase]
    levels: tuple[float, ...]
    segment: float
    skip: float
    wall_time: float

    @property
    def ok(self) -> bool:
        return all(r.code == 0 and r.equal and r.values == list(self.levels) for r in self.runs)

    @property
    def summary(self) -> list[str]:
        lines = []
        for r in self.runs:
            j2 = ' '.join(fol.fmt_num(x['tracking_error_nrms']) for x in r.rows)
            ref = ' '.join(fol.fmt_num(x['reference_j2']) for x in r.rows)
            lines.append(
                f'following_graph: {r.variant}: {"complete" if r.code == 0 else r.message}; damping events '
                f'{", ".join(f"{v:g}@{k}" for k, v, _ in r.events)}; J2 per segment {j2} % (design point, same window: {ref}); '
                f'{"no trip" if r.trip is None else "TRIP " + str(r.trip.get("cause"))}; '
                f'{segment_claim(r)[0]}/{len(r.rows)} segments <= the design point; engine replay max relative '
                f'difference {r.max_rel_diff:.2e} ({"equal" if r.equal else "NOT EQUAL"} to {EQUAL:g}); {r.wall_time:.0f} s wall'
            )
        lines.append(
            f'following_graph: {len(self.runs)} graph run(s) in {self.wall_time:.0f} s wall; '
            + ('all equal to the engine' if self.ok else 'NOT all complete / equal / at the expected levels')
        )
        return lines


def graph_sweep(
    out: Path,
    variants: Sequence[fol.Variant] = fol.VARIANTS,
    levels: Sequence[float] = LEVELS,
    segment: float = SEGMENT,
    skip: float = fol.SKIP,
    interval: float | None = None,
    env: Mapping[str, str] | None = None,
    log: Log | None = None,
) -> GraphSweepResult:
    """One graph staircase per variant, each into ``out/runs/NAME``."""
    log = log or Log('following_graph')
    levels = tuple(float(c) for c in levels)
    if len(levels) < 2:
        msg = f'the staircase needs at least two levels, got {list(levels)}'
        raise FollowingGraphError(msg)
    if not (math.isfinite(segment) and segment > skip + 0.05):
        msg = f'--segment must exceed --skip ({skip:g} s) by 0.05 s at least, got {segment:g}'
        raise FollowingGraphError(msg)
    t0 = time.perf_counter()
    runs = []
    for i, v in enumerate(variants):
        log(f'{i + 1}/{len(variants)}: {v.name}, staircase {"/".join(f"{c:g}" for c in levels)} Ns/m, {segment:g} s per level')
        runs.append(graph_staircase(v, levels, segment, out / 'runs' / _slug(v.name), skip, interval, env, log))
    return GraphSweepResult(runs, levels, segment, skip, time.perf_counter() - t0)


def segment_claim(r: GraphStaircase) -> tuple[int, int, float]:
    """(segments with J2 <= the base design's at its design point over the same window, segments, worst ratio)."""
    ratios = [
        float(x['tracking_error_nrms']) / float(x['reference_j2'])
        for x in r.rows
        if x['tracking_error_nrms'] is not None and x['reference_j2']
    ]
    return sum(1 for q in ratios if q <= 1.0), len(r.rows), max(ratios, default=math.nan)


def _slug(name: str) -> str:
    return name.replace('(', '_').replace(')', '').replace(' ', '_')


def render(res: GraphSweepResult, out: Path) -> list[Path]:
    """``following_graph.csv``, ``.png`` and ``.md`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    rows = [x for r in res.runs for x in r.rows]
    files = [write_csv(out / 'following_graph.csv', fol.PARAMS, rows, KEYS), _plot(out / 'following_graph.png', res)]
    names = [r.variant for r in res.runs]
    n_seg = max((len(r.rows) for r in res.runs), default=0)
    table = []
    for i in range(n_seg):
        cells = []
        for r in res.runs:
            x = next((x for x in r.rows if x['segment'] == i), None)
            cells.append(
                'not reached'
                if x is None
                else f'{fol.fmt_num(x["tracking_error_nrms"])} / {fol.fmt_num(x["reference_j2"])} @ {x["event_step"]}'
                + (' TRIP' if x['tripped'] else '')
            )
        table.append([f'{res.levels[i]:g}' if i < len(res.levels) else '?', *cells])
    claims = []
    for r in res.runs:
        ok, n, worst = segment_claim(r)
        claims.append(f'{r.variant} {ok}/{n} (worst x{fol.fmt_num(worst)})')
    runs_table = [
        [
            r.variant,
            'complete' if r.code == 0 else r.message,
            ', '.join(f'{v:g} @ {k}' for k, v, _ in r.events),
            'none' if r.trip is None else f'{r.trip.get("cause")} at t = {float(r.trip.get("time", math.nan)):.3f} s',
            f'{r.max_rel_diff:.2e}',
            f'{r.wall_time:.0f}',
            f'{r.steps / r.fs / max(r.wall_time, 1e-9):.2f}' if r.steps else '-',
        ]
        for r in res.runs
    ]
    sections = [
        f'The node graph (a process per node), every design at {fol.DESIGN_DAMPING:g} Ns/m, the bench starting at '
        f'{res.levels[0]:g} Ns/m; a third process raises bench_plant.damping with `rrsa param set /bench_plant damping V` '
        f'to {", ".join(f"{c:g}" for c in res.levels[1:])} Ns/m, about {res.segment:g} s of simulated time apart. '
        f'J2 per segment (from the step the damping acted, without its first {res.skip:g} s), from the bag; the engine '
        "replays the run with the bag's damping events as ParamChange steps.",
        '## Runs\n\n'
        + md_table(
            [
                'variant',
                'run',
                'damping events (Ns/m @ step)',
                'trip',
                'engine replay max rel. diff',
                'wall time, s',
                'simulated s per wall s (incl. start, stop)',
            ],
            runs_table,
        ),
        '## J2, %, per segment (graph)\n\nEach cell: J2 of the segment / J2 of the base design at its design point '
        '(bench 0 Ns/m all along, engine) over the same window @ the step the level acted from (the windows differ from '
        "run to run: each run's sets land where they land).\n\n"
        + md_table(['bench damping, Ns/m', *names], table)
        + '\n\nSegments with J2 at or below the design point over the same window: '
        + '; '.join(claims)
        + '.',
    ]
    files.append(
        write_md(out / 'following_graph.md', 'Compensation that follows the damping: the staircase in the graph', sections)
    )
    return files


def _plot(path: Path, res: GraphSweepResult) -> Path:
    fig, axes = figure(1, 3, (19.0, 5.5), grid=0.3)
    ax, axr, axd = axes[0]
    for r in res.runs:
        c = fol.COLOURS.get(r.variant)
        x = [row[fol.DAMPING] for row in r.rows]
        j2 = [np.nan if row['tracking_error_nrms'] is None else row['tracking_error_nrms'] for row in r.rows]
        ref = [np.nan if row['reference_j2'] is None else row['reference_j2'] for row in r.rows]
        ax.plot(x, j2, 'x-', ms=8, mew=2, color=c, label=f'{r.variant} (graph)')
        axr.plot(x, np.array(j2) / np.array(ref), 'x-', ms=8, mew=2, color=c, label=r.variant)
        ks = [k for k, _, _ in r.events] + [r.steps]
        vs = [v for _, v, _ in r.events]
        axd.step(np.array(ks) / r.fs, [*vs, vs[-1]] if vs else [], where='post', color=c, label=r.variant)
    ax.set_xlabel('bench damping of the segment, Ns/m')
    ax.set_ylabel('J2 (tracking error NRMS), %')
    ax.set_ylim(bottom=0.0)
    ax.set_title('J2 per segment, damping raised through the parameter service')
    ax.legend(fontsize=7)
    axr.axhline(1.0, color='black', lw=0.8)
    axr.set_yscale('log')
    axr.set_xlabel('bench damping of the segment, Ns/m')
    axr.set_ylabel('J2 / J2 of the base design at its design point (same window)')
    axr.set_title('relative to the fixed design at its design point')
    axr.legend(fontsize=7)
    axd.set_xlabel('simulated time, s')
    axd.set_ylabel('bench damping (bag /bench/damping), Ns/m')
    axd.set_title('damping events as recorded')
    axd.legend(fontsize=7)
    fig.suptitle('Damping staircase in the node graph (processes mode)')
    return save(fig, path)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='python -m rrsa_hil.tools.following_graph', description=__doc__.split('\n')[0])
    p.add_argument('--out', required=True, help='output folder (created)')
    p.add_argument('--variants', nargs='+', default=[v.name for v in fol.VARIANTS], choices=[v.name for v in fol.VARIANTS],
                   metavar='NAME', help='variants to run (default: all six)')  # fmt: skip
    p.add_argument(
        '--levels', default=','.join(f'{c:g}' for c in LEVELS), help='bench dampings of the staircase, Ns/m, comma-separated'
    )
    p.add_argument('--segment', type=float, default=SEGMENT, help='simulated time per level, s (default %(default)s)')
    p.add_argument(
        '--skip', type=float, default=fol.SKIP, help='start of each segment left out of its J2, s (default %(default)s)'
    )
    p.add_argument('--interval', type=float, default=None, help='set the levels at this fixed wall-clock interval, s, instead')
    return p


def main(argv: Sequence[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    log = Log('following_graph')
    try:
        levels = tuple(float(x) for x in a.levels.split(',') if x.strip())
    except ValueError:
        sys.stderr.write(f'following_graph: error: --levels wants numbers separated by commas, got {a.levels!r}\n')
        return 2
    out = Path(a.out)
    try:
        res = graph_sweep(out, [fol.variant(n) for n in a.variants], levels, a.segment, a.skip, a.interval, log=log)
        files = render(res, out)
    except HilError as exc:
        sys.stderr.write(f'following_graph: error: {exc}\n')
        return 2
    log(f'done in {res.wall_time:.1f} s: {", ".join(p.name for p in files)}')
    for line in res.summary:
        print(line)
    return 0 if res.ok else 1


if __name__ == '__main__':
    sys.exit(main())
