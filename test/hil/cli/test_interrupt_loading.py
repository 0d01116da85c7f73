"""Ctrl-C while a command starts, loads its files and validates them: exit 130 and one line, never a traceback.

``rrsa simulate --params FILE`` and the run script are started on a parameter file at the size limit (a
mapping of 5000 keys: refused at its 1001st entry after a measurable parse), each in its own session, and
SIGINT is sent to the process group at moments spread from the project's first line on (the interpreter's
own start-up before it, ~0.1 s of site and .pth files, is Python's): the modules loading, the file parsed,
the values checked, the refusal printed. Whatever the moment, the command ends interrupted (exit 130 and
its one line) or, when the signal came after its end, with its refusal (exit 2, one line). Subprocesses on
two cores: marked slow.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from rrsa_msgs_py.textfiles import MAX_YAML_BYTES

ROOT = Path(__file__).resolve().parents[3]
RRSA = str(ROOT / '.venv' / 'bin' / 'rrsa')
#: Fractions of a command's own start-to-refusal time at which SIGINT is sent.
FRACTIONS = (0.0, 0.05, 0.15, 0.3, 0.45, 0.6, 0.7, 0.8, 0.9, 0.97)
TIMEOUT_S = 120.0


def _commands(params: Path) -> dict[str, list[str]]:
    return {
        'rrsa': [RRSA, 'simulate', '--scenario', 'iso_b_70', '--duration', '0.01', '--quiet', '--params', str(params)],
        'run_graph': [
            sys.executable,
            '-P',
            '-m',
            'rrsa_hil.graph.cli',
            'iso_b_70',
            '--params',
            str(params),
            '--out',
            str(params.parent / 'out'),
        ],
    }


def _in_project_code(proc: subprocess.Popen[str]) -> bool:
    """Wait until ``proc`` runs the project's own code: libyaml's extension mapped, which the command line's
    first modules import right after their Ctrl-C handler is in place (the interpreter's start-up before
    that, site and .pth files, is Python's own: a Ctrl-C there is Python's traceback, not the project's)."""
    while proc.poll() is None:
        try:
            if '_yaml' in Path(f'/proc/{proc.pid}/maps').read_text():
                return True
        except OSError:  # it ended
            return False
        time.sleep(0.002)
    return False


def _interrupted_at(cmd: list[str], delay: float, cwd: Path) -> tuple[int, str, bool]:
    """(exit code, stderr, whether the signal was sent) of ``cmd`` sent SIGINT ``delay`` s after it
    reached the project's code (:func:`_in_project_code`)."""
    env = dict(os.environ, MPLBACKEND='Agg')
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=cwd, start_new_session=True
    )
    sent = _in_project_code(proc)
    time.sleep(delay)
    sent = sent and proc.poll() is None
    if sent:
        try:
            os.killpg(proc.pid, signal.SIGINT)
        except ProcessLookupError:  # it ended between the poll and the signal
            sent = False
    _, err = proc.communicate(timeout=TIMEOUT_S)
    return proc.returncode, err, sent


@pytest.mark.slow
@pytest.mark.parametrize('tool', ['rrsa', 'run_graph'])
def test_ctrl_c_at_any_moment_of_loading_and_validating_ends_in_one_line_without_a_traceback(tool: str, tmp_path: Path) -> None:
    params = tmp_path / 'params.yaml'
    params.write_text(''.join(f'k{i:06d}: 1\n' for i in range(MAX_YAML_BYTES // 11)))
    cmd = _commands(params)[tool]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    assert _in_project_code(first)
    t0 = time.monotonic()
    _, err = first.communicate(timeout=TIMEOUT_S)
    whole = time.monotonic() - t0  # from the project's first line to the refusal, uninterrupted
    assert first.returncode == 2 and 'more than 1000 entries' in err, err
    with ThreadPoolExecutor(max_workers=2) as pool:  # two at a time: each about as fast as the one measured
        runs = list(pool.map(lambda f: _interrupted_at(cmd, f * whole, tmp_path), FRACTIONS))
    interrupted = 0
    for frac, (code, err, sent) in zip(FRACTIONS, runs):
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert 'Traceback' not in err, (frac, err)
        if not sent:  # it had ended: its refusal
            assert code == 2, (frac, code, err)
        if code == 130:
            assert len(lines) == 1 and 'interrupted' in lines[0], (frac, err)
        else:
            assert code == 2 and len(lines) == 1 and 'params.yaml' in lines[0], (frac, code, err)
        interrupted += code == 130
    # The early signals always land while the command is still starting or loading.
    assert interrupted >= 2, runs
