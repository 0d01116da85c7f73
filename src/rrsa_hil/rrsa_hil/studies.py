"""``rrsa study``: placeholder until the studies land (issue 4)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('name')
    p.add_argument('--out', default='study')


def cmd_study(args: argparse.Namespace) -> int:
    msg = f'study {args.name!r} is not implemented yet'
    raise NotImplementedError(msg)
