"""The ``rrsa`` command line: a lazy command registry.

:data:`COMMANDS` maps each command to the module that implements it, the function adding its
arguments and its handler. A command's module is imported only when that command runs (or its
``--help`` is asked), so ``rrsa --help`` imports neither numpy, scipy, matplotlib nor rclpy.

Bad input (unknown scenario or parameter, wrong type, out of range, a bad option, a path that
cannot be read or written) gives one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import os
import signal
import sys
from types import FrameType


def _interrupted_outside_main(signum: int, frame: FrameType | None) -> None:
    """Ctrl-C where :func:`main` cannot catch it (its modules loading): one line, 130."""
    os.write(2, b'rrsa: interrupted\n')
    os._exit(130)


#: The console script installs :func:`_interrupted_outside_main` from its first line (a Ctrl-C while the
#: modules below load, seconds on a loaded PC, is no traceback); :func:`main` takes Ctrl-C itself.
_EARLY = os.path.basename(sys.argv[0]) == 'rrsa' and signal.getsignal(signal.SIGINT) is signal.default_int_handler
if _EARLY:
    signal.signal(signal.SIGINT, _interrupted_outside_main)

import argparse  # noqa: E402
import importlib  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from dataclasses import dataclass  # noqa: E402

from rrsa_hil import version  # noqa: E402
from rrsa_hil.errors import HilError  # noqa: E402
from rrsa_hil.output import OneLineParser, UsageError  # noqa: E402
from rrsa_msgs_py.oneline import one_line  # noqa: E402
from rrsa_msgs_py.params import ParameterError  # noqa: E402


@dataclass(frozen=True)
class Command:
    """One ``rrsa`` command: ``module`` (imported when it runs) holds ``add_arguments(parser)`` and
    ``handler(args) -> exit code``; a ``raw`` command's handler parses its own ``argv`` instead."""

    module: str
    add_arguments: str
    handler: str
    help: str
    raw: bool = False
    #: The module's ``check(args) -> None`` that validates the parsed options (files loaded, values
    #: checked) without doing the work, for :func:`main`'s ``check_only`` ('': parsing is all there is;
    #: a raw command's ``check(argv) -> exit code`` parses too).
    check: str = ''

    def __post_init__(self) -> None:
        if self.raw and not self.check:  # check_only could not parse its argv (the fuzz of command lines)
            msg = f'raw command {self.module} needs its check function'
            raise ValueError(msg)


COMMANDS: dict[str, Command] = {
    'simulate': Command(
        'rrsa_hil.cli.sim',
        'add_simulate_arguments',
        'cmd_simulate',
        'run a scenario in the in-process engine, print metrics JSON',
        check='check_simulate',
    ),
    'stability': Command(
        'rrsa_hil.cli.sim',
        'add_stability_arguments',
        'cmd_stability',
        'poles and margins of the bench and of the HIL loop',
        check='check_stability',
    ),
    'spectral': Command(
        'rrsa_hil.cli.sim',
        'add_spectral_arguments',
        'cmd_spectral',
        'metrics predicted from the road PSD (no time simulation)',
        check='check_simulate',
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
    'bench-emulator': Command(
        'rrsa_hil.cli.emulator',
        'add_arguments',
        'cmd_bench_emulator',
        'the bench plant behind the bench link (UDP) on its own wall clock, for bench_io and new I/O units',
    ),
    'lifecycle': Command(
        'rrsa_hil.cli.lifecycle',
        '',
        'run_lifecycle',
        'get/set the state of a managed node, e.g. bench_io (like ros2 lifecycle)',
        raw=True,
        check='check_lifecycle',
    ),
    'param': Command(
        'rrsa_hil.cli.param',
        '',
        'run_param',
        'get/set/list parameters of a running node (like ros2 param)',
        raw=True,
        check='check_param',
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


def main(argv: Sequence[str] | None = None, *, check_only: bool = False) -> int:
    """``rrsa`` with ``argv`` (default ``sys.argv[1:]``); returns the exit code. ``check_only``: the parse
    and validate stage only (the options parsed, the command's files loaded and values checked by its
    ``check`` function, nothing run): 0, or 2 with the one error line a run would print."""
    if _EARLY and signal.getsignal(signal.SIGINT) is _interrupted_outside_main:
        signal.signal(signal.SIGINT, signal.default_int_handler)  # from here a KeyboardInterrupt, caught below
    try:
        return _main(list(sys.argv[1:] if argv is None else argv), check_only)
    except KeyboardInterrupt:  # outside the command's own handling (the raw commands' parsing, say)
        sys.stderr.write('rrsa: interrupted\n')
        return 130
    finally:
        if _EARLY:
            # The command is over: a Ctrl-C now has nothing to stop. Ignored, as the run script does: the
            # interpreter's teardown resets the handler to the default, which would end the process with
            # -SIGINT instead of its exit code.
            signal.signal(signal.SIGINT, signal.SIG_IGN)


def _main(argv: list[str], check_only: bool) -> int:
    cmd = COMMANDS.get(argv[0]) if argv else None
    if cmd is not None and cmd.raw:
        if check_only:
            return int(getattr(importlib.import_module(cmd.module), cmd.check)(argv[1:]))
        return int(_handler(cmd)(argv[1:]))
    try:
        ap = build_parser(argv[0] if cmd is not None else None)
        args = ap.parse_args(argv)
        if check_only:
            if cmd is not None and cmd.check:
                getattr(importlib.import_module(cmd.module), cmd.check)(args)
            return 0
        return int(args.func(args))
    except (UsageError, ParameterError, HilError) as exc:
        sys.stderr.write(f'rrsa: error: {one_line(str(exc))}\n')
        return 2
    except OSError as exc:
        # A path the command was given that the checks above did not catch (a file vanished, a
        # permission changed meanwhile): one line naming it, not a traceback.
        if exc.filename is None:
            raise
        sys.stderr.write(f'rrsa: error: {one_line(f"{exc.filename}: {exc.strerror or exc}")}\n')
        return 2
    except SystemExit as exc:  # argparse: --help (0) or its one-line usage error (2), already printed
        if check_only:
            return int(exc.code or 0)
        raise
    except KeyboardInterrupt:
        sys.stderr.write('rrsa: interrupted\n')
        return 130


if __name__ == '__main__':
    sys.exit(main())
