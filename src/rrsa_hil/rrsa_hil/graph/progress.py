"""What a run says about itself while and after it runs: the recorder's progress file, the nodes'
logs (why a node ended), the step-timing sentence and the metrics of the bag."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rrsa_hil.bag.reader import metrics_of, read_run, read_trip
from rrsa_hil.bag.runfiles import LOGS_DIR, STATS_FILE
from rrsa_hil.config.run import RunConfig
from rrsa_hil.graph.plan import COMPOSED, nodes_for
from rrsa_hil.graph.processes import Proc
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import describe

__all__ = ['STATS_FILE', 'bag_metrics', 'describe_exit', 'last_error', 'log_lines', 'recorder_progress', 'timing_line']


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


def bag_metrics(bag: Path, cfg: RunConfig) -> dict[str, Any]:
    """The run's metrics (the JSON the run script prints) computed from its bag."""
    limit = cfg.controller.current_limit if cfg.mode == 'hil' else None
    trip = read_trip(bag) if cfg.mode == 'hil' else None
    return metrics_of(read_run(bag), cfg.quarter_car.static_load, limit, cfg.comfort_weighting, cfg.n_steps, trip)
