"""A run ends well whatever moment a stop signal comes: SIGINT, SIGTERM or SIGHUP, once or twice in a
row, during start-up (before step 0), mid-run or at the run's end (after the last step, while the bag
closes), in the three process layouts (a process per node, ``--compose loop``, ``--compose all``).

Each moment is drawn at random (seeded: the seed and every moment are printed, ``RRSA_INTERRUPT_SEED``
replays a run of this test; ``RRSA_INTERRUPT_MOMENTS`` sets how many per layout). For every moment:

* every process of the run is gone soon after the signal (measured from the signal until no child
  of the launcher is left: :data:`STOP_BOUND_S`), and the recorder closed the bag itself (no repair);
* the exit code is 130 (:attr:`ExitCode.INTERRUPTED`) for a run the signal cut short; 0 only for a
  run whose bag holds every step (the signal came after the last one);
* no traceback on the launcher's stderr or in any node's log;
* the bag reads (``rrsa analyze``'s :func:`rrsa_hil.analysis.run.load`) with the same steps as the
  metrics JSON, the last line of stdout: ``complete`` false, ``steps``, ``duration_reached`` and
  ``trip.cause`` ``interrupted (SIGx)`` (the first signal), and the launcher's summary line gives the
  same steps and time reached.

The launcher runs in a session of its own and the test signals its process group (as a terminal's
Ctrl-C does); SIGINT and SIGHUP are reset to their defaults in it, as a job started in the background
from a non-interactive shell (pytest's own, maybe) inherits SIGINT ignored.
"""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import contextlib

import faultkit as fk

from rrsa_hil.analysis.run import load as analyze
from rrsa_hil.bag.runfiles import STATS_FILE
from rrsa_msgs_py.exit_codes import ExitCode

#: Bound on the time from the signal to every process of the run gone, s: the target itself. On the
#: lab's loaded 2-core PC (6 other jobs running) the worst measured was 0.52 s (a process per node, SIGTERM mid-run).
STOP_BOUND_S = 1.0
#: Simulated seconds of each run: short, so that the test's ~30 runs stay within a few minutes.
DURATION_S = 0.5
N_STEPS = int(round(DURATION_S * 4000)) + 1
MODES = {'node': (), 'loop': ('--compose', 'loop'), 'all': ('--compose', 'all')}
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
PHASES = ('startup', 'mid', 'end')


def _seed() -> int:
    raw = os.environ.get('RRSA_INTERRUPT_SEED', '')
    return int(raw) if raw.strip().isdigit() else random.SystemRandom().randrange(1_000_000)


SEED = _seed()


@dataclass(frozen=True)
class Moment:
    """When and how a run is interrupted: ``phase`` (what the test waits for), ``delay`` s after it,
    ``sig`` and, for a double signal, ``again`` s between the two."""

    phase: str
    delay: float
    sig: signal.Signals
    again: float | None

    def __str__(self) -> str:
        twice = f' twice ({self.again:.3f} s apart)' if self.again is not None else ''
        return f'{self.sig.name}{twice} {self.delay:.3f} s after {self.phase}'


def moments(mode: str, n: int) -> list[Moment]:
    """``n`` moments for ``mode``, from the seed: every phase, every signal, single and double."""
    rng = random.Random(f'{SEED}-{mode}')
    phases = [PHASES[i % 3] for i in range(n)]
    sigs = [SIGNALS[i % 3] for i in range(n)]
    rng.shuffle(sigs)
    out = []
    for i, phase in enumerate(phases):
        hi = {'startup': 4.0, 'mid': 0.3, 'end': 0.3}[phase]
        again = rng.uniform(0.01, 0.5) if i % 2 else None
        out.append(Moment(phase, rng.uniform(0.0, hi), sigs[i], again))
    return out


