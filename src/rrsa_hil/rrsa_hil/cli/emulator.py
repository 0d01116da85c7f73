"""``rrsa bench-emulator``: the bench plant behind the bench link (UDP), on its own wall clock.

It stands in for the lab's I/O unit: ``bench_io`` (or a new I/O unit's test harness) talks to it
exactly as to the real bench (docs/bench-in-the-loop.md). The bench parameters are a scenario's
(``--scenario``, ``--set bench_plant.NAME=VALUE``), the same core ``bench_plant`` runs.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from types import FrameType

from rrsa_bench_sim.bench import BenchParams
from rrsa_bench_sim.emulator import BenchEmulator, EmulatorConfig, EmulatorError, EmulatorLog, write_summary
from rrsa_hil.config import scenario
from rrsa_hil.config.run import build_config
from rrsa_hil.output import UsageError, parse_sets


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--host', default='127.0.0.1', help='address to listen on (default 127.0.0.1)')
    p.add_argument('--port', type=int, default=5005, help='UDP port (default 5005; 0: any free port, printed)')
    p.add_argument(
        '--rate',
        type=float,
        default=1.0,
        help='clock rate, a factor of real time: 1.0 = 4 kHz of wall-clock time, 0.25 = 1 kHz (default 1.0)',
    )
    p.add_argument(
        '--fault-time',
        type=float,
        default=4.0,
        metavar='MS',
        help='no command this long (emulator ms) faults the drive (default 4 ms)',
    )
    p.add_argument(
        '--lockstep-check',
        action='store_true',
        help='tick n waits (up to the fault time) for the command of tick n-1: the run equals the lockstep engine',
    )
    p.add_argument('--log', metavar='CSV', help='per-tick log (received command, lateness, state) (default: none)')
    p.add_argument('--ticks', type=int, default=None, help='stop after this count of ticks (default: until SIGINT/SIGTERM)')
    p.add_argument(
        '--scenario', default=None, help='take the bench parameters of this scenario (default: the bench_plant defaults)'
    )
    p.add_argument(
        '--set', action='append', metavar='NAME=VALUE', help='override bench_plant.parameter (repeatable; default: none)'
    )
    p.add_argument('--bench-json', metavar='JSON', help="the bench parameters as a JSON object (the run script's; default: none)")


def cmd_bench_emulator(args: argparse.Namespace) -> int:
    values = parse_sets(args.set or [])
    cfg = scenario.load(args.scenario, values) if args.scenario else build_config(values)
    bench = cfg.bench
    if args.bench_json:
        try:
            bench = BenchParams(**json.loads(args.bench_json))
        except (ValueError, TypeError) as exc:
            msg = f'--bench-json: {exc}'
            raise UsageError(msg) from None
    try:
        econf = EmulatorConfig(args.host, args.port, args.rate, args.fault_time * 1e-3, args.lockstep_check)
    except EmulatorError as exc:
        raise UsageError(str(exc)) from None
    if args.ticks is not None and args.ticks < 1:
        msg = f'--ticks must be at least 1, got {args.ticks}'
        raise UsageError(msg)
    log_path = Path(args.log) if args.log else None
    if log_path is not None and not log_path.parent.is_dir():
        msg = f'--log {args.log}: folder {log_path.parent} does not exist'
        raise UsageError(msg)
    stopping: list[int] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stopping.append(signum)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        emulator = BenchEmulator(econf, bench)
    except EmulatorError as exc:
        raise UsageError(str(exc)) from None
    log = EmulatorLog(log_path) if log_path is not None else None
    emulator.log = log
    try:
        with emulator as emu:
            host, port = emu.address
            mode = ', lockstep check' if econf.lockstep_check else ''
            sys.stderr.write(
                f'bench-emulator: listening on {host}:{port}, {4000 * econf.rate:g} Hz wall clock (rate {econf.rate:g}{mode}), '
                f'drive fault after {args.fault_time:g} ms without a command\n'
            )
            sys.stderr.flush()
            res = emu.serve(lambda: bool(stopping), args.ticks)
            write_summary(sys.stderr, res, emu.refused)
    finally:
        if log is not None:
            log.close()
    return 0
