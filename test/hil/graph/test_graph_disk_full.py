"""The run script on a disk that fills during the run (a real 20 MB tmpfs, filled by another
"process" once the bag is being written): one line naming the disk and the step reached, a
non-zero exit (DISK_FULL), a repaired bag that ``rrsa analyze``'s loader reads, and a valid
``rrsa_params.yaml`` in it. Needs root for ``mount -t tmpfs`` (skipped otherwise)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from rrsa_hil.analysis.run import load
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import ExitCode

pytestmark = [pytest.mark.ros, pytest.mark.slow]

#: Simulated s: short enough for the run script's space check to pass on 20 MB, long enough not to end
#: before the disk is filled (the graph runs at ~0.2-0.3 x real time).
DURATION = 5.0


def _fill_disk(path: Path) -> None:
    """Take every free byte of ``path``'s file system (what another program would do)."""
    with (path / 'filler').open('wb', buffering=0) as f:
        block = bytes(256 * 1024)
        try:
            while True:
                f.write(block)
        except OSError:
            pass
        try:
            while True:
                f.write(bytes(4096))
        except OSError:
            pass


def test_a_disk_that_fills_during_a_run_gives_one_line_a_repaired_bag_and_valid_parameters(tmpfs: Path) -> None:
    out = tmpfs / 'run'
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}  # the run script picks a free domain
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    cmd = [sys.executable, '-m', 'rrsa_hil.graph.cli', 'iso_b_70', '--duration', str(DURATION), '--out', str(out)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        mcap = out / 'bag' / 'bag.mcap'
        t0 = time.monotonic()
        while not (mcap.exists() and mcap.stat().st_size > 300_000):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() - t0 < 180, 'the run did not start writing its bag'
            time.sleep(0.1)
        _fill_disk(tmpfs)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.communicate(timeout=60)
    assert proc.returncode == ExitCode.DISK_FULL, stderr
    assert 'Traceback' not in stderr, stderr
    full = [line for line in stderr.splitlines() if 'disk full' in line]
    assert len(full) == 1, stderr
    assert f'on {tmpfs} (tmpfs, ' in full[0] and 'stopped at step ' in full[0], full[0]
    assert 'rebuilt it from what was on disk' in stderr, stderr
    # The repaired bag is a complete bag of the steps reached, read by rrsa analyze's loader.
    bag = out / 'bag'
    assert (bag / 'metadata.yaml').is_file()
    a = load(bag)
    steps = len(a.run.signals['zr'])
    assert 0 < steps < round(DURATION * C.STEP_HZ) + 1
    reached = int(full[0].split('stopped at step ')[1].split()[0])
    assert steps <= reached, stderr
    # Its parameters: the whole file (copied atomically at the start), the run script's own.
    params = yaml.safe_load((bag / 'rrsa_params.yaml').read_text())
    assert params == yaml.safe_load((out / 'params.yaml').read_text())
    assert params['recorder']['ros__parameters']['duration'] == DURATION
    assert stdout.strip() == '' or stdout.strip().startswith('{')
