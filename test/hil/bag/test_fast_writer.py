"""The recorder's MCAP fast path (rosbags_adapter.fast_writer, _close_chunk) writes rosbags' own bytes,
but for each chunk's CRC, which rosbags leaves 0 and the fast path fills in."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import pytest
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from rrsa_hil.bag.io import BagWriter, bag_info
from rrsa_msgs_py import contract as C


def _write(folder: Path, fast: bool, compression: str | None) -> Path:
    bag = folder / 'bag'
    # No timed flush (flush_interval=None): one after 1 s of wall clock would close a chunk wherever the
    # writing had got to, a different place in each bag on a loaded machine; the explicit ones below stand in.
    w = BagWriter(bag, 'mcap', chunk_size=64 * 1024, compression=compression, flush_interval=None)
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


def _chunk_crcs(data: bytes) -> tuple[bytes, list[int]]:
    """``data`` (an MCAP file) with every chunk's CRC field zeroed, and the CRCs found."""
    out = bytearray(data)
    crcs: list[int] = []
    off = 8
    while True:
        op, ln = struct.unpack_from('<BQ', data, off)
        if op == 0x02:  # the footer: only the trailing magic follows
            return bytes(out), crcs
        if op == 0x06:
            crcs.append(struct.unpack_from('<I', data, off + 9 + 24)[0])
            out[off + 9 + 24 : off + 9 + 28] = bytes(4)
        off += 9 + ln


@pytest.mark.parametrize('compression', [None, 'zstd'])
def test_the_fast_path_writes_the_same_bytes_as_rosbags_and_a_crc_of_every_chunk(tmp_path: Path, compression: str | None) -> None:
    fast = _write(tmp_path / 'fast', True, compression)
    slow = _write(tmp_path / 'slow', False, compression)
    files = sorted(p.name for p in fast.iterdir())
    assert files == sorted(p.name for p in slow.iterdir())
    for name in files:
        if name.endswith('.mcap'):
            fast_bytes, crcs = _chunk_crcs((fast / name).read_bytes())
            slow_bytes, zeros = _chunk_crcs((slow / name).read_bytes())
            assert fast_bytes == slow_bytes
            assert len(crcs) >= 4 and set(zeros) == {0}
            chunks = [r for r in StreamReader(str(fast / name), emit_chunks=True).records if isinstance(r, Chunk)]
            assert crcs == [c.uncompressed_crc for c in chunks]
            assert all(c.uncompressed_crc != 0 for c in chunks)
            if compression is None:
                assert [zlib.crc32(c.data) for c in chunks] == crcs
        else:
            assert (fast / name).read_bytes() == (slow / name).read_bytes(), name
    info = bag_info(fast)
    assert info[C.TOPIC_MEASURED][1] == 20_000 and info[C.TOPIC_LOAD_CELL][1] == 13_333
