"""Recovery of a bag whose recorder died before closing it (SIGKILL, power loss), or whose MCAP was cut
short or damaged afterwards (a copy cut short, a bad sector), metadata.yaml or not.

What the recorder guarantees (see :mod:`rrsa_hil.nodes.recorder`): every 0.25 s of wall
clock it closes its MCAP chunk and flushes the file (sqlite3: commits), so a crash loses at
most the messages received in the last 0.25 s. Such a bag has no summary, footer or
``metadata.yaml``, which rosbags (and ``ros2 bag play``) need. :func:`repair_bag` reads the
records that made it to disk (MCAP: a streaming read that stops at the truncated tail;
sqlite3: the committed rows), writes a complete bag in place, and keeps the original folder
beside it under a name of its own (:func:`keep_original`: ``<bag>.partial/``, then
``<bag>.partial.2/``, ... : a second repair never overwrites the original the first one kept):
nothing is lost. Every storage file of the folder is read (rosbag2's split files ``bag_0.mcap``,
``bag_1.mcap``, ...: those metadata.yaml lists in its order, then any other), whatever metadata.yaml
says: a missing, garbage or wrong one is rebuilt from the storage files
(:mod:`rrsa_hil.bag.metadata`).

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

import errno
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from rrsa_hil.bag.io import Salvage, bag_info, is_disk_full, salvage, write_salvage
from rrsa_hil.bag.layout import FIELDS
from rrsa_hil.bag.mcap_check import McapCheck, check_mcap
from rrsa_hil.bag.metadata import (
    STORAGE_SUFFIXES,
    MetadataError,
    metadata_problem,
    present_storage,
    read_metadata,
    storage_files,
)
from rrsa_hil.bag.runfiles import METADATA, kept_original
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


def damages(bag: Path, *, chunks: bool = True) -> list[McapCheck]:
    """The checks of ``bag``'s MCAP files that are cut or damaged, in reading order (``chunks``: decompress
    and CRC every chunk, else record headers only); [] when every one is whole or the bag is sqlite3."""
    checks = (check_mcap(f, chunks=chunks) for f in storage_files(bag) if f.suffix == '.mcap')
    return [c for c in checks if not c.ok]


def damage(bag: Path, *, chunks: bool = True) -> McapCheck | None:
    """The check of ``bag``'s first cut or damaged MCAP file (:func:`damages`), None when all are whole."""
    found = damages(bag, chunks=chunks)
    return found[0] if found else None


def needs_repair(bag: Path, *, chunks: bool = False) -> bool:
    """True when the bag directory has a storage file and its metadata.yaml is missing, not a bag's, or
    does not list exactly the storage files there (:func:`rrsa_hil.bag.metadata.metadata_problem`), or an
    MCAP is cut or damaged (``chunks=False``: record headers, summary and footer checked; True: every
    chunk's CRC too)."""
    if not present_storage(bag):
        return False
    return metadata_problem(bag) is not None or damage(bag, chunks=chunks) is not None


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
    """The repair keys of ``bag``'s metadata.yaml ``custom_data`` ({} for a bag never repaired, or whose
    metadata is not a bag's)."""
    try:
        custom = read_metadata(Path(bag)).custom_data
    except MetadataError:
        return {}
    return {k: v for k, v in custom.items() if k in (KEY_COMPLETE, KEY_REPAIRED, KEY_STEPS)}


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
    return [p for p in bag.iterdir() if p.is_file() and p.suffix not in STORAGE_SUFFIXES and p.name != METADATA]


def keep_original(bag: Path) -> Path:
    """Move ``bag`` aside to the first free name of :func:`rrsa_hil.bag.runfiles.kept_original`
    (``bag.partial``, ``bag.partial.2``, ...) and return it: an original kept by an earlier repair is
    never overwritten (the rename refuses a name that holds anything)."""
    for n in range(1, 10_000):
        kept = kept_original(bag, n)
        if kept.exists() or kept.is_symlink():
            continue
        try:
            bag.rename(kept)  # onto a name that appeared meanwhile: only an empty folder is replaced
        except OSError as exc:
            if exc.errno in (errno.EEXIST, errno.ENOTEMPTY, errno.ENOTDIR):
                continue
            raise
        return kept
    msg = f'bag {bag}: no free name to keep the original under ({kept_original(bag, 1).name}, .2, ... all taken)'
    raise HilError(msg)


def _reason(bag: Path, checks: list[McapCheck]) -> str:
    """What is wrong with ``bag``, in words (the repair's ``rrsa_repaired``)."""
    why = []
    if checks:
        c = checks[0]
        several = len(storage_files(bag)) > 1
        of = f' {c.file.name}' if several else ''
        more = f' (and {len(checks) - 1} more file)' if len(checks) > 1 else ''
        why.append(f'MCAP{of} {c.what}{more}; kept up to its last whole chunk (ends at byte {c.good_end})')
    problem = metadata_problem(bag)
    if problem is not None:
        why.append(problem.why)
    return '; '.join(why)


def repair_bag(bag: Path) -> Repair:
    """Rewrite a crashed bag as a complete one in place (same storage kind), keeping the original under a
    name of its own (:func:`keep_original`; unless the disk is full, see the module docstring); raises
    :class:`HilError` when it cannot. Every storage file of the folder is read, in reading order
    (:func:`rrsa_hil.bag.metadata.storage_files`), whatever metadata.yaml says or whether it is readable."""
    bag = Path(bag)
    if not bag.is_dir():
        msg = f'bag {bag}: not a directory'
        raise HilError(msg)
    files = storage_files(bag)
    if not files:
        msg = f'bag {bag}: no .mcap or .db3 file to recover'
        raise HilError(msg)
    storage = STORAGE_SUFFIXES[files[0].suffix]
    checks = damages(bag)
    reason = _reason(bag, checks)
    # The names and order of the files, before the folder moves (its metadata goes with it).
    order = [f.name for f in files]
    ends = {c.file.name: c.good_end for c in checks}
    partial = keep_original(bag)
    kept: Path | None = partial
    try:
        steps = _rebuild(partial, bag, ends, reason, order)
        for extra in _extras(partial):
            copy_atomic(extra, bag / extra.name)
    except OSError as exc:
        if not is_disk_full(exc):
            raise
        shutil.rmtree(bag, ignore_errors=True)
        steps = _repair_elsewhere(partial, bag, ends, reason, order)
        kept = None
    counts = {topic: n for topic, (_, n) in bag_info(bag).items()}
    return Repair(counts, kept, storage, steps, reason)


def _rebuild(src: Path, dst: Path, ends: dict[str, int], reason: str, order: list[str]) -> int:
    """A complete bag at ``dst`` of what ``src``'s storage files ``order`` hold (an MCAP file named in
    ``ends`` up to that byte); the steps it keeps."""
    storage, found = salvage(src, ends, [src / n for n in order])
    steps = steps_kept(found)
    custom = {KEY_COMPLETE: 'false', KEY_STEPS: str(steps), KEY_REPAIRED: reason or 'repaired'}
    write_salvage(dst, storage, found, custom)
    return steps


def _size(directory: Path) -> int:
    """Bytes of the files in ``directory``."""
    return sum(p.stat().st_size for p in directory.iterdir() if p.is_file())


def _repair_elsewhere(partial: Path, bag: Path, ends: dict[str, int], reason: str, order: list[str]) -> int:
    """Repair through a temporary directory off the full disk, then replace the original by it; the steps kept."""
    with tempfile.TemporaryDirectory(prefix='rrsa-repair-') as tmp:
        fixed = Path(tmp) / bag.name
        steps = _rebuild(partial, fixed, ends, reason, order)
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
