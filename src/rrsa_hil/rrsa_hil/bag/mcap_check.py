"""Is an MCAP file whole? The magic, every record of the data section, each chunk, the summary, the footer.

A recorder killed mid-run leaves a file cut after its last checkpoint (no summary, no footer); a
copy cut short, a full disk or a bad sector leave a file cut or damaged anywhere, metadata.yaml
or not. :func:`check_mcap` walks the file once and says where it stops being whole:

* the leading magic and the header record;
* every top-level record of the data section: its length within the file, a chunk's own fields
  (compressed size inside the record) and, with ``chunks=True``, its records: decompressed
  (zstd, lz4), of the size it declares, matching its CRC (when the writer stored one; this
  project's writer always does) and tiling the chunk exactly;
* the data end record, then the summary section: records tiling it exactly up to the footer,
  every chunk index pointing at a chunk record of the data section;
* the footer (its summary offsets) and the trailing magic.

:attr:`McapCheck.good_end` is the end of the last whole chunk before the first damage: what a
repair keeps (:mod:`rrsa_hil.bag.repair`). ``chunks=False`` reads only record headers (a few
bytes per record, no decompression): what a reader checks before it reads (the chunks' CRCs are
then checked as it decompresses them).
"""

from __future__ import annotations

import mmap
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

from rrsa_hil.bag.rosbags_adapter import decompress_chunk

MAGIC = b'\x89MCAP0\r\n'
_REC = struct.Struct('<BQ')  # opcode, record length
_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')
_FOOTER = struct.Struct('<BQQQI')  # opcode 0x02, length 20, summary start, summary offset start, summary CRC
_CHUNK_HEAD = struct.Struct('<QQQI')  # start time, end time, uncompressed size, uncompressed CRC
OP_HEADER, OP_FOOTER, OP_CHUNK, OP_CHUNK_INDEX, OP_DATA_END = 0x01, 0x02, 0x06, 0x08, 0x0F
#: Opcodes of the MCAP specification (0x01-0x0F); others are invalid at the top level.
_OPCODES = range(0x01, 0x10)


@dataclass(frozen=True)
class McapCheck:
    """What :func:`check_mcap` found in ``file`` (``size`` bytes).

    ``problem``: None when the file is whole, else what is wrong, in words; ``kind``: 'ok', 'cut'
    (the file ends inside a record or before its footer) or 'damaged' (a record or chunk is
    corrupt and more follows); ``at``: byte offset of the damage; ``good_end``: end of the last
    whole chunk before it (8, just the magic, when there is none); ``chunks``: whole chunks before it.
    """

    file: Path
    size: int
    kind: str
    problem: str | None
    at: int
    good_end: int
    chunks: int

    @property
    def ok(self) -> bool:
        return self.problem is None

    @property
    def what(self) -> str:
        """The damage in words: ``'cut at byte N'``, ``'damaged at byte N (why)'``."""
        return f'cut at byte {self.at}' if self.kind == 'cut' else f'damaged at byte {self.at} ({self.problem})'

    def line(self, bag: Path | str) -> str:
        """One line on the damage and its repair, for ``bag`` (the directory the file is in)."""
        return f'{bag}: the MCAP is {self.what} (last whole chunk ends at {self.good_end}): run `rrsa bag repair {bag}`'


class _Damage(Exception):
    def __init__(self, kind: str, problem: str, at: int) -> None:
        super().__init__(problem)
        self.kind, self.problem, self.at = kind, problem, at


def check_mcap(file: Path | str, *, chunks: bool = True) -> McapCheck:
    """Check ``file`` (see the module docstring); never raises for a bad file (OSError if unreadable)."""
    file = Path(file)
    size = file.stat().st_size
    state = {'good_end': min(size, len(MAGIC)), 'chunks': 0}
    if size == 0:
        return McapCheck(file, 0, 'cut', 'empty file', 0, 0, 0)
    with file.open('rb') as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        try:
            _walk(mm, size, chunks, state)
        except _Damage as d:
            return McapCheck(file, size, d.kind, d.problem, d.at, state['good_end'], state['chunks'])
    return McapCheck(file, size, 'ok', None, size, state['good_end'], state['chunks'])


def _record(mm: mmap.mmap, off: int, size: int) -> tuple[int, int]:
    """(opcode, end offset) of the record at ``off``; _Damage when it does not fit the file."""
    if off + 9 > size:
        raise _Damage('cut', 'cut inside a record header', size)
    op, ln = _REC.unpack_from(mm, off)
    if op not in _OPCODES:
        raise _Damage('damaged', f'invalid record opcode 0x{op:02x}', off)
    end = off + 9 + ln
    if end > size:
        raise _Damage('cut', 'cut inside a record', size)
    return op, end


