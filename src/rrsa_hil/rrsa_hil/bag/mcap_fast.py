"""Fast path of :func:`rrsa_hil.bag.reader.read_run` for the MCAP bags the recorder writes.

:func:`rrsa_hil.bag.reader.read_bag_messages` decodes message by message through rosbags' MCAP
reader: about 130 us per step (16 s for a 30 s run). This module gives the very same BagRun
(bit-identical arrays; the tests compare the two) in about a tenth of the time: it walks the
MCAP records once (channels, chunks, messages), gathers each per-step topic's fixed-layout CDR
messages into one (n, size) byte array and decodes it with numpy, checking every constant byte
of the contract's layout (:meth:`CdrLayout.byte_map`, what ``CdrLayout.decode`` checks). Chunks
may be compressed (zstd/lz4, decompressed by rosbags). Anything it does not expect (sqlite3
storage, rosbag2 file/message compression, a message of another layout, bad stamps) raises
:class:`NotFast`, and ``read_run`` reads the bag message by message instead (refusing foreign
messages). Both readers end in :func:`rrsa_hil.bag.layout.assemble`.
"""

from __future__ import annotations

import mmap
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rrsa_hil.bag.layout import FIELDS, BagRun, Rows, assemble
from rrsa_hil.bag.metadata import MetadataError, read_metadata
from rrsa_hil.bag.rosbags_adapter import decompress_chunk
from rrsa_msgs_py import contract as C

_MCAP_MAGIC = b'\x89MCAP0\r\n'
_REC = struct.Struct('<BQ')  # opcode, record length
_U16 = struct.Struct('<H')
_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')


class NotFast(Exception):
    """The fast path does not apply; read the bag message by message."""


@dataclass(frozen=True)
class _Layout:
    """A layout's byte map as numpy arrays."""

    size: int
    stamp: int
    floats: tuple[int, ...]
    template: np.ndarray
    const_mask: np.ndarray


def _layout_map(layout: C.CdrLayout) -> _Layout:
    bm = layout.byte_map()
    return _Layout(
        bm.size,
        bm.stamp,
        bm.floats,
        np.frombuffer(bm.template, dtype=np.uint8),
        np.frombuffer(bm.const_mask, dtype=np.uint8).astype(bool),
    )


def _decode_rows(data: np.ndarray, lay: _Layout) -> tuple[np.ndarray, np.ndarray]:
    """(steps (n,), values (n, n_values)) of n messages (rows of ``data``, uint8)."""
    if data.shape[1] < lay.size or data.shape[1] > lay.size + C.MAX_TAIL:
        raise NotFast('message size')
    body = data[:, : lay.size]
    if not np.array_equal(
        body[:, lay.const_mask], np.broadcast_to(lay.template[lay.const_mask], (len(body), int(lay.const_mask.sum())))
    ):
        raise NotFast('constant fields')
    sec = np.ascontiguousarray(body[:, lay.stamp : lay.stamp + 4]).view('<i4').ravel().astype(np.int64)
    nsec = np.ascontiguousarray(body[:, lay.stamp + 4 : lay.stamp + 8]).view('<u4').ravel().astype(np.int64)
    if np.any(sec < 0) or np.any(nsec >= 1_000_000_000):
        raise NotFast('stamp')
    ns = sec * 1_000_000_000 + nsec
    if np.any(ns % C.STEP_NS):
        raise NotFast('stamp off the grid')
    vals = np.empty((len(body), len(lay.floats)))
    for j, o in enumerate(lay.floats):
        vals[:, j] = np.ascontiguousarray(body[:, o : o + 8]).view('<f8').ravel()
    return ns // C.STEP_NS, vals


def _gather(buf: np.ndarray, offsets: list[int]) -> np.ndarray:
    """Message data (rows, uint8) of the message records at ``offsets`` of ``buf`` (all one size)."""
    o = np.asarray(offsets, dtype=np.int64)
    lens = np.ascontiguousarray(buf[(o + 1)[:, None] + np.arange(8)]).view('<u8').ravel()
    if len(lens) and np.any(lens != lens[0]):
        raise NotFast('message sizes differ')
    size = int(lens[0]) - 22 if len(lens) else 0
    return buf[(o + 31)[:, None] + np.arange(size)]


