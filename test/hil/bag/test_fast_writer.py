"""The recorder's MCAP fast path (rosbags_adapter.fast_writer, _close_chunk) writes rosbags' own bytes."""

from __future__ import annotations

from pathlib import Path

import pytest

from rrsa_hil.bag.io import BagWriter, bag_info
from rrsa_msgs_py import contract as C


def _write(folder: Path, fast: bool, compression: str | None) -> Path:
    bag = folder / 'bag'
    w = BagWriter(bag, 'mcap', chunk_size=64 * 1024, compression=compression)
    for t in (C.TOPIC_MEASURED, C.TOPIC_LOAD_CELL):
        w.add_topic(t, C.topic(t).type_name)
    if not fast:
        w._fast = dict.fromkeys(w._fast)  # rosbags' own Writer.write
        w._writer.storage.__dict__.pop('close_chunk', None)  # and its own close_chunk
    meas = C.CODECS[C.TOPIC_MEASURED].encode_values
    for k in range(20_000):
        w.write_raw(C.TOPIC_MEASURED, k * C.STEP_NS, meas(k, k * 1e-3, -0.5, 2.0))
        if k % 3:
            w.write_raw(C.TOPIC_LOAD_CELL, k * C.STEP_NS, C.CODECS[C.TOPIC_LOAD_CELL].encode_fields(k, {'load_cell': 1.5 * k}))
        if k % 5000 == 4999:
            w.flush()  # the recorder's checkpoints close chunks early
    w.close()
    return bag


@pytest.mark.parametrize('compression', [None, 'zstd'])
def test_the_fast_path_writes_the_same_bytes_as_rosbags(tmp_path: Path, compression: str | None) -> None:
    fast = _write(tmp_path / 'fast', True, compression)
    slow = _write(tmp_path / 'slow', False, compression)
    files = sorted(p.name for p in fast.iterdir())
    assert files == sorted(p.name for p in slow.iterdir())
    for name in files:
        assert (fast / name).read_bytes() == (slow / name).read_bytes(), name
    info = bag_info(fast)
    assert info[C.TOPIC_MEASURED][1] == 20_000 and info[C.TOPIC_LOAD_CELL][1] == 13_333