def _walk(mm: mmap.mmap, size: int, chunks: bool, state: dict[str, int]) -> None:
    head = mm[: min(size, len(MAGIC))]
    if head != MAGIC[: len(head)]:
        raise _Damage('damaged', 'no MCAP magic at the start', 0)
    if size < len(MAGIC):
        raise _Damage('cut', 'cut inside the magic', size)
    off = len(MAGIC)
    op, off = _record(mm, off, size)
    if op != OP_HEADER:
        raise _Damage('damaged', 'no header record after the magic', len(MAGIC))
    chunk_starts: set[int] = set()
    while True:
        if off == size:
            raise _Damage('cut', 'no data end, summary or footer (the writer did not close the file)', size)
        start = off
        op, off = _record(mm, start, size)
        if op == OP_CHUNK:
            _check_chunk(mm, start, off, chunks)
            chunk_starts.add(start)
            state['good_end'] = off
            state['chunks'] += 1
        elif op == OP_DATA_END:
            break
        elif op == OP_FOOTER:
            raise _Damage('damaged', 'footer before the data end record', start)
    _check_summary(mm, off, size, chunk_starts)


def _check_chunk(mm: mmap.mmap, start: int, end: int, decompress: bool) -> None:
    """A chunk record's fields fit it; with ``decompress``, its records decompress, match size and CRC, tile it."""
    body = start + 9
    if body + _CHUNK_HEAD.size + 4 > end:
        raise _Damage('damaged', 'chunk record too short', start)
    _t0, _t1, usize, crc = _CHUNK_HEAD.unpack_from(mm, body)
    p = body + _CHUNK_HEAD.size
    clen = _U32.unpack_from(mm, p)[0]
    p += 4
    if p + clen + 8 > end:
        raise _Damage('damaged', 'chunk compression name beyond the record', start)
    comp = bytes(mm[p : p + clen]).decode('ascii', 'replace')
    p += clen
    csize = _U64.unpack_from(mm, p)[0]
    p += 8
    if p + csize != end:
        raise _Damage('damaged', 'chunk data size does not match its record', start)
    if not decompress:
        return
    try:
        raw = decompress_chunk(bytes(mm[p:end]), comp, usize, 0) if comp else bytes(mm[p:end])
    except Exception as exc:  # noqa: BLE001 - zstd/lz4 errors, rosbags' size error: all mean a damaged chunk
        raise _Damage('damaged', f'chunk does not decompress: {exc}', start) from None
    if len(raw) != usize:
        raise _Damage('damaged', f'chunk holds {len(raw)} bytes, not the {usize} it declares', start)
    if crc and zlib.crc32(raw) != crc:
        raise _Damage('damaged', f'chunk CRC mismatch: stored {crc:08x}, computed {zlib.crc32(raw):08x}', start)
    q = 0
    while q < len(raw):
        if q + 9 > len(raw):
            raise _Damage('damaged', 'chunk records do not tile the chunk', start)
        op, ln = _REC.unpack_from(raw, q)
        if op not in _OPCODES:
            raise _Damage('damaged', f'invalid record opcode 0x{op:02x} inside a chunk', start)
        q += 9 + ln
    if q != len(raw):
        raise _Damage('damaged', 'chunk records do not tile the chunk', start)


def _check_summary(mm: mmap.mmap, data_end: int, size: int, chunk_starts: set[int]) -> None:
    """Summary records tile [summary start, footer); the footer and trailing magic are whole."""
    tail = _FOOTER.size + len(MAGIC)
    if size < data_end + tail:
        raise _Damage('cut', 'cut before the footer', size)
    if mm[size - len(MAGIC) : size] != MAGIC:
        raise _Damage('cut', 'no MCAP magic at the end', size)
    foot = size - tail
    op, ln, summary_start, _offsets, _crc = _FOOTER.unpack_from(mm, foot)
    if op != OP_FOOTER or ln != 20:
        raise _Damage('damaged', 'no footer record before the trailing magic', foot)
    if summary_start == 0:
        off = data_end
    elif summary_start != data_end:
        raise _Damage('damaged', f'footer points the summary at byte {summary_start}, not at {data_end}', foot)
    else:
        off = summary_start
    while off < foot:
        start = off
        op, off = _record(mm, start, foot)
        if op == OP_CHUNK_INDEX:
            if start + 9 + 32 > off:
                raise _Damage('damaged', 'chunk index record too short', start)
            chunk = _U64.unpack_from(mm, start + 9 + 16)[0]
            if chunk not in chunk_starts:
                raise _Damage('damaged', f'chunk index points at byte {chunk}, which is not a chunk', start)
        elif op in (OP_CHUNK, OP_DATA_END, OP_FOOTER, OP_HEADER):
            raise _Damage('damaged', f'record 0x{op:02x} inside the summary section', start)
    if off != foot:
        raise _Damage('damaged', 'summary records do not tile the summary section', foot)


def mcap_files(bag: Path) -> list[Path]:
    """The .mcap files of a bag directory, in name order."""
    return sorted(p for p in Path(bag).iterdir() if p.suffix == '.mcap' and p.is_file()) if Path(bag).is_dir() else []


def first_damage(bag: Path, *, chunks: bool = False) -> McapCheck | None:
    """The check of the first damaged .mcap of ``bag``, None when every one is whole."""
    for f in mcap_files(bag):
        c = check_mcap(f, chunks=chunks)
        if not c.ok:
            return c
    return None
