"""Recovery of a bag whose recorder died before closing it (SIGKILL, power loss).

What the recorder guarantees (see :mod:`rrsa_hil.nodes.recorder`): every 0.25 s of wall
clock it closes its MCAP chunk and flushes the file (sqlite3: commits), so a crash loses at
most the messages received in the last 0.25 s. Such a bag has no summary, footer or
``metadata.yaml``, which rosbags (and ``ros2 bag play``) need. :func:`repair_bag` reads the
records that made it to disk (MCAP: a streaming read that stops at the truncated tail;
sqlite3: the committed rows), writes a complete bag in place, and keeps the original file
beside it as ``<bag>.partial/``: nothing is lost.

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

from rrsa_hil.bag.io import bag_info, is_disk_full, recover_bag
from rrsa_hil.errors import HilError


@dataclass(frozen=True)
class Repair:
    """Outcome: messages recovered per topic, the original kept at ``partial`` (None: deleted to make
    room on a full disk), storage kind."""

    counts: dict[str, int]
    partial: Path | None
    storage: str

    def summary(self, bag: Path) -> str:
        """One line on the repair of ``bag``."""
        kept = f'original kept in {self.partial}' if self.partial is not None else 'original deleted: the disk was full'
        return f'repaired {bag}: {sum(self.counts.values())} messages on {len(self.counts)} topics ({self.storage}; {kept})'


def needs_repair(bag: Path) -> bool:
    """True when the bag directory has a storage file but no metadata.yaml."""
    return bag.is_dir() and not (bag / 'metadata.yaml').exists() and any(p.suffix in ('.mcap', '.db3') for p in bag.iterdir())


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
    partial = bag.with_name(bag.name + '.partial')
    if partial.exists():
        shutil.rmtree(partial)
    bag.rename(partial)
    kept: Path | None = partial
    try:
        recover_bag(partial, bag)
        for extra in _extras(partial):
            copy_atomic(extra, bag / extra.name)
    except OSError as exc:
        if not is_disk_full(exc):
            raise
        shutil.rmtree(bag, ignore_errors=True)
        _repair_elsewhere(partial, bag)
        kept = None
    counts = {topic: n for topic, (_, n) in bag_info(bag).items()}
    return Repair(counts, kept, storage)


def _size(directory: Path) -> int:
    """Bytes of the files in ``directory``."""
    return sum(p.stat().st_size for p in directory.iterdir() if p.is_file())


def _repair_elsewhere(partial: Path, bag: Path) -> None:
    """Repair through a temporary directory off the full disk, then replace the original by it."""
    with tempfile.TemporaryDirectory(prefix='rrsa-repair-') as tmp:
        fixed = Path(tmp) / bag.name
        recover_bag(partial, fixed)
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
