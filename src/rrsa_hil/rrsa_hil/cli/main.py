"""The ``rrsa`` command line: a lazy command registry.

:data:`COMMANDS` maps each command to the module that implements it, the function adding its
arguments and its handler. A command's module is imported only when that command runs (or its
``--help`` is asked), so ``rrsa --help`` imports neither numpy, scipy, matplotlib nor rclpy.

Bad input (unknown scenario or parameter, wrong type, out of range, a bad option, a path that
cannot be read or written) gives one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from rrsa_hil import version
from rrsa_hil.errors import HilError
from rrsa_hil.output import OneLineParser, UsageError
from rrsa_msgs_py.params import ParameterError


@dataclass(frozen=True)
class Command:
    """One ``rrsa`` command: ``module`` (imported when it runs) holds ``add_arguments(parser)`` and
    ``handler(args) -> exit code``; a ``raw`` command's handler parses its own ``argv`` instead."""

    module: str
    add_arguments: str
    handler: str
    help: str
    raw: bool = False


COMMANDS: dict[str, Command] = {
    'simulate': Command(
        'rrsa_hil.cli.sim',
        'add_simulate_arguments',
        'cmd_simulate',
        'run a scenario in the in-process engine, print metrics JSON',
    ),
    'stability': Command(
        'rrsa_hil.cli.sim', 'add_stability_arguments', 'cmd_stability', 'poles and margins of the bench and of the HIL loop'
    ),
    'spectral': Command(
        'rrsa_hil.cli.sim',
        'add_spectral_arguments',
        'cmd_spectral',
        'metrics predicted from the road PSD (no time simulation)',
    ),
    'analyze': Command(
        'rrsa_hil.cli.analyze',
        'add_arguments',
        'cmd_analyze',
        'metrics, plots, CSV and a report of a recorded bag (rosbags only)',
    ),
    'identify': Command(
        'rrsa_hil.cli.identify',
        'add_arguments',
        'cmd_identify',
        "fit the bench model's parameters to a recorded run (fit, intervals, plots, parameter file)",
    ),
    'bag': Command(
        'rrsa_hil.cli.bag', 'add_arguments', 'cmd_bag', 'bag tools: repair BAG rebuilds an unclosed bag (a crash, a full disk)'
    ),
    'replay': Command(
        'rrsa_hil.cli.replay',
        'add_arguments',
        'cmd_replay',
        'replay a recorded run with the bag player and record it again (same messages, same metrics)',
    ),
    'compare': Command(
        'rrsa_hil.cli.compare',
        'add_arguments',
        'cmd_compare',
        'the metrics of two runs side by side (run folders, bags or metrics JSON files)',
    ),
    'study': Command('rrsa_hil.cli.study', 'add_arguments', 'cmd_study', "run one of the lab's studies (CSV + PNG + Markdown)"),
    'scenarios': Command('rrsa_hil.cli.scenarios', 'add_arguments', 'cmd_scenarios', 'list the installed scenarios'),
    'param': Command(
        'rrsa_hil.cli.param',
        '',
        'run_param',
        'get/set/list parameters of a running node (like ros2 param)',
        raw=True,
    ),
}


def _handler(cmd: Command) -> Callable[..., int]:
    handler: Callable[..., int] = getattr(importlib.import_module(cmd.module), cmd.handler)
    return handler


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``rrsa`` parser; only ``command``'s module is imported (for its arguments and handler)."""
    ap = OneLineParser(prog='rrsa', description='RRSA HIL bench: engine, analyses and tools.')
    ap.add_argument('--version', action='version', version=f'rrsa {version()}', help="print rrsa's version and exit")
    sub = ap.add_subparsers(dest='command', required=True)
    for name, cmd in COMMANDS.items():
        p = sub.add_parser(name, help=cmd.help, add_help=not cmd.raw)
        if cmd.raw:
            p.add_argument('rest', nargs=argparse.REMAINDER)
        elif name == command:
            module = importlib.import_module(cmd.module)
            getattr(module, cmd.add_arguments)(p)
            p.set_defaults(func=getattr(module, cmd.handler))
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    cmd = COMMANDS.get(argv[0]) if argv else None
    if cmd is not None and cmd.raw:
        return int(_handler(cmd)(argv[1:]))
    try:
        ap = build_parser(argv[0] if cmd is not None else None)
        args = ap.parse_args(argv)
        return int(args.func(args))
    except (UsageError, ParameterError, HilError) as exc:
        sys.stderr.write(f'rrsa: error: {exc}\n')
        return 2
    except OSError as exc:
        # A path the command was given that the checks above did not catch (a file vanished, a
        # permission changed meanwhile): one line naming it, not a traceback.
        if exc.filename is None:
            raise
        sys.stderr.write(f'rrsa: error: {exc.filename}: {exc.strerror or exc}\n')
        return 2
    except KeyboardInterrupt:
        sys.stderr.write('rrsa: interrupted\n')
        return 130


if __name__ == '__main__':
    sys.exit(main())
