"""``rrsa simulate | stability | spectral``: the in-process engine and its analyses.

``simulate SCENARIO`` runs a scenario and prints the metrics JSON (the scenario as the run script takes
it, first; ``--scenario`` is the same); ``stability`` the poles of the bench
and of the HIL loop and their gain, phase and delay margins (loop broken at the Kollmorgen current
where it enters the bench, key ``margins``, see :mod:`rrsa_hil.sim.stability`); ``spectral`` the
metrics predicted from the road PSD (no time simulation). (``rrsa scenarios``:
:mod:`rrsa_hil.cli.scenarios`, which imports no numerics.)
"""

from __future__ import annotations

import argparse
import sys

from rrsa_hil.config import scenario
from rrsa_hil.config.run import RunConfig, build_config
from rrsa_hil.output import UsageError, add_run_arguments, check_output_file, emit, parse_sets
from rrsa_hil.sim import spectral, stability
from rrsa_hil.sim.engine import RunResult, realtime_factor, run
from rrsa_msgs_py.exit_codes import ExitCode


def _common(p: argparse.ArgumentParser, scenario_required: bool = True) -> None:
    """The scenario (positional, as ``run_graph.sh`` takes it, or ``--scenario``), ``--set``, ``--json``."""
    need = 'required, here or as --scenario' if scenario_required else 'default: none, the parameters alone'
    p.add_argument(
        'scenario_arg',
        nargs='?',
        default=None,
        metavar='SCENARIO',
        help=f'installed scenario name (rrsa scenarios lists them) or scenario YAML path ({need})',
    )
    p.add_argument(
        '--scenario',
        default=None,
        metavar='SCENARIO',
        help='the scenario as an option, the same as SCENARIO (default: none)',
    )
    p.add_argument(
        '--set',
        action='append',
        metavar='NAME=VALUE',
        help='override node.parameter in its own unit (repeatable), e.g. bench_plant.damping=1500 (Ns/m) '
        "(default: none, the scenario's values)",
    )
    p.add_argument('--json', default='-', metavar='PATH', help="write the JSON here (default '-': stdout)")
    p.set_defaults(scenario_required=scenario_required)


def scenario_of(args: argparse.Namespace) -> str | None:
    """The scenario of the command line: ``SCENARIO`` or ``--scenario`` (one of them, or both the same);
    :class:`UsageError` when they differ, or when none is given and the command needs one."""
    given = {s for s in (args.scenario_arg, args.scenario) if s is not None}
    if len(given) > 1:
        msg = f'two scenarios given: {args.scenario_arg} and --scenario {args.scenario}; give one'
        raise UsageError(msg)
    if not given and args.scenario_required:
        msg = 'a scenario is needed: SCENARIO or --scenario SCENARIO (rrsa scenarios lists the installed ones)'
        raise UsageError(msg)
    return given.pop() if given else None


def _config(args: argparse.Namespace) -> RunConfig:
    """The run of the options; the --json destination checked first (a run must not end unwritten)."""
    check_output_file(args.json, '--json')
    # A parameter file (e.g. rrsa identify's bench_params.yaml) sits between the scenario and --set.
    params_file = getattr(args, 'params', None)
    overrides = scenario.load_params_file(params_file) if params_file else {}
    overrides.update(parse_sets(args.set or []))
    for key in ('mode', 'duration', 'seed'):
        val = getattr(args, key, None)
        if val is not None:
            overrides[key] = val
    name = scenario_of(args)
    assert name is not None  # noqa: S101 - narrows the type: a command with a run requires its scenario
    return scenario.load(name, overrides)


def check_simulate(args: argparse.Namespace) -> None:
    """The validation of ``simulate`` / ``spectral`` without the run (``rrsa``'s check-only stage): the
    output path, the scenario, the parameter file and every value."""
    _config(args)


def check_stability(args: argparse.Namespace) -> None:
    """The validation of ``stability`` without the analysis."""
    check_output_file(args.json, '--json')
    values = parse_sets(args.set or [])
    if args.scenario:
        scenario.load(args.scenario, values)
    else:
        build_config(values)


def _progress(k: int, n: int) -> None:
    sys.stderr.write(f'\r[rrsa] step {k}/{n} ({100.0 * k / max(n, 1):5.1f} %)')
    sys.stderr.flush()


def add_simulate_arguments(p: argparse.ArgumentParser) -> None:
    _common(p)
    add_run_arguments(p)
    p.add_argument('--quiet', action='store_true', help='no progress on stderr (default: progress on a terminal)')
    p.add_argument(
        '--params',
        metavar='FILE',
        help='parameter file (node: {ros__parameters: {...}}, e.g. rrsa identify --out DIR: DIR/bench_params.yaml), '
        'applied before --set (default: none)',
    )


def cmd_simulate(args: argparse.Namespace) -> int:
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
    elif res.diverged:
        sys.stderr.write(f'[rrsa] the run left the physical range at t = {(res.steps - 1) / cfg.fs:.4f} s: it stopped there\n')
    emit(res.metrics, args.json)
    return exit_code(res)


def exit_code(res: RunResult) -> int:
    """The exit code of a run, the run script's for the same end: 0 complete, :attr:`ExitCode.TRIPPED`
    (4) on an interlock trip, :attr:`ExitCode.FAILED` (1) when it diverged (the JSON is printed in
    every case, with ``complete`` false)."""
    if res.trip is not None:
        return ExitCode.TRIPPED
    if res.diverged:
        return ExitCode.FAILED
    return ExitCode.OK


def add_stability_arguments(p: argparse.ArgumentParser) -> None:
    _common(p, scenario_required=False)


def cmd_stability(args: argparse.Namespace) -> int:
    check_output_file(args.json, '--json')
    values = parse_sets(args.set or [])
    name = scenario_of(args)
    cfg = scenario.load(name, values) if name else build_config(values)
    emit(stability.analyse(cfg), args.json)
    return 0


def add_spectral_arguments(p: argparse.ArgumentParser) -> None:
    _common(p)
    p.add_argument(
        '--mode',
        choices=('hil', 'vehicle'),
        help="hil (the bench in the loop) or vehicle (the quarter car alone) (default: the scenario's mode)",
    )
    p.set_defaults(duration=None, seed=None)


def cmd_spectral(args: argparse.Namespace) -> int:
    emit(spectral.predict(_config(args)), args.json)
    return 0