def _reset_stop_signals() -> None:
    """In the launcher's child before exec: SIGINT and SIGHUP handled, not inherited as ignored."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)


def children(pid: int) -> set[int]:
    """Live (not zombie) children of ``pid`` (``/proc/PID/task/*/children``)."""
    found: set[int] = set()
    try:
        tasks = os.listdir(f'/proc/{pid}/task')
    except OSError:
        return found
    for tid in tasks:
        with contextlib.suppress(OSError):
            found.update(int(c) for c in Path(f'/proc/{pid}/task/{tid}/children').read_text().split())
    return {c for c in found if _alive(c)}


def _alive(pid: int) -> bool:
    try:
        stat = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return False
    return stat[stat.rfind(')') + 2] != 'Z'


def _catches(pid: int, sig: signal.Signals) -> bool:
    """Whether ``pid`` has a handler for ``sig`` (``SigCgt`` of ``/proc/PID/status``). Start-up counts
    from there: before it (the interpreter's own start, ~0.1 s on a loaded PC) no code of the launcher
    runs, and the signal's default action ends it with no word (exit -15), as it ends any program."""
    try:
        status = Path(f'/proc/{pid}/status').read_text()
    except OSError:
        return True  # gone: the signal finds nothing to stop
    caught = next((ln.split()[1] for ln in status.splitlines() if ln.startswith('SigCgt:')), '0')
    return bool(int(caught, 16) >> (int(sig) - 1) & 1)


def _logs_have(out: Path, text: str) -> bool:
    return any(text in p.read_text(errors='replace') for p in (out / 'logs').glob('*.log'))


def _steps_running(out: Path) -> bool:
    try:
        return int(json.loads((out / STATS_FILE).read_text()).get('steps', 0)) > 0
    except (OSError, ValueError):
        return False


@dataclass
class Outcome:
    code: int
    stdout: str
    stderr: str
    stop_s: float
    #: False: the launcher had ended before the signal (a run complete, nothing to interrupt).
    delivered: bool


def interrupt(out: Path, mode: str, m: Moment, env: dict[str, str]) -> Outcome:
    """One run of ``mode`` into ``out``, interrupted at ``m``."""
    cmd = [fk.PYTHON, '-P', '-m', 'rrsa_hil.graph.cli', 'iso_b_70', '--duration', str(DURATION_S), '--no-plots']
    cmd += [*MODES[mode], '--out', str(out)]
    proc = subprocess.Popen(
        cmd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=_reset_stop_signals,
    )
    try:
        ready = {
            'startup': lambda: _catches(proc.pid, m.sig),
            'mid': lambda: _steps_running(out),
            'end': lambda: _logs_have(out, 'bag closed'),
        }[m.phase]
        deadline = time.monotonic() + 120.0
        while not ready() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(m.delay)
        seen: set[int] = children(proc.pid)
        t_sig = time.monotonic()
        try:
            os.killpg(proc.pid, m.sig)
        except ProcessLookupError:  # the launcher is gone already
            stdout, stderr = proc.communicate(timeout=120)
            return Outcome(proc.returncode, stdout, stderr, 0.0, delivered=False)
        second_due = None if m.again is None else t_sig + m.again
        stop_s: float | None = None
        while True:
            now = time.monotonic()
            if second_due is not None and now >= second_due:
                second_due = None
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, m.sig)
            live = children(proc.pid)
            seen |= live
            if stop_s is None and not live and not any(_alive(p) for p in seen):
                stop_s = now - t_sig
            if stop_s is not None and second_due is None:
                break
            if now - t_sig > 60.0:
                raise AssertionError(f'processes of the run still alive 60 s after {m}: {live}')
            time.sleep(0.005)
        stdout, stderr = proc.communicate(timeout=120)
        return Outcome(proc.returncode, stdout, stderr, stop_s, delivered=True)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()


def check(out: Path, m: Moment, res: Outcome) -> str:
    """Assert everything the module docstring says of one interrupted run; its one-line summary."""
    what = f'{m} (seed {SEED}): exit {res.code}\n{res.stderr}'
    assert 'Traceback' not in res.stderr, what
    for log in (out / 'logs').glob('*.log'):
        text = log.read_text(errors='replace')
        assert 'Traceback' not in text, f'{log}:\n{text}\n{what}'
    assert res.stdout.strip(), what  # the metrics JSON, last line of stdout
    metrics = json.loads(res.stdout.strip().splitlines()[-1])
    steps, reached = metrics['steps'], metrics['duration_reached']
    assert reached == pytest.approx(max(steps - 1, 0) / 4000, abs=1e-12), what
    if metrics['complete']:
        assert res.code == ExitCode.OK and steps == N_STEPS and metrics['trip'] is None, what
        said = f'run complete ({m.sig.name} came after its last step)' in res.stderr
        assert said or not res.delivered or 'run complete;' in res.stderr, what
    else:
        assert res.code == ExitCode.INTERRUPTED, what
        assert metrics['trip']['cause'] == f'interrupted ({m.sig.name})', what
        assert metrics['trip']['step'] == max(steps - 1, 0), what
        assert metrics['trip']['time'] == pytest.approx(reached, abs=1e-12), what
        assert f'interrupted ({m.sig.name})' in res.stderr, what
    if steps or res.code == ExitCode.INTERRUPTED:
        # The summary line gives the steps reached, and the time the JSON gives.
        line = [ln for ln in res.stderr.splitlines() if ' steps (t = ' in ln]
        assert len(line) == 1, what
        found = re.search(r'; (\d+) of (\d+) steps \(t = ([0-9.]+) s of', line[0])
        assert found is not None, what
        assert int(found[1]) == steps and int(found[2]) == N_STEPS, what
        assert float(found[3]) == pytest.approx(reached, abs=1e-4), what
    if 'before the run started: nothing was started' in res.stderr:
        # Stopped while the launcher loaded, before it claimed --out: no run folder, no bag.
        assert steps == 0 and not (out / 'bag').exists(), what
        return f'{m}: before the launcher started anything, exit {res.code}, stopped in {res.stop_s:.3f} s'
    bag = out / 'bag'
    assert not (out / 'bag.partial').exists(), what  # closed by the recorder (or made empty), never rebuilt
    a = analyze(bag)
    # a.steps: steps decoded without a gap (steps_recorded also counts /clock, which may lag by one)
    assert a.steps == steps and a.complete is bool(metrics['complete']), (a.steps, a.complete, what)
    phase = 'start-up' if steps == 0 else ('end' if metrics['complete'] else 'mid-run')
    return f'{m}: {phase}, {steps} steps, exit {res.code}, stopped in {res.stop_s:.3f} s'


@pytest.fixture
def env(tmp_path: Path) -> Iterator[dict[str, str]]:
    """The launcher picks (and locks) a free domain of its own for each run; localhost only."""
    e = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
    e['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    e['PYTHONUNBUFFERED'] = '1'
    yield e
    fk.kill_all(str(tmp_path))


@pytest.mark.ros
@pytest.mark.slow
# Each layout's ten runs on a pytest-xdist worker of its own: they share nothing (test/conftest.py).
@pytest.mark.parametrize('mode', [pytest.param(m, marks=pytest.mark.xdist_group(f'interrupts-{m}')) for m in MODES])
def test_a_run_interrupted_at_any_moment_stops_at_once_and_keeps_a_readable_bag(
    mode: str, tmp_path: Path, env: dict[str, str]
) -> None:
    n = int(os.environ.get('RRSA_INTERRUPT_MOMENTS', '10'))
    print(f'\nRRSA_INTERRUPT_SEED={SEED} ({mode}, {n} moments)')
    worst = 0.0
    lines = []
    for i, m in enumerate(moments(mode, n)):
        out = tmp_path / f'run{i}'
        print(f'  [{i}] {m} ...', flush=True)
        res = interrupt(out, mode, m, env)
        lines.append(check(out, m, res))
        print(f'  [{i}] {lines[-1]}', flush=True)
        worst = max(worst, res.stop_s)
        assert res.stop_s < STOP_BOUND_S, f'{lines[-1]} (seed {SEED})'
    print(f'worst stop {worst:.3f} s ({mode})')
