"""The ``rrsa`` command line: simulate, stability, spectral, param (and more as they land).

Bad input (unknown scenario or parameter, wrong type, out of range) gives one line on
stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

from rrsa_hil.errors import HilError
from rrsa_hil.output import UsageError, emit, parse_sets
from rrsa_msgs_py.params import ParameterError


def _config(args: argparse.Namespace) -> Any:
    from rrsa_hil.config import scenario

    overrides = parse_sets(args.set or [])
    for key in ('mode', 'duration', 'seed'):
        val = getattr(args, key, None)
        if val is not None:
            overrides[key] = val
    return scenario.load(args.scenario, overrides)


def _progress(k: int, n: int) -> None:
    sys.stderr.write(f'\r[rrsa] step {k}/{n} ({100.0 * k / max(n, 1):5.1f} %)')
    sys.stderr.flush()


def cmd_simulate(args: argparse.Namespace) -> int:
    from rrsa_hil.sim.engine import realtime_factor, run

    cfg = _config(args)
    show = sys.stderr.isatty() and not args.quiet
    res = run(cfg, progress=_progress if show else None)
    if show:
        sys.stderr.write('\n')
    sys.stderr.write(
        f'[rrsa] {cfg.name}: {res.steps} steps ({res.steps / cfg.fs:.2f} s simulated) in '
        f'{res.wall_time:.2f} s, real-time factor {realtime_factor(res):.1f}\n'
    )
    if res.trip is not None:
        sys.stderr.write(f'[rrsa] {res.trip.message}: the run stopped there\n')
    emit(res.metrics, args.json)
    return 0


def cmd_stability(args: argparse.Namespace) -> int:
    from rrsa_hil.config.run import build_config
    from rrsa_hil.sim import stability

    values = parse_sets(args.set or [])
    if args.scenario:
        from rrsa_hil.config import scenario

        cfg = scenario.load(args.scenario, values)
    else:
        cfg = build_config(values)
    emit(stability.analyse(cfg), args.json)
    return 0


def cmd_spectral(args: argparse.Namespace) -> int:
    from rrsa_hil.sim import spectral

    emit(spectral.predict(_config(args)), args.json)
    return 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    from rrsa_hil.config import scenario

    for name in scenario.available():
        print(name)
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='rrsa', description='RRSA HIL bench: engine, analyses and tools.')
    sub = ap.add_subparsers(dest='command', required=True)

    def common(p: argparse.ArgumentParser, scenario_required: bool = True) -> None:
        p.add_argument(
            '--scenario',
            required=scenario_required,
            default=None if not scenario_required else None,
            help='installed scenario name or YAML path',
        )
        p.add_argument(
            '--set',
            action='append',
            metavar='NAME=VALUE',
            help='override node.parameter (repeatable), e.g. bench_plant.damping=1500',
        )
        p.add_argument('--json', default='-', metavar='PATH', help="write the JSON here ('-': stdout)")

    p = sub.add_parser('simulate', help='run a scenario in the in-process engine, print metrics JSON')
    common(p)
    p.add_argument('--mode', choices=('hil', 'vehicle'))
    p.add_argument('--duration', type=float)
    p.add_argument('--seed', type=int)
    p.add_argument('--quiet', action='store_true', help='no progress on stderr')
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser('stability', help='poles of the bench and of the HIL loop')
    common(p, scenario_required=False)
    p.set_defaults(func=cmd_stability)

    p = sub.add_parser('spectral', help='metrics predicted from the road PSD (no time simulation)')
    common(p)
    p.add_argument('--mode', choices=('hil', 'vehicle'))
    p.set_defaults(func=cmd_spectral, duration=None, seed=None)

    p = sub.add_parser('analyze', help='metrics, plots, CSV and a report of a recorded bag (rosbags only)')
    from rrsa_hil.analysis import run as analyze

    analyze.add_arguments(p)
    p.set_defaults(func=analyze.cmd_analyze)

    p = sub.add_parser('study', help="run one of the lab's studies (CSV + PNG + Markdown)")
    from rrsa_hil.studies import registry as studies

    studies.add_arguments(p)
    p.set_defaults(func=studies.cmd_study)

    p = sub.add_parser('scenarios', help='list the installed scenarios')
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser('param', help='get/set/list parameters of a running node (like ros2 param)', add_help=False)
    p.add_argument('rest', nargs=argparse.REMAINDER)
    p.set_defaults(func=None)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == 'param':
        from rrsa_hil.cli.param import run_param

        return run_param(argv[1:])
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
        return int(args.func(args))
    except (UsageError, ParameterError, HilError) as exc:
        sys.stderr.write(f'rrsa: error: {exc}\n')
        return 2
    except KeyboardInterrupt:
        sys.stderr.write('rrsa: interrupted\n')
        return 130


if __name__ == '__main__':
    sys.exit(main())
