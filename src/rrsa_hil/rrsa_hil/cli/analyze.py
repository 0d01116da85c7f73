"""``rrsa analyze BAG [--out DIR] [--json PATH|-]``: metrics, plots, CSV and a report of a recorded run
(:mod:`rrsa_hil.analysis.run` reads and analyses, :mod:`rrsa_hil.analysis.report` writes).

Exit 0 when the bag was analysed (an incomplete run too: its metrics say ``complete: false``; a bag of
0 steps gives ``steps: 0``); 2 with one line on stderr when it cannot be: no bag (a symlink loop named as
one), a bag whose MCAP is cut or damaged (checked before reading: magic, records, summary, footer, every
chunk's CRC as it is decompressed), which names the byte, or whose metadata.yaml is missing, not a bag's
(not YAML, not a mapping, a field of the wrong type) or does not list exactly its storage files, which
names the file and the field: each says to run ``rrsa bag repair BAG``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rrsa_hil.analysis.report import write_outputs
from rrsa_hil.analysis.run import load
from rrsa_hil.bag.mcap_check import first_damage
from rrsa_hil.bag.metadata import bag_path_problem, check_bag_files
from rrsa_hil.bag.repair import KEY_COMPLETE, KEY_REPAIRED, repair_info
from rrsa_hil.errors import HilError
from rrsa_hil.output import check_output_dir, check_output_file, emit


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('bag', help='bag directory (from scripts/run_graph.sh: RUN_DIR/bag)')
    p.add_argument(
        '--out', metavar='DIR', help='write plots (PNG), signals.csv and report.md here (default: none, the metrics JSON only)'
    )
    p.add_argument('--json', default='-', metavar='PATH', help="write the metrics JSON here (default '-': stdout)")
    p.add_argument(
        '--comfort-weighting',
        default=None,
        metavar='thesis|iso2631',
        help="comfort weighting: the study's filter or ISO 2631-1's Wk (default: the run's own, else thesis)",
    )


def check_bag(bag: Path) -> None:
    """:class:`HilError` with one line (what, where, and the repair command) for a bag path that is a
    symlink loop or a symlink to nothing, a bag its writer did not close, whose MCAP is cut or damaged,
    whose metadata.yaml is not a bag's, or whose storage files are not those metadata.yaml lists; nothing
    for a whole bag (or a path that is no bag: :func:`load` says)."""
    problem = bag_path_problem(bag)
    if problem is not None:
        msg = f'bag {problem}'
        raise HilError(msg)
    if not bag.is_dir():
        return
    bad = first_damage(bag)
    if bad is not None:
        raise HilError(bad.line(bag))
    check_bag_files(bag)


def cmd_analyze(args: argparse.Namespace) -> int:
    """Notes (defaults used, incomplete run) on stderr, the files with ``--out``, the metrics JSON."""
    # Before the work, --out first (the JSON may go into it): an unwritable output is one line, nothing else.
    if args.out:
        check_output_dir(args.out, '--out')
    check_output_file(args.json, '--json')
    check_bag(Path(args.bag))
    a = load(args.bag, args.comfort_weighting)
    repaired = repair_info(a.bag)
    if repaired.get(KEY_COMPLETE) == 'false':
        # A repaired bag is a fragment, whatever its parameters say (or if they are missing).
        a.metrics['complete'] = False
        a.notes.append(f'bag repaired ({repaired.get(KEY_REPAIRED, "")}): run incomplete, {a.steps} steps')
    for note in a.notes:
        sys.stderr.write(f'rrsa analyze: {note}\n' if not note.startswith('run incomplete') else f'{note}\n')
    if args.out:
        files = write_outputs(a, args.out)
        sys.stderr.write(f'rrsa analyze: wrote {len(files)} files to {args.out}\n')
    emit(a.metrics, args.json)
    return 0
