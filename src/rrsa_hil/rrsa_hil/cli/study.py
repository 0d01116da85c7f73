"""``rrsa study NAME --out DIR [--duration S] [--jobs N | --scheduler tcp://HOST:PORT]``: the lab's studies
(:mod:`rrsa_hil.studies.registry`), in local worker processes or on a dask.distributed cluster."""

from __future__ import annotations

import argparse
from pathlib import Path

from rrsa_hil.output import check_output_dir
from rrsa_hil.studies.registry import STUDIES, run_study


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('name', choices=[*STUDIES, 'all'], help='study to run (all: every one)')
    p.add_argument('--out', default='study', metavar='DIR', help='output folder (created; default ./study)')
    p.add_argument(
        '--duration', type=float, default=None, metavar='S', help="length of the random-road runs, s (default 30, the study's)"
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        '--jobs',
        '--workers',
        dest='jobs',
        type=int,
        default=None,
        metavar='N',
        help='local worker processes, a count (default: the number of cores)',
    )
    where.add_argument(
        '--scheduler',
        default=None,
        metavar='tcp://HOST:PORT',
        help='run the points on this running dask.distributed scheduler (`dask scheduler`; workers: `dask worker ADDR`) '
        '(default: none, local workers)',
    )


def cmd_study(args: argparse.Namespace) -> int:
    """Run the study (or all); progress on stderr, each study's summary on stdout."""
    if Path(args.out).exists():  # a folder that is there but cannot be written: before the compute
        check_output_dir(args.out, '--out')
    for r in run_study(args.name, Path(args.out), args.duration, args.jobs, args.scheduler):
        print(f'== study {r.name} ({r.wall_time:.1f} s) -> {r.out}')
        for line in r.summary:
            print(line)
    return 0
