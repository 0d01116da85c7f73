"""What a run says about itself while and after it runs: the recorder's progress file, the nodes'
logs (why a node ended), the step-timing sentence and the metrics of the bag."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from rrsa_hil.bag.io import BagWriter
from rrsa_hil.bag.reader import metrics_of, read_run, read_trip
from rrsa_hil.bag.runfiles import LOGS_DIR, STATS_FILE
from rrsa_hil.config.run import RunConfig
from rrsa_hil.graph.plan import COMPOSED, nodes_for
from rrsa_hil.graph.processes import Proc
from rrsa_hil.sim.metrics import compute_metrics, trip_json
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import describe

__all__ = [
    'STATS_FILE',
    'bag_metrics',
    'describe_exit',
    'empty_bag',
    'empty_metrics',
    'last_error',
    'log_lines',
    'recorder_progress',
    'timing_line',
]


def recorder_progress(out: Path, key: str = 'steps') -> int | None:
    """``key`` of the recorder's progress file of the run in ``out`` (``steps``: steps taken on every
    per-step topic; ``messages``: messages received), None before its first report or on a torn read."""
    try:
        return int(json.loads((out / STATS_FILE).read_text())[key])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def log_lines(out: Path, p: Proc) -> tuple[Path, list[str]]:
    """Process ``p``'s log file in the run folder ``out`` and its lines so far."""
    log = out / LOGS_DIR / f'{p.name}.log'
    p.log.flush()
    return log, log.read_text(errors='replace').splitlines() if log.exists() else []


def last_error(lines: list[str]) -> str:
    """The text of the last ERROR line of a node's log ``lines`` ('' if none)."""
    errors = [line.split(']: ', 1)[-1] for line in lines if line.startswith('[ERROR]')]
    return errors[-1] if errors else ''


def describe_exit(name: str, code: int, log: Path, lines: list[str], mode: str, compose: str | None) -> str:
    """One sentence on why process ``name`` ended with ``code`` (its TRIP or WATCHDOG line when it left
    one); ``log``, ``lines``: its log (:func:`log_lines`); ``mode``, ``compose``: the run's."""
    named = [line for line in lines if line.startswith('[graph] node ')]
    if named:  # a composed process: the node that ended it, in its own words (lockstep.run_nodes)
        return f'{named[0][len("[graph] ") :]} (in the composed process {name}; log {log})'
    if name == COMPOSED:  # killed, or died without a word: every node in it is gone
        inside = [n for n in nodes_for(mode) if n != C.NODE_RECORDER or compose == 'all']
        return f'composed process {name} ({", ".join(inside)}) {describe(code)} (log {log})'
    cause = ''
    for line in lines:
        for tag in ('TRIP:', 'WATCHDOG:'):
            if tag in line:
                cause = line[line.index(tag) :]
    return f'node {name} {describe(code)}' + (f': {cause}' if cause else '') + f' (log {log})'


def timing_line(timing: dict[str, Any]) -> str:
    """The run summary's sentence on the step timing the recorder measured (:func:`read_timing`)."""
    text = (
        f'wall time per step p50 {timing.get("wall_per_step_p50_us", 0):.0f} us, '
        f'p99 {timing.get("wall_per_step_p99_us", 0):.0f} us, max {timing.get("wall_per_step_max_us", 0):.0f} us'
    )
    rate = float(timing.get('rate', 0.0))
    if rate > 0:
        steps = int(timing.get('steps', 0))
        late = int(timing.get('late_steps', 0))
        text += (
            f'; paced at {rate:g} x real time: {late} of {steps} steps late '
            f'({100.0 * float(timing.get("late_fraction", 0.0)):.2f} %; '
            f'{int(timing.get("late_over_period", 0))} by more than a further step), '
            f'latest by {float(timing.get("lateness_max_us", 0.0)):.0f} us'
        )
    return text


def bag_metrics(bag: Path, cfg: RunConfig, interrupted: str | None = None) -> dict[str, Any]:
    """The run's metrics (the JSON the run script prints) computed from its bag; ``interrupted``: the
    cause of a run stopped by a signal (``interrupted (SIGINT)``), its ``trip`` when the bag is incomplete
    and shows no trip of the bench."""
    limit = cfg.controller.current_limit if cfg.mode == 'hil' else None
    trip = read_trip(bag) if cfg.mode == 'hil' else None
    out = metrics_of(read_run(bag), cfg.quarter_car.static_load, limit, cfg.comfort_weighting, cfg.n_steps, trip)
    return _interrupted(out, interrupted)


def _interrupted(out: dict[str, Any], cause: str | None) -> dict[str, Any]:
    """``out`` with ``cause`` as its ``trip`` (at the last step reached) when it is incomplete without one."""
    if cause is not None and out.get('trip') is None and not out.get('complete'):
        out['complete'] = False
        out['trip'] = trip_json(cause, max(int(out['steps']) - 1, 0), float(out['duration_reached']))
    return out


def empty_metrics(cfg: RunConfig | None, cause: str, steps: int = 0) -> dict[str, Any]:
    """The metrics JSON of a run stopped (``cause``) before its first step: 0 steps, not complete.

    ``steps`` > 0: of a run stopped whose bag could not be analysed: no signal metrics, ``steps``
    (and ``duration_reached``) the steps the recorder reported reaching."""
    if cfg is None:  # the scenario was not even loaded
        out = compute_metrics({}, 'hil', float(C.STEP_HZ), 0.0, None, False, expected_steps=1)
    else:
        limit = cfg.controller.current_limit if cfg.mode == 'hil' else None
        out = compute_metrics(
            {}, cfg.mode, float(C.STEP_HZ), cfg.quarter_car.static_load, limit, False, cfg.comfort_weighting, cfg.n_steps
        )
    if steps > 0:
        out['steps'] = steps
        out['duration_reached'] = (steps - 1) / C.STEP_HZ
    return _interrupted(out, cause)


def empty_bag(bag: Path, cfg: RunConfig, storage: str, params_file: Path) -> None:
    """A bag of 0 steps (every topic of the run, no message) with the run's parameters, for a run
    stopped before the recorder made its own: ``rrsa analyze`` then reads it as a run of 0 steps."""
    with BagWriter(bag, storage) as writer:
        for spec in C.topics_for_mode(cfg.mode):
            writer.add_topic(spec.name, spec.type_name)
    if params_file.is_file():
        shutil.copyfile(params_file, bag / 'rrsa_params.yaml')
