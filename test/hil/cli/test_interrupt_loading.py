"""Ctrl-C while a command starts, loads its files and validates them: exit 130 and one line, never a traceback.

``rrsa simulate --params FILE`` and the run script are started on a parameter file at the size limit (a
mapping of 5000 keys: refused at its 1001st entry after a measurable parse), each in its own session, and
SIGINT is sent to the process group at moments spread over the whole start-up: the interpreter starting,
the modules loading, the file parsed, the values checked, the refusal printed. Whatever the moment, the
command ends interrupted (exit 130 and its one line; or, before the interpreter installed any handler,
killed by SIGINT, which a shell also shows as 130) or, when the signal came after its end, with its
refusal (exit 2, one line). Subprocesses on two cores: marked slow.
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


def _interrupted_at(cmd: list[str], delay: float, cwd: Path) -> tuple[int, str, bool]:
    """(exit code, stderr, whether the signal was sent) of ``cmd`` sent SIGINT ``delay`` s after its start."""
    env = dict(os.environ, MPLBACKEND='Agg')
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=cwd, start_new_session=True
    )
    time.sleep(delay)
    sent = proc.poll() is None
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
    t0 = time.monotonic()
    first = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=TIMEOUT_S, check=False)
    whole = time.monotonic() - t0  # start to refusal, uninterrupted
    assert first.returncode == 2 and 'more than 1000 entries' in first.stderr, first.stderr
    with ThreadPoolExecutor(max_workers=2) as pool:  # two at a time: each about as fast as the one measured
        runs = list(pool.map(lambda f: _interrupted_at(cmd, f * whole, tmp_path), FRACTIONS))
    interrupted = 0
    for frac, (code, err, sent) in zip(FRACTIONS, runs):
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert 'Traceback' not in err, (frac, err)
        if not sent:  # it had ended: its refusal
            assert code == 2, (frac, code, err)
        if code == -signal.SIGINT:  # before the interpreter's own handler: the default action, no output
            assert lines == [], (frac, err)
        elif code == 130:
            assert len(lines) == 1 and 'interrupted' in lines[0], (frac, err)
        else:
            assert code == 2 and len(lines) == 1 and 'params.yaml' in lines[0], (frac, code, err)
        interrupted += code in (130, -signal.SIGINT)
    # The early signals always land while the command is still starting or loading.
    assert interrupted >= 2, runs
