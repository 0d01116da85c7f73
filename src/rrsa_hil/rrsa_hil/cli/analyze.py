"""``rrsa analyze BAG [--out DIR] [--json PATH|-]``: metrics, plots, CSV and a report of a recorded run
(:mod:`rrsa_hil.analysis.run` reads and analyses, :mod:`rrsa_hil.analysis.report` writes)."""

from __future__ import annotations

import argparse
import sys

from rrsa_hil.analysis.report import write_outputs
from rrsa_hil.analysis.run import load
from rrsa_hil.output import check_output_dir, check_output_file, emit


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('bag', help='bag directory (from scripts/run_graph.sh: RUN_DIR/bag)')
    p.add_argument('--out', metavar='DIR', help='write plots (PNG), signals.csv and report.md here')
    p.add_argument('--json', default='-', metavar='PATH', help="write the metrics JSON here ('-': stdout)")
    p.add_argument(
        '--comfort-weighting',
        default=None,
        metavar='thesis|iso2631',
        help="comfort weighting: the study's filter or ISO 2631-1's Wk (default: the run's own, else thesis)",
    )


def cmd_analyze(args: argparse.Namespace) -> int:
    """Notes (defaults used, incomplete run) on stderr, the files with ``--out``, the metrics JSON."""
    # Before the work, --out first (the JSON may go into it): an unwritable output is one line, nothing else.
    if args.out:
        check_output_dir(args.out, '--out')
    check_output_file(args.json, '--json')
    a = load(args.bag, args.comfort_weighting)
    for note in a.notes:
        sys.stderr.write(f'rrsa analyze: {note}\n' if not note.startswith('run incomplete') else f'{note}\n')
    if args.out:
        files = write_outputs(a, args.out)
        sys.stderr.write(f'rrsa analyze: wrote {len(files)} files to {args.out}\n')
    emit(a.metrics, args.json)
    return 0
