"""/bench/damping carries damping changes only: switching another bench parameter at runtime
(``interlocks``) is no damping event, and the report shows no unchanged row."""

from __future__ import annotations

import subprocess
from pathlib import Path

import graphkit as gk
import pytest

from rrsa_hil.analysis import report
from rrsa_hil.bag.layout import BagRun
from rrsa_hil.bag.reader import read_run

DAMPING = 1500.0


def _steps(out: Path) -> int:
    return gk.progress(out) or 0


@pytest.mark.ros
@pytest.mark.slow
def test_switching_the_interlocks_at_runtime_publishes_no_damping_event(ros_env: dict[str, str], tmp_path: Path) -> None:
    out = tmp_path / 'run'
    cmd = ['bash', gk.RUN_GRAPH, 'iso_b_70', '--duration', '1', '--rate', '0.25', '--out', str(out), '--no-plots']
    cmd += ['--set', f'bench_plant.damping={DAMPING:g}']
    proc = subprocess.Popen(cmd, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        gk.wait_until(lambda: _steps(out) >= 1, 'step 1 recorded', lambda: str(_steps(out)), 300, gk.procs_alive([proc]))
        res = subprocess.run(
            [gk.RRSA, 'param', 'set', '/bench_plant', 'interlocks', 'false', '--timeout', '20'],
            env=ros_env,
            capture_output=True,
            text=True,
            timeout=90,
        )
        _, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert res.returncode == 0, res.stderr
    assert proc.returncode == 0, err[-3000:]
    log = (out / 'logs' / 'bench_plant.log').read_text()
    # The change was taken (mid-run: the step it acts from is after step 0), and is no damping change.
    changed = [line for line in log.splitlines() if 'bench parameters changed from step' in line]
    assert len(changed) == 1 and f'damping {DAMPING:g} Ns/m unchanged' in changed[0], log[-2000:]
    assert 'from step 0 ' not in changed[0]
    assert ' -> ' not in log
    run = read_run(out / 'bag')
    assert run.damping_events == [(0, DAMPING, DAMPING)]
    ana = tmp_path / 'analysis'
    r = subprocess.run([gk.RRSA, 'analyze', str(out / 'bag'), '--out', str(ana)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    text = (ana / 'report.md').read_text()
    section = text.split('## Damping changes', 1)[1].split('##', 1)[0]
    rows = [line for line in section.splitlines() if line.startswith('| ') and line[2].isdigit()]
    assert rows == [f'| 0 | 0 | {DAMPING:g} | {DAMPING:g} |'], section
    assert 'No change during the run (initial value only).' in section


def test_the_report_shows_no_unchanged_damping_row_of_an_older_bag() -> None:
    """A bag of an older run holds a 1500 -> 1500 event (a change of another bench parameter): the
    report lists the initial value and the real change only."""
    events = [(0, 1500.0, 1500.0), (800, 1500.0, 1500.0), (2000, 3000.0, 1500.0)]
    run = BagRun(signals={}, counts={}, damping_events=events, steps=0, mode='hil')
    shown = report.damping_rows(run)
    assert shown == [(0, 1500.0, 1500.0), (2000, 3000.0, 1500.0)]
