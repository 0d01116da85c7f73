"""Recovery of a bag whose recorder died before closing it (SIGKILL, power loss), or whose MCAP was cut
short or damaged afterwards (a copy cut short, a bad sector), metadata.yaml or not.

What the recorder guarantees (see :mod:`rrsa_hil.nodes.recorder`): every 0.25 s of wall
clock it closes its MCAP chunk and flushes the file (sqlite3: commits), so a crash loses at
most the messages received in the last 0.25 s. Such a bag has no summary, footer or
``metadata.yaml``, which rosbags (and ``ros2 bag play``) need. :func:`repair_bag` reads the
records that made it to disk (MCAP: a streaming read that stops at the truncated tail;
sqlite3: the committed rows), writes a complete bag in place, and keeps the original file
beside it as ``<bag>.partial/``: nothing is lost.

What counts is the MCAP itself, not metadata.yaml: :func:`rrsa_hil.bag.mcap_check.check_mcap` checks
its magic, records, each chunk (decompressed, its CRC), the summary and the footer; a file cut or
damaged anywhere is rebuilt from its chunks up to the last whole one before the damage. The rebuilt
bag's metadata.yaml says so in its ``custom_data``: ``rrsa_complete: 'false'``, ``rrsa_steps`` (the
loop steps every per-step topic holds) and ``rrsa_repaired`` (what was wrong).

On a full disk (the recorder stopped with ENOSPC) there is no room for a second copy: the
repaired bag is then written to a temporary directory on another file system, the original
is deleted to make room (the repaired bag, compressed and without the torn tail, is no larger)
and the repaired one moved in its place; :attr:`Repair.partial` is None then. The other files
of the bag (``rrsa_params.yaml``) are copied atomically (temporary file + ``os.replace``): a full
disk never leaves a truncated one. ``rrsa bag repair BAG`` runs this from the command line.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import yaml

from rrsa_hil.bag.io import Salvage, bag_info, is_disk_full, salvage, storage_of, write_salvage
from rrsa_hil.bag.layout import FIELDS
from rrsa_hil.bag.mcap_check import McapCheck, check_mcap
from rrsa_hil.errors import HilError
from rrsa_msgs_py import contract as C

#: The keys of a repaired bag's metadata.yaml ``custom_data``.
KEY_COMPLETE, KEY_STEPS, KEY_REPAIRED = 'rrsa_complete', 'rrsa_steps', 'rrsa_repaired'


@dataclass(frozen=True)
class Repair:
    """Outcome: messages recovered per topic, the original kept at ``partial`` (None: deleted to make
    room on a full disk), storage kind, loop steps kept, what was wrong."""

    counts: dict[str, int]
    partial: Path | None
    storage: str
    steps: int = 0
    reason: str = ''

    def summary(self, bag: Path) -> str:
        """One line on the repair of ``bag``."""
        kept = f'original kept in {self.partial}' if self.partial is not None else 'original deleted: the disk was full'
        why = f'{self.reason}; ' if self.reason else ''
        return (
            f'repaired {bag}: {sum(self.counts.values())} messages on {len(self.counts)} topics, {self.steps} steps kept '
            f'({why}{self.storage}; {kept})'
        )


def damage(bag: Path, *, chunks: bool = True) -> McapCheck | None:
    """The check of ``bag``'s MCAP file when it is cut or damaged (``chunks``: decompress and CRC every
    chunk, else record headers only), None when it is whole or the bag is sqlite3."""
    storage, file = storage_of(bag)
    if storage != 'mcap':
        return None
    c = check_mcap(file, chunks=chunks)
    return None if c.ok else c


def needs_repair(bag: Path, *, chunks: bool = False) -> bool:
    """True when the bag directory has a storage file but no metadata.yaml, or its MCAP is cut or damaged
    (``chunks=False``: record headers, summary and footer checked; True: every chunk's CRC too)."""
    if not bag.is_dir() or not any(p.suffix in ('.mcap', '.db3') for p in bag.iterdir()):
        return False
    return not (bag / 'metadata.yaml').exists() or damage(bag, chunks=chunks) is not None


def steps_kept(found: Salvage) -> int:
    """Loop steps 0..n-1 that every per-step topic present in ``found`` holds (by the header stamps)."""
    channels, msgs = found
    topic_of = {cid: topic for cid, (topic, _, _) in channels.items() if topic in FIELDS}
    seen: dict[str, set[int]] = {t: set() for t in topic_of.values()}
    for cid, _, data in msgs:
        topic = topic_of.get(cid)
        if topic is not None and len(data) >= 12:
            sec, nsec = int.from_bytes(data[4:8], 'little', signed=True), int.from_bytes(data[8:12], 'little')
            k, rem = divmod(sec * 1_000_000_000 + nsec, C.STEP_NS)
            if not rem and k >= 0:
                seen[topic].add(k)
    counts = []
    for ks in seen.values():
        if ks:
            n = 0
            while n in ks:
                n += 1
            counts.append(n)
    return min(counts, default=0)


def repair_info(bag: Path) -> dict[str, str]:
    """The repair keys of ``bag``'s metadata.yaml ``custom_data`` ({} for a bag never repaired)."""
    try:
        meta = yaml.safe_load((Path(bag) / 'metadata.yaml').read_text()) or {}
    except (OSError, yaml.YAMLError):
        return {}
    custom = (meta.get('rosbag2_bagfile_information') or {}).get('custom_data') or {}
    return {k: str(v) for k, v in custom.items() if k in (KEY_COMPLETE, KEY_STEPS, KEY_REPAIRED)}


def copy_atomic(src: Path, dst: Path) -> None:
    """``src`` to ``dst`` through a temporary file beside ``dst`` and ``os.replace``: ``dst`` is the whole
    file or left as it was, never cut short (a full disk raises and leaves no temporary file)."""
    tmp = dst.with_name(f'.{dst.name}.tmp')
    try:
        shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _extras(bag: Path) -> list[Path]:
    """Files of a bag directory other than its storage and metadata (``rrsa_params.yaml``)."""
    return [p for p in bag.iterdir() if p.is_file() and p.suffix not in ('.mcap', '.db3') and p.name != 'metadata.yaml']


def repair_bag(bag: Path) -> Repair:
    """Rewrite a crashed bag as a complete one in place (same storage kind), keeping the original
    (unless the disk is full, see the module docstring); raises :class:`HilError` when it cannot."""
    bag = Path(bag)
    if not bag.is_dir():
        msg = f'bag {bag}: not a directory'
        raise HilError(msg)
    files = [p for p in bag.iterdir() if p.suffix in ('.mcap', '.db3')]
    if not files:
        msg = f'bag {bag}: no .mcap or .db3 file to recover'
        raise HilError(msg)
    storage = 'mcap' if files[0].suffix == '.mcap' else 'sqlite3'
    check = damage(bag)
    if check is not None:
        reason = f'MCAP {check.what}; kept up to its last whole chunk (ends at byte {check.good_end})'
    else:
        reason = 'not closed by its writer (no metadata.yaml)' if not (bag / 'metadata.yaml').exists() else ''
    end = check.good_end if check is not None else None
    partial = bag.with_name(bag.name + '.partial')
    if partial.exists():
        shutil.rmtree(partial)
    bag.rename(partial)
    kept: Path | None = partial
    try:
        steps = _rebuild(partial, bag, end, reason)
        for extra in _extras(partial):
            copy_atomic(extra, bag / extra.name)
    except OSError as exc:
        if not is_disk_full(exc):
            raise
        shutil.rmtree(bag, ignore_errors=True)
        steps = _repair_elsewhere(partial, bag, end, reason)
        kept = None
    counts = {topic: n for topic, (_, n) in bag_info(bag).items()}
    return Repair(counts, kept, storage, steps, reason)


def _rebuild(src: Path, dst: Path, end: int | None, reason: str) -> int:
    """A complete bag at ``dst`` of what ``src`` holds (MCAP: up to byte ``end``); the steps it keeps."""
    storage, found = salvage(src, end)
    steps = steps_kept(found)
    custom = {KEY_COMPLETE: 'false', KEY_STEPS: str(steps), KEY_REPAIRED: reason or 'repaired'}
    write_salvage(dst, storage, found, custom)
    return steps


def _size(directory: Path) -> int:
    """Bytes of the files in ``directory``."""
    return sum(p.stat().st_size for p in directory.iterdir() if p.is_file())


def _repair_elsewhere(partial: Path, bag: Path, end: int | None, reason: str) -> int:
    """Repair through a temporary directory off the full disk, then replace the original by it; the steps kept."""
    with tempfile.TemporaryDirectory(prefix='rrsa-repair-') as tmp:
        fixed = Path(tmp) / bag.name
        steps = _rebuild(partial, fixed, end, reason)
        for extra in _extras(partial):
            shutil.copyfile(extra, fixed / extra.name)
        need = _size(fixed)
        if need > _size(partial) + shutil.disk_usage(partial.parent).free:
            partial.rename(bag)  # left as it was
            msg = f'bag {bag}: the disk is full and the repaired bag ({need / 1e6:.1f} MB) would not fit; free some space'
            raise HilError(msg)
        shutil.rmtree(partial)
        try:
            shutil.copytree(fixed, bag)
        except OSError as exc:
            shutil.rmtree(bag, ignore_errors=True)
            msg = f'bag {bag}: the repaired bag does not fit on the full disk either ({exc.strerror})'
            raise HilError(msg) from None
    return steps
