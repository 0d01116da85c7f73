"""``rrsa analyze``: placeholder until the analysis lands (issue 4)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('bag')
    p.add_argument('--out')
    p.add_argument('--json', default='-')


def cmd_analyze(args: argparse.Namespace) -> int:
    from .bagsignals import metrics_of, read_bag
    from .cli import emit

    run = read_bag(args.bag)
    emit(metrics_of(run, 4500.0, 90.0), args.json)
    return 0
