"""Helpers of the tests that start a graph: where ``rrsa`` and the run script are, the tests' ROS
domains, starting a run, and waiting for what a run does (a node's start, step k, a log line).

Every wait has a timeout and fails the test with what it waited for and what it saw last. The
waits follow the run's own progress (the recorder's progress file, the nodes' logs), never the
wall clock: "0.5 s after the start" means nothing on a loaded machine, "step 200 recorded" does.

Imported by the tests (no rclpy at import time); ``test/`` is on ``sys.path`` (test/conftest.py).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

import pytest

from rrsa_hil.bag.runfiles import STATS_FILE
from rrsa_hil.config.scenario import RunConfig
from rrsa_hil.graph.domain import held_domain
from rrsa_hil.graph.run import GraphRun

ROOT = Path(__file__).resolve().parents[1]
#: The interpreter and the CLI of the checkout's venv (beside the running interpreter: the same venv).
PYTHON = str(Path(sys.executable))
RRSA = str(Path(sys.executable).with_name('rrsa'))
#: The run script (what the README's commands call).
RUN_GRAPH = str(ROOT / 'scripts' / 'run_graph.sh')

# ---------------------------------------------------------------------------------- ROS domains
#: Domains of the tests on Fast DDS's default port mapping (the run script picks from 100..199;
#: the default ports end at 232).
TEST_DOMAINS = range(200, 233)
#: Domains of the fault suite (faultkit): above 232, on a port base of their own (faultkit.FASTDDS_XML).
FAULT_DOMAINS = range(248, 255)
#: Seconds a test waits for a free domain while other tests (other checkouts, CI) hold them all.
DOMAIN_WAIT = 300.0


def domain_environ(domain: int) -> dict[str, str]:
    """The environment of a test's ROS processes on ``domain``, localhost discovery only."""
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')


@contextmanager
def held_test_domain() -> Iterator[int]:
    """A domain of :data:`TEST_DOMAINS` held (lock file, as the run script's) for the ``with`` block."""
    with held_domain(TEST_DOMAINS, wait=DOMAIN_WAIT) as dom:
        yield dom


# ---------------------------------------------------------------------------------- a run's files
def stats_file(out: Path) -> Path:
    """The recorder's progress file of the run in ``out`` (rewritten every 0.5 s)."""
    return out / STATS_FILE


def progress(out: Path, key: str = 'steps') -> int | None:
    """``key`` of the recorder's progress file (``steps``: steps taken on every per-step topic;
    ``messages``), None before its first report or on a torn read."""
    try:
        return int(json.loads(stats_file(out).read_text())[key])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def log_text(path: Path) -> str:
    return path.read_text(errors='replace') if path.is_file() else ''


def _tail(text: str, n: int = 1500) -> str:
    return text if len(text) <= n else '...' + text[-n:]


# ---------------------------------------------------------------------------------- waiting
Alive = Callable[[], str | None]


def procs_alive(procs: Sequence[subprocess.Popen[Any]]) -> Alive:
    """For :func:`wait_until`: fails the wait early when one of ``procs`` has ended."""

    def check() -> str | None:
        ended = [p for p in procs if p.poll() is not None]
        if not ended:
            return None
        said = []
        for p in ended:
            err = ''
            if p.stderr is not None:  # a pipe: what it said last (the process is gone, this cannot block)
                with suppress(subprocess.TimeoutExpired, ValueError, OSError):
                    err = _tail(str(p.communicate(timeout=10)[1] or ''), 800)
            said.append(f'{p.args!r} (exit {p.returncode})' + (f': {err}' if err else ''))
        return f'ended meanwhile: {"; ".join(said)}'

    return check


def graph_alive(graph: GraphRun) -> Alive:
    """For :func:`wait_until`: fails the wait early when a process of ``graph`` has ended."""
    return procs_alive([p.popen for p in graph.procs])


def wait_until(
    predicate: Callable[[], bool],
    what: str,
    seen: Callable[[], str],
    timeout: float = 60.0,
    alive: Alive | None = None,
    period: float = 0.05,
) -> None:
    """Until ``predicate()``; after ``timeout`` s (or when ``alive()`` names an ended process) the test
    fails naming ``what`` it waited for and ``seen()``, what it saw last."""
    t0 = time.monotonic()
    while not predicate():
        gone = alive() if alive is not None else None
        if gone is not None:
            pytest.fail(f'waiting for {what}: {gone}; last seen: {seen()}')
        if time.monotonic() - t0 > timeout:
            pytest.fail(f'timed out after {timeout:g} s waiting for {what}; last seen: {seen()}')
        time.sleep(period)


def wait_log(path: Path, text: str, timeout: float = 60.0, alive: Alive | None = None) -> None:
    """Until the log ``path`` contains ``text``."""
    wait_until(
        lambda: text in log_text(path),
        f'{text!r} in {path}',
        lambda: _tail(log_text(path)) or 'no log yet',
        timeout,
        alive,
    )


def wait_started(logs: Path, node: str, log_name: str | None = None, timeout: float = 60.0, alive: Alive | None = None) -> None:
    """Until ``node`` logged that it starts its first step (in its own log in ``logs``, or in
    ``log_name``'s: a composed process)."""
    log = logs / f'{log_name or node}.log'

    def started() -> bool:
        return any(f'[{node}]' in line and ': starting' in line for line in log_text(log).splitlines())

    wait_until(started, f'{node} to start ({log})', lambda: _tail(log_text(log)) or 'no log yet', timeout, alive)


def wait_step(out: Path, k: int, timeout: float = 90.0, alive: Alive | None = None) -> int:
    """Until the recorder of the run in ``out`` has recorded step ``k`` on every per-step topic
    (its progress file, every 0.5 s); the steps it reports then."""
    wait_until(
        lambda: (progress(out) or 0) >= k,
        f'step {k} in {stats_file(out)}',
        lambda: log_text(stats_file(out)) or 'no progress file yet',
        timeout,
        alive,
    )
    return progress(out) or 0


# ---------------------------------------------------------------------------------- running
def start_run(cfg: RunConfig, out: Path, env: dict[str, str], **options: Any) -> GraphRun:
    """A graph run of ``cfg`` into ``out`` on the domain of ``env`` (quiet), for a ``with`` block."""
    return GraphRun(cfg, out, env=env, quiet=True, **options)


def param(env: dict[str, str], *args: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    """``rrsa param ARGS`` on the domain of ``env``."""
    return subprocess.run([RRSA, 'param', *args], env=env, capture_output=True, text=True, timeout=timeout)
