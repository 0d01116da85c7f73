"""``rrsa bag repair BAG``: rebuild a bag whose recorder died before closing it (SIGKILL, a full disk), or
whose MCAP was cut short or damaged later, into a complete one that ``rrsa analyze``, rosbags and
``ros2 bag play`` read (:func:`rrsa_hil.bag.repair.repair_bag`). The MCAP itself is checked (magic,
records, every chunk's CRC, summary, footer: :mod:`rrsa_hil.bag.mcap_check`), whatever metadata.yaml
says; a damaged one keeps its chunks up to the last whole one. One line on stdout; exit 0 when the bag
is complete afterwards (repaired, or nothing to repair), 2 with one line on stderr when it cannot be
repaired."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rrsa_hil.bag.io import storage_of
from rrsa_hil.bag.metadata import bag_path_problem, present_storage
from rrsa_hil.bag.repair import needs_repair, repair_bag
from rrsa_hil.errors import HilError


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest='bag_command', required=True, metavar='repair')
    r = sub.add_parser(
        'repair',
        help='rebuild an unclosed, cut or damaged bag, or one whose metadata.yaml is garbage, in place '
        '(the original is kept as BAG.partial, then BAG.partial.2, ...: never overwritten)',
    )
    r.add_argument('bag', type=Path, help='bag directory (from scripts/run_graph.sh: RUN_DIR/bag; RUN_DIR works too)')


def _bag_dir(path: Path) -> Path:
    """``path``, or ``path/bag`` when ``path`` is a run directory."""
    problem = bag_path_problem(path)
    if problem is not None:
        msg = f'bag {problem}'
        raise HilError(msg)
    if not path.is_dir():
        msg = f'bag {path}: no such directory'
        raise HilError(msg)
    inner = path / 'bag'
    return inner if not present_storage(path) and inner.is_dir() else path


def cmd_bag(args: argparse.Namespace) -> int:
    """``rrsa bag repair``: the repair's one-line summary (exit 0), or the reason it cannot (HilError: exit 2)."""
    bag = _bag_dir(args.bag)
    if not present_storage(bag):
        msg = f'bag {bag}: no .mcap or .db3 file to recover'
        raise HilError(msg)
    try:
        if not needs_repair(bag, chunks=True):
            whole = '; the MCAP whole: magic, every chunk and its CRC, summary, footer' if storage_of(bag)[0] == 'mcap' else ''
            sys.stdout.write(
                f'bag {bag} is complete (metadata.yaml present and listing its storage files{whole}): nothing to repair\n'
            )
            return 0
        rep = repair_bag(bag)
    except OSError as exc:
        msg = f'bag {bag}: repair failed: {exc.strerror or exc}'
        raise HilError(msg) from None
    sys.stdout.write(rep.summary(bag) + '\n')
    return 0