def _scan_mcap(
    path: Path, want: set[str], parts: dict[str, list[np.ndarray]], counts: dict[str, int], events: list[tuple[int, float, float]]
) -> None:
    """Walk one MCAP file: message data of the topics in ``want``, counts of every topic, damping events."""
    channels: dict[int, str] = {}
    with open(path, 'rb') as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        if mm[:8] != _MCAP_MAGIC:
            raise NotFast('not an MCAP file')

        def records(buf: Any, start: int, end: int, top: bool) -> None:
            pending: dict[int, list[int]] = {}
            off = start
            while off < end:
                op, ln = _REC.unpack_from(buf, off)
                if op == 0x05:
                    ch = _U16.unpack_from(buf, off + 9)[0]
                    lst = pending.get(ch)
                    if lst is None:
                        lst = pending[ch] = []
                    lst.append(off)
                elif op == 0x04:
                    cid = _U16.unpack_from(buf, off + 9)[0]
                    tlen = _U32.unpack_from(buf, off + 13)[0]
                    channels[cid] = bytes(buf[off + 17 : off + 17 + tlen]).decode()
                elif op == 0x06:
                    if not top:
                        raise NotFast('nested chunk')
                    usize = _U64.unpack_from(buf, off + 25)[0]
                    crc = _U32.unpack_from(buf, off + 33)[0]
                    clen = _U32.unpack_from(buf, off + 37)[0]
                    comp = bytes(buf[off + 41 : off + 41 + clen]).decode()
                    p = off + 41 + clen
                    csize = _U64.unpack_from(buf, p)[0]
                    chunk = bytes(buf[p + 8 : p + 8 + csize])
                    if comp:
                        chunk = decompress_chunk(chunk, comp, usize, crc)  # rosbags' own (zstd, lz4; checks size and CRC)
                    elif len(chunk) != usize or (crc and zlib.crc32(chunk) != crc):
                        raise NotFast('chunk size or checksum')
                    records(chunk, 0, len(chunk), False)
                elif op == 0x02 and top:  # data end: the summary follows
                    break
                off += 9 + ln
            if not pending:
                return
            arr = np.frombuffer(buf, dtype=np.uint8) if not top else np.frombuffer(mm, dtype=np.uint8)
            for ch, offs in pending.items():
                topic = channels.get(ch)
                if topic is None:
                    raise NotFast('message before its channel')
                counts[topic] = counts.get(topic, 0) + len(offs)
                if topic in want:
                    parts.setdefault(topic, []).append(_gather(arr, offs).copy())
                elif topic == C.TOPIC_DAMPING:
                    for row in _gather(arr, offs):
                        k, v = C.CODECS[C.TOPIC_DAMPING].decode_named(row.tobytes())
                        events.append((k, v['damping'], v['previous']))
            del arr

        records(mm, 8, len(mm), True)


def read_fast(path: Path) -> BagRun:
    """The BagRun of an MCAP bag written by the recorder; :class:`NotFast` if the fast path does not apply."""
    try:
        meta = read_metadata(path)
    except MetadataError:
        raise NotFast('metadata') from None
    if meta.storage != 'mcap' or meta.compression_mode:
        raise NotFast('storage or compression')
    files = [path / name for name in meta.files]  # in the order metadata.yaml lists them
    if not all(f.is_file() for f in files):
        raise NotFast('files')
    parts: dict[str, list[np.ndarray]] = {}
    counts: dict[str, int] = {}
    events: list[tuple[int, float, float]] = []
    for f in files:
        _scan_mcap(f, set(FIELDS), parts, counts, events)
    rows: dict[str, Rows] = {}
    dup = 0
    for topic in FIELDS:
        if topic not in parts:
            continue
        ks, vals = _decode_rows(np.concatenate(parts[topic]), _layout_map(C.CODECS[topic]))
        # Last message of a step wins (read_bag_messages' dict assignment in message order).
        uniq, first_rev = np.unique(ks[::-1], return_index=True)
        dup += len(ks) - len(uniq)
        rows[topic] = (uniq, vals[len(ks) - 1 - first_rev])
    return assemble(path, rows, counts, events, dup)
