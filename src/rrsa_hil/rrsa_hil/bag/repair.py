"""Recovery of a bag whose recorder died before closing it (SIGKILL, power loss).

What the recorder guarantees (see :mod:`rrsa_hil.nodes.recorder`): every 0.25 s of wall
clock it closes its MCAP chunk and flushes the file (sqlite3: commits), so a crash loses at
most the messages received in the last 0.25 s. Such a bag has no summary, footer or
``metadata.yaml``, which rosbags (and ``ros2 bag play``) need. :func:`repair_bag` reads the
records that made it to disk (MCAP: a streaming read that stops at the truncated tail;
sqlite3: the committed rows), writes a complete bag in place, and keeps the original file
beside it as ``<bag>.partial/``: nothing is lost.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from rrsa_hil.bag.io import bag_info, recover_bag
from rrsa_hil.errors import HilError


@dataclass(frozen=True)
class Repair:
    """Outcome: messages recovered per topic, the original kept at ``partial``, storage kind."""

    counts: dict[str, int]
    partial: Path
    storage: str


def needs_repair(bag: Path) -> bool:
    """True when the bag directory has a storage file but no metadata.yaml."""
    return bag.is_dir() and not (bag / 'metadata.yaml').exists() and any(p.suffix in ('.mcap', '.db3') for p in bag.iterdir())


def repair_bag(bag: Path) -> Repair:
    """Rewrite a crashed bag as a complete one in place (same storage kind), keeping the original."""
    files = [p for p in bag.iterdir() if p.suffix in ('.mcap', '.db3')]
    if not files:
        msg = f'bag {bag}: no .mcap or .db3 file to recover'
        raise HilError(msg)
    storage = 'mcap' if files[0].suffix == '.mcap' else 'sqlite3'
    partial = bag.with_name(bag.name + '.partial')
    if partial.exists():
        shutil.rmtree(partial)
    bag.rename(partial)
    recover_bag(partial, bag)
    for extra in partial.iterdir():
        if extra.suffix not in ('.mcap', '.db3') and extra.name != 'metadata.yaml':
            shutil.copy(extra, bag / extra.name)
    counts = {topic: n for topic, (_, n) in bag_info(bag).items()}
    return Repair(counts, partial, storage)
