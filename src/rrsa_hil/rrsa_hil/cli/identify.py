"""``rrsa identify BAG|CSV [--fit NAMES] [--out DIR] [--json PATH|-]``: fit the bench model's parameters to a recorded run
(:mod:`rrsa_hil.analysis.identify`): fitted values with 95 % intervals, fit per output, plots, report and a
parameter file for ``rrsa simulate --params FILE``."""

from __future__ import annotations

import argparse
import sys

from rrsa_hil.analysis.identify import DEFAULT_FIT, fittable, identify_bag, write_outputs
from rrsa_hil.output import UsageError, check_output_dir, check_output_file, emit, parse_sets


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        'bag',
        help='bag directory of a HIL run (from scripts/run_graph.sh: RUN_DIR/bag), or a .csv with columns '
        'koll_current, theta_out, load_cell [, t_s, damping] (rrsa analyze --out: signals.csv)',
    )
    p.add_argument(
        '--fit',
        default=','.join(DEFAULT_FIT),
        metavar='NAMES',
        help=f'comma-separated bench_plant parameters to fit (default {",".join(DEFAULT_FIT)}); fittable: '
        + ', '.join(n.partition('.')[2] for n in fittable()),
    )
    p.add_argument(
        '--set',
        action='append',
        metavar='NAME=VALUE',
        help="a bench_plant parameter not fitted, in its own unit, known better than the run's params file "
        "(repeatable; default: none, the run's values)",
    )
    p.add_argument(
        '--start',
        choices=('nominal', 'run'),
        default='nominal',
        help="start the fitted parameters at SPEC's nominal values (default) or at the run's own",
    )
    p.add_argument(
        '--out',
        metavar='DIR',
        help='write identify.md/.json, bench_params.yaml, overlay.png, residuals.png here (default: none, the JSON only)',
    )
    p.add_argument('--json', default='-', metavar='PATH', help="write the result JSON here (default '-': stdout)")


def cmd_identify(args: argparse.Namespace) -> int:
    # The outputs first: a fit must not end unwritten (--out first: the JSON may go into it).
    if args.out:
        check_output_dir(args.out, '--out')
    check_output_file(args.json, '--json')
    fit = [n.strip() for n in args.fit.split(',') if n.strip()]
    overrides = parse_sets(args.set or [])
    bad = [k for k in overrides if not k.startswith('bench_plant.')]
    if bad:
        msg = f'--set {bad[0]}: identify takes bench_plant parameters only'
        raise UsageError(msg)
    res = identify_bag(args.bag, fit, overrides, args.start)
    for note in res.notes:
        sys.stderr.write(f'rrsa identify: {note}\n')
    for prm in res.params:
        sys.stderr.write(
            f'rrsa identify: {prm.name} = {prm.value:.6g} {prm.unit} '
            f'(95 % [{prm.low:.6g}, {prm.high:.6g}], start {prm.start:.6g})\n'
        )
    for o in res.outputs:
        sys.stderr.write(f'rrsa identify: {o.name} fit {o.fit:.2f} % (noise-free part {o.fit_denoised:.2f} %)\n')
    if args.out:
        files = write_outputs(res, args.out)
        sys.stderr.write(f'rrsa identify: wrote {len(files)} files to {args.out}\n')
    emit(res.as_json(), args.json)
    return 0 if res.success else 1
