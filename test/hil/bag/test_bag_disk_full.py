"""A full disk while a bag is written: the writer abandons the bag at its last flush, the repair
rebuilds it (off the full disk when there is no room for a copy), ``rrsa bag repair`` exposes it,
and the run script refuses a run whose bag will not fit. Compressed (zstd) chunks.

The full disk is a real one: a small tmpfs (``mount -t tmpfs``, needs root; skipped otherwise).
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from rrsa_hil.bag.io import BagWriter, bag_info, describe_disk, is_disk_full, jazzy_typestore, read_messages
from rrsa_hil.bag.repair import copy_atomic, needs_repair, repair_bag
from rrsa_hil.cli.main import main as rrsa_main

TOPIC, TYPE = '/filler', 'std_msgs/msg/UInt8MultiArray'
PARAMS = {'recorder': {'ros__parameters': {'duration': 3.0, 'mode': 'hil'}}}


def _free(path: Path) -> int:
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize


def _fill(path: Path, leave: int) -> None:
    """A dummy file that leaves about ``leave`` bytes free on ``path``'s file system."""
    (path / 'dummy').write_bytes(bytes(max(0, _free(path) - leave)))


def _message(rng: np.random.Generator, n: int = 8192) -> object:
    ts = jazzy_typestore()
    layout = ts.types['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0)
    # Random bytes: zstd cannot shrink them, so the disk fills at the rate written.
    return ts.types[TYPE](layout=layout, data=rng.integers(0, 256, n, dtype=np.uint8))


def _write_until_full(bag: Path, params: Path) -> int:
    """Write into ``bag`` (the run's parameters copied in at the start, as the recorder does) until the
    disk is full, then abandon it; returns the messages flushed before the failure."""
    rng = np.random.default_rng(1)
    w = BagWriter(bag, 'mcap', [(TOPIC, TYPE)], chunk_size=64 * 1024, flush_interval=None, compression='zstd')
    copy_atomic(params, bag / 'rrsa_params.yaml')
    flushed = 0
    with pytest.raises(OSError) as err:  # noqa: PT011, PT012 - the failing write is somewhere in the loop; its errno is checked below
        for k in range(100_000):
            w.write(TOPIC, k * 250_000, _message(rng))
            if w._pending == 0:  # that write ended with a successful flush
                flushed = w.counts[TOPIC]
    assert is_disk_full(err.value) and err.value.errno == errno.ENOSPC, err.value
    w.abandon()
    w.abandon()  # idempotent, never raises
    assert flushed > 0
    return flushed


def test_a_bag_abandoned_on_a_full_disk_is_repaired_off_the_disk_with_every_flushed_message(tmpfs: Path) -> None:
    params = tmpfs / 'params.yaml'
    params.write_text(yaml.safe_dump(PARAMS))
    _fill(tmpfs, leave=3_000_000)
    bag = tmpfs / 'bag'
    flushed = _write_until_full(bag, params)
    assert needs_repair(bag)
    assert _free(tmpfs) < 200_000  # full: no room for a second copy of the bag
    rep = repair_bag(bag)
    assert rep.partial is None  # deleted to make room: the disk was full
    assert 'the disk was full' in rep.summary(bag)
    assert not (tmpfs / 'bag.partial').exists()
    assert rep.counts == {TOPIC: flushed}
    assert bag_info(bag) == {TOPIC: (TYPE, flushed)}
    assert len(read_messages(bag)[TOPIC]) == flushed
    assert yaml.safe_load((bag / 'rrsa_params.yaml').read_text()) == PARAMS
    assert not [p for p in bag.iterdir() if p.name.endswith('.tmp')]


def test_the_repaired_bag_keeps_the_original_when_there_is_room_and_its_chunks_are_zstd(tmpfs: Path) -> None:
    params = tmpfs / 'params.yaml'
    params.write_text(yaml.safe_dump(PARAMS))
    _fill(tmpfs, leave=2_000_000)
    bag = tmpfs / 'bag'
    flushed = _write_until_full(bag, params)
    (tmpfs / 'dummy').unlink()  # room again: the repair keeps the original beside the bag
    rep = repair_bag(bag)
    assert rep.partial == tmpfs / 'bag.partial' and rep.partial.is_dir()
    assert rep.counts == {TOPIC: flushed}
    with (bag / 'bag.mcap').open('rb') as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes
    assert {c.compression for c in summary.chunk_indexes} == {'zstd'}


def test_rrsa_bag_repair_says_what_it_did_in_one_line(tmpfs: Path, capsys: pytest.CaptureFixture[str]) -> None:
    params = tmpfs / 'params.yaml'
    params.write_text(yaml.safe_dump(PARAMS))
    _fill(tmpfs, leave=1_500_000)
    flushed = _write_until_full(tmpfs / 'run' / 'bag', params)
    (tmpfs / 'dummy').unlink()
    assert rrsa_main(['bag', 'repair', str(tmpfs / 'run')]) == 0  # a run directory is taken for its bag
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith(f'repaired {tmpfs / "run" / "bag"}: {flushed} messages on 1 topics'), out
    assert rrsa_main(['bag', 'repair', str(tmpfs / 'run' / 'bag')]) == 0
    assert 'nothing to repair' in capsys.readouterr().out
    assert rrsa_main(['bag', 'repair', str(tmpfs / 'nowhere')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'no such directory' in err[0], err


def test_the_run_script_refuses_a_run_whose_bag_will_not_fit_with_both_figures(tmpfs: Path) -> None:
    out = tmpfs / 'run'
    r = subprocess.run(
        [sys.executable, '-m', 'rrsa_hil.graph.cli', 'iso_b_70', '--duration', '60', '--out', str(out), '--no-plots'],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert 'not enough disk space' in lines[0] and str(tmpfs) in lines[0] and 'tmpfs' in lines[0], lines[0]
    assert ' MB free' in lines[0] and 'needs about' in lines[0], lines[0]
    assert not out.exists()  # nothing started


def test_describe_disk_names_the_file_system_and_its_free_space(tmpfs: Path) -> None:
    text = describe_disk(tmpfs / 'not' / 'yet')
    assert text.startswith(f'{tmpfs} (tmpfs, ') and 'MB free of 2' in text, text
