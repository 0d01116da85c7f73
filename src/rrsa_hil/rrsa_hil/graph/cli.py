"""Run the node graph on a scenario: the lab's run script (``scripts/run_graph.sh``, ``python -m rrsa_hil.graph.cli``).

Starts every node as its own process (:class:`~rrsa_hil.graph.run.GraphRun`), on ``--domain`` or the
``ROS_DOMAIN_ID`` of the environment (read as rcl reads it, :func:`~rrsa_hil.graph.domain.parse_domain_id`:
unset or empty picks a free domain and prints it; anything else that is not a domain ID is refused
before anything starts, exit 2), localhost-only unless ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is already set;
waits for the recorder to close the bag at the scenario's end; stops every process; prints the metrics
JSON computed from the bag as the last line of stdout. If a node dies or the run stalls, it stops the
rest, keeps the bag, names the node and exits 1 (4, :attr:`ExitCode.TRIPPED`, when the bench's interlock
tripped: ``rrsa simulate``'s code for the same trip); Ctrl-C, SIGTERM and SIGHUP stop it at any
moment (exit 130, see :func:`main`). Exit codes and the words for a node's end come from
:mod:`rrsa_msgs_py.exit_codes`. Every option is checked once,
before anything starts (:meth:`~rrsa_hil.graph.options.GraphOptions.validate`): one line, exit 2.

Stopping a process is ros2/launch's ladder (:func:`rrsa_hil.graph.processes.stop_processes`). The
domain lock is :mod:`rrsa_hil.graph.domain`, the Fast DDS profile :mod:`rrsa_hil.graph.fastdds`.

Disk: a run whose bag will not fit on ``--out``'s file system is refused before it starts, with both
figures (:func:`check_disk_space`, exit 2). A disk that fills during the run stops the recorder with
one line naming the disk and the step reached (:attr:`ExitCode.DISK_FULL`, the run script's exit code
too); the bag is repaired (:func:`rrsa_hil.bag.repair.repair_bag`) and keeps its ``rrsa_params.yaml``
(copied atomically by the recorder at the start); the cleanup does not fail on the full disk (no plots then).

No run outlives its launcher, and no run overwrites another:

* SIGTERM and SIGHUP (a closed terminal, a dropped ssh session) stop the run as Ctrl-C does.
  A SIGKILL of the launcher cannot be caught: each node then stops by itself (the kernel's
  parent-death signal, and a watch of the launcher's pid, ``LAUNCHER_PID_ENV``; see
  ``rrsa_msgs_py.lockstep.run_node``), and the recorder closes the bag. A node whose run is
  complete leaves by itself too.
* Before starting, the launcher asks its domain which nodes are alive
  (:func:`~rrsa_hil.graph.domain.nodes_on_domain`). Nodes of the graph found there (orphans of
  a killed run, a graph started by hand) would join this run: with a domain given it refuses
  with one line naming them (exit 2); on a domain it picked itself it says so and picks another.
* ``--out`` must be empty or new, and is locked for the whole run; every run marks its folder
  (``run.json``), and ``--force`` replaces only a folder holding that marker and nothing a run does
  not write (:mod:`rrsa_hil.graph.outdir`). The default ``runs/<scenario>-<time>`` gets a ``-2``,
  ``-3``, ... suffix when it exists. An ``--out`` that cannot be created or written gives one line, exit 2.

A graph across hosts: ``--nodes NAME[,NAME...]`` starts only those nodes here; another host runs the
rest with its own launcher, on the same ROS domain (``--domain N`` or ``ROS_DOMAIN_ID``: required, as a
domain picked here would not be the other host's). ``--peers ADDR[,ADDR...]`` adds those hosts to
discovery (``ROS_STATIC_PEERS``; it stays ``LOCALHOST`` for everything else), ``--discovery subnet``
opens it to the LAN (:func:`rrsa_hil.graph.domain.set_discovery`). The start gate of every node counts
remote subscribers as local ones (DDS matching knows no hosts), so both sides start together. The side
without the recorder ends when each of its nodes has made its ``n_steps`` and left (exit 0; one line
says the bag is on the other host); it ends the run itself if none of its nodes starts within
``--start-timeout``. When a node of this host stops on a watchdog or the recorder on a stall, the
launcher asks the domain which of the other host's nodes are gone
(:func:`rrsa_hil.graph.domain.absent_nodes`) and names them: ``[graph] remote node bench_plant (other
host) vanished at step 849`` (exit 1; 4 when the bag shows that remote bench's trip). ``--compose`` is
refused with ``--nodes``: the composed executable builds the whole loop.

``--live [PORT]`` also starts the live view (:mod:`rrsa_hil.nodes.live_view`, a Foxglove WebSocket
server on ``PORT``, default 8765), first, with its own parameter file (``logs/live_view_params.yaml``).
It is outside the run: nothing waits for it, its exit is logged and is no failure of the run, and it is
stopped with the loop nodes.
"""

from __future__ import annotations

import signal

#: Stop signals that came before :class:`StopSignals` could be imported (the standard library's own
#: modules below load first: a Ctrl-C 0.07 s after the start gave a KeyboardInterrupt traceback).
_FIRST: list[int] = []
if __name__ == '__main__':
    for _sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        if _sig == signal.SIGTERM or signal.getsignal(_sig) is not signal.SIG_IGN:
            signal.signal(_sig, lambda signum, frame: _FIRST.append(signum))

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from rrsa_hil.graph.processes import STOP_SIGNALS, Interrupted, StopSignals  # noqa: E402

#: The run script's stop signals, caught from its first line on: a Ctrl-C while the modules below
#: load (a few seconds on a loaded PC) is a run interrupted before it started, not a traceback.
_EARLY: StopSignals | None = StopSignals().install() if __name__ == '__main__' else None
for _signum in _FIRST:  # recorded by the handler of the first lines: now StopSignals's to act on
    signal.raise_signal(_signum)

from rrsa_hil.analysis.report import summary_plots  # noqa: E402
from rrsa_hil.bag.io import BAG_SIZE_SAFETY, describe_disk, existing_parent, expected_bag_bytes  # noqa: E402
from rrsa_hil.bag.reader import read_timing, read_trip  # noqa: E402
from rrsa_hil.bag.repair import needs_repair, repair_bag  # noqa: E402
from rrsa_hil.bag.runfiles import LOGS_DIR  # noqa: E402
from rrsa_hil.config.run import RunConfig  # noqa: E402
from rrsa_hil.errors import HilError  # noqa: E402
from rrsa_hil.graph.domain import DISCOVERY_RANGES, MAX_DOMAIN_ID, DiscoveryError, DomainBusy  # noqa: E402
from rrsa_hil.graph.options import STORAGES, GraphOptions  # noqa: E402
from rrsa_hil.graph.outdir import OutDirError, unique_out  # noqa: E402
from rrsa_hil.graph.plan import COMPOSE_MODES, COMPRESSIONS, ROOT  # noqa: E402
from rrsa_hil.graph.progress import bag_metrics, empty_bag, empty_metrics, recorder_progress, timing_line  # noqa: E402
from rrsa_hil.graph.run import GraphRun  # noqa: E402
from rrsa_hil.output import OneLineParser, UsageError, add_run_arguments, emit  # noqa: E402
from rrsa_msgs_py import contract as C  # noqa: E402
from rrsa_msgs_py.envvars import EXECUTORS, RT_ENV  # noqa: E402
from rrsa_msgs_py.exit_codes import ExitCode  # noqa: E402
from rrsa_msgs_py.oneline import one_line  # noqa: E402

#: Bytes a run takes besides its bag: node logs, parameter files, the recorder's reserve (1 MiB).
RUN_OVERHEAD_BYTES = 3_000_000


def check_disk_space(out: Path, cfg: RunConfig, storage: str = 'mcap', compressed: bool = True) -> None:
    """Refuse a run whose bag will not fit on ``out``'s file system (:class:`UsageError`, both figures):
    the measured bag rate (:func:`rrsa_hil.bag.io.expected_bag_bytes`, zstd for MCAP) times
    :data:`BAG_SIZE_SAFETY`, plus :data:`RUN_OVERHEAD_BYTES`."""
    rate = expected_bag_bytes(cfg.mode, 1.0, compressed=storage == 'mcap' and compressed)
    need = rate * cfg.duration * BAG_SIZE_SAFETY + RUN_OVERHEAD_BYTES
    try:
        free = shutil.disk_usage(existing_parent(out)).free
    except OSError:  # an unusable --out is reported when the run creates it
        return
    if need > free:
        msg = (
            f'not enough disk space for the run on {describe_disk(out)}: {free / 1e6:.1f} MB free, '
            f'the run needs about {need / 1e6:.1f} MB ({cfg.duration:g} s at {rate / 1e6:.1f} MB per simulated second '
            f'x {BAG_SIZE_SAFETY:g} margin + {RUN_OVERHEAD_BYTES / 1e6:.0f} MB); free some space, '
            'pick another --out or a shorter --duration'
        )
        raise UsageError(msg)


def _parser() -> argparse.ArgumentParser:
    # One line for a bad option too (the rrsa commands' parser), not argparse's usage block.
    ap = OneLineParser(prog='run_graph.sh', description='Run the RRSA node graph on a scenario.')
    ap.add_argument(
        'scenario',
        nargs='?',
        default='iso_b_70',
        metavar='SCENARIO',
        help='installed scenario name (rrsa scenarios lists them) or scenario YAML path (default iso_b_70)',
    )
    ap.add_argument(
        '--set',
        action='append',
        default=[],
        metavar='NODE.PARAM=VALUE',
        help='override a node parameter in its own unit (repeatable), e.g. bench_plant.damping=1500 (Ns/m) '
        "(default: none, the scenario's values)",
    )
    ap.add_argument(
        '--params',
        type=Path,
        metavar='FILE',
        help="parameter file (node: {ros__parameters: {...}}, e.g. rrsa identify's bench_params.yaml), "
        'applied before --set (default: none)',
    )
    add_run_arguments(ap)
    ap.add_argument(
        '--out',
        type=Path,
        metavar='DIR',
        help='output folder: new or empty (default runs/<scenario>-<time>, -2, -3, ... when taken); locked for the whole run',
    )
    ap.add_argument(
        '--force',
        action='store_true',
        help="replace a previous run's output in --out: a folder with its run.json and nothing, at any depth, "
        'that a run does not write (default: off, --out must be new or empty)',
    )
    ap.add_argument(
        '--storage',
        choices=STORAGES,
        default='mcap',
        help="the bag's rosbag2 storage (default %(default)s)",
    )
    ap.add_argument(
        '--stall-timeout',
        type=float,
        default=10.0,
        metavar='S',
        help='s without a loop message, once running, before the recorder ends the run (default %(default)g s)',
    )
    ap.add_argument(
        '--start-timeout',
        type=float,
        default=60.0,
        metavar='S',
        help='s to the first loop message before the recorder ends the run (default %(default)g s)',
    )
    ap.add_argument(
        '--no-plots',
        action='store_true',
        help="no summary plots (PNG) in --out at the run's end (default: plots on)",
    )
    ap.add_argument(
        '--compose',
        nargs='?',
        const='loop',
        choices=COMPOSE_MODES,
        default=None,
        help='the loop nodes in one process (loop, the default of --compose; the recorder in its own) '
        'or the recorder too (all) (default without it: one process per node)',
    )
    ap.add_argument(
        '--compression',
        choices=COMPRESSIONS,
        default=None,
        help="the bag's MCAP chunk compression (default zstd; none with --rate: it keeps the pace)",
    )
    ap.add_argument(
        '--executor',
        choices=EXECUTORS,
        default=None,
        help="how the nodes spin: the wait-set loop or rclpy's events executor (default waitset)",
    )
    ap.add_argument(
        '--rate',
        type=float,
        default=None,
        metavar='FACTOR',
        help='pace the loop to the wall clock, a factor of real time: 1.0 real time, 0.25 quarter speed '
        '(default: not paced, as fast as it goes)',
    )
    ap.add_argument(
        '--rt',
        action='store_true',
        help='with --rate: the loop thread under SCHED_FIFO (priority 50), on one core, memory locked, '
        'where the system allows (else one line says what was refused) (default: off)',
    )
    ap.add_argument(
        '--live',
        nargs='?',
        type=int,
        const=8765,
        default=None,
        metavar='PORT',
        help='watch the run in Foxglove: a live view on ws://localhost:PORT, a TCP port 1..65535 '
        '(default: no live view; PORT 8765 when --live comes without one)',
    )
    ap.add_argument(
        '--nodes',
        metavar='NAME[,NAME...]',
        help='run only these nodes of the graph on this host (the others on another host, same --domain): '
        'bench_plant, road_profile, quarter_car, compensator, power_monitor, recorder (default: all)',
    )
    ap.add_argument(
        '--peers',
        metavar='ADDR[,ADDR...]',
        help='hosts to discover besides this one (ROS_STATIC_PEERS; discovery stays off the rest of the network) (default: none)',
    )
    ap.add_argument(
        '--discovery',
        choices=DISCOVERY_RANGES,
        default=None,
        help='localhost (default: this machine and the --peers) or subnet (multicast discovery on the LAN)',
    )
    ap.add_argument(
        '--bench',
        metavar='udp://HOST:PORT|emulator',
        default=None,
        help="the real bench in the loop: bench_io (a managed node) in bench_plant's place, talking to the lab's "
        'I/O unit at udp://HOST:PORT, or to rrsa bench-emulator started here at --rate (default 1.0 = 4 kHz)',
    )
    ap.add_argument(
        '--lockstep-check',
        action='store_true',
        help='with --bench emulator: its tick n waits for the command of tick n-1 (the run equals rrsa simulate)',
    )
    ap.add_argument(
        '--domain',
        metavar='N',
        help=f'ROS domain ID of the run (0..{MAX_DOMAIN_ID}; default: ROS_DOMAIN_ID, else a free one picked here); '
        'a run across hosts needs the same one on every host',
    )
    return ap


def _error(exc: Exception) -> None:
    sys.stderr.write(f'run_graph: error: {one_line(str(exc))}\n')


def main(argv: Sequence[str] | None = None, *, check_only: bool = False) -> int:
    """The run script; returns its exit code (an :class:`ExitCode`).

    SIGINT, SIGTERM and SIGHUP (:class:`StopSignals`) stop the run at any moment: during start-up,
    every process started so far is stopped (a run folder claimed gets a 0-step bag); mid-run, every
    node is stopped at once and the recorder closes the bag at the step reached; at the run's end they
    cut nothing short. The exit code is :attr:`ExitCode.INTERRUPTED` unless the bag holds every step
    (the signal came after the run completed), and the metrics JSON is printed all the same, its
    ``trip`` naming the signal. A second signal is counted, and changes nothing: the stop is already
    on its way (well under a second).

    ``check_only``: the parse and validate stage only (every option, the scenario, parameter and road
    files; nothing started, no folder made): 0, or :attr:`ExitCode.USAGE` with the one error line.
    """
    signals = _EARLY or StopSignals().install()
    cfg: RunConfig | None = None
    args: argparse.Namespace | None = None
    try:
        signals.arm()  # a signal that came while the modules loaded interrupts here
        args = _parser().parse_args(argv)
        try:
            opts = GraphOptions.from_args(args, os.environ)
            cfg = opts.load_config()
            opts.validate(cfg.mode)
        except (UsageError, HilError, ValueError) as exc:  # an option, a scenario or parameter file that does not load
            signals.disarm()  # refused: a signal from here on interrupts nothing (and adds no second line)
            _error(exc)
            return ExitCode.USAGE
        if check_only:
            return ExitCode.OK
        return _run(cfg, opts, signals)
    except Interrupted as exc:  # before a run folder was claimed: nothing was started
        signals.disarm()
        if cfg is None:
            try:  # the scenario's steps, for the lines that count them (not the road file again: it may be long)
                args = args or _parser().parse_args(argv)
                cfg = GraphOptions.from_args(args, os.environ).load_config(check_files=False)
            except (UsageError, HilError, ValueError, SystemExit):
                pass
        return _not_started(exc.signame, cfg)
    finally:
        signals.disarm()
        if signals is not _EARLY:
            signals.restore()


def _not_started(signame: str, cfg: RunConfig | None) -> int:
    """A signal before the run started: one line, the 0-step metrics JSON, exit 130."""
    of = f' of {cfg.n_steps} steps (t = 0.0000 s of {cfg.duration:g} s reached)' if cfg is not None else ' steps'
    _say(f'interrupted ({signame}) before the run started: nothing was started; 0{of}')
    emit(empty_metrics(cfg, _cause(signame)), '-')
    return ExitCode.INTERRUPTED


def _cause(signame: str) -> str:
    """The metrics JSON's ``trip`` cause of a run stopped by ``signame``."""
    return f'interrupted ({signame})'


def _say(text: str) -> None:
    try:
        sys.stderr.write(f'[run_graph] {text}\n')
        sys.stderr.flush()
    except OSError:  # a closed terminal (SIGHUP)
        pass


def _run(cfg: RunConfig, opts: GraphOptions, signals: StopSignals) -> int:
    out = opts.out or ROOT / 'runs' / f'{cfg.name}-{time.strftime("%Y%m%d-%H%M%S")}'
    try:
        if opts.nodes is None or C.NODE_RECORDER in opts.nodes:
            check_disk_space(out, cfg, opts.storage, opts.bag_compression == 'zstd')
    except UsageError as exc:
        _error(exc)
        return ExitCode.USAGE
    code, message = int(ExitCode.FAILED), ''
    t0 = time.monotonic()
    run: GraphRun | None = None
    try:
        if opts.out is None:
            out = unique_out(out)  # never a previous run's folder, even one started the same second
        env = {**os.environ, RT_ENV: '1'} if opts.rt else os.environ
        run = GraphRun.from_options(cfg, dataclasses.replace(opts, out=out), env)
        run.signals = signals
        with run:
            code, message = run.wait(timeout=max(120.0, cfg.duration * 200.0))
            signals.disarm()  # the run ended by itself: a signal now cuts nothing short
    except Interrupted:
        pass  # every process started is stopped (GraphRun.__exit__); the signal is named below
    except (OutDirError, DomainBusy, UsageError, DiscoveryError) as exc:
        _error(exc)
        return ExitCode.USAGE
    except HilError as exc:  # no free domain, no install, a failed graph query: nothing was started
        _error(exc)
        return ExitCode.FAILED
    finally:
        signals.disarm()
    by = signals.first
    if run is None or not run.claimed:
        if by is None:  # cannot happen: only a signal leaves the block above without a run
            return ExitCode.FAILED
        return _not_started(by, cfg)
    if by is not None and not message:  # the signal came before the run ended by itself
        code, message = ExitCode.INTERRUPTED, f'interrupted ({by}): stopped every node'
    wall = time.monotonic() - t0
    if C.NODE_RECORDER not in run.local:
        # The other host records: no bag here to check, analyse or plot.
        _say(f'{message}; {cfg.n_steps} steps of {cfg.duration:g} s in {wall:.1f} s wall')
        _say(
            f'ran part of the graph on this host ({", ".join(run.local)}); the other host runs '
            f'{", ".join(run.remote)}: the bag is on the other host, in the --out of its run; logs here in {run.out / LOGS_DIR}'
        )
        if C.NODE_BENCH_PLANT in run.vanished:
            # Without the bag this host cannot tell a trip from a loss; the recording side can.
            _say(
                'whether the remote bench_plant tripped or was lost: see the launcher on the other '
                'host (exit 4 and a "tripped at step" line when its bag shows a trip)'
            )
        return code
    return _finish(run, cfg, opts, code, message, wall, by)


def _finish(run: GraphRun, cfg: RunConfig, opts: GraphOptions, code: int, message: str, wall: float, by: str | None) -> int:
    """After a run that recorded here: repair the bag if the recorder did not close it (write a 0-step
    one if the run was interrupted before the recorder made it), name a remote bench's trip, print the
    run's line (the steps reached), the plots, the step timing and the metrics JSON (last line of stdout).
    ``by``: the stop signal the launcher got (None: none)."""
    if needs_repair(run.bag):
        try:
            rep = repair_bag(run.bag)
        except (HilError, OSError) as exc:
            _say(f'could not repair the bag {run.bag}: {exc}')
            return code or ExitCode.FAILED
        kept = f'original kept in {rep.partial}' if rep.partial is not None else 'original deleted: the disk was full'
        _say(f'recorder did not close the bag: rebuilt it from what was on disk ({sum(rep.counts.values())} messages; {kept})')
    if not run.bag.exists() and code == ExitCode.INTERRUPTED:
        try:  # stopped before the recorder made its bag: a bag of 0 steps says so to `rrsa analyze` too
            if not run.params_file.is_file():
                run.write_params()
            empty_bag(run.bag, cfg, opts.storage, run.params_file)
        except (HilError, OSError) as exc:
            _say(f'could not write an empty bag {run.bag}: {exc}')
    if not run.bag.exists():
        _say(f'{message}; no bag at {run.bag}')
        return code or ExitCode.FAILED
    if run.vanished and C.NODE_BENCH_PLANT in run.vanished and cfg.mode == 'hil':
        # The other host's bench may have tripped (its ERROR status reached our recorder before it left).
        try:
            found = read_trip(run.bag)
        except Exception:  # noqa: BLE001 - an unreadable bag is reported by the metrics below
            found = None
        if found is not None:
            code = ExitCode.TRIPPED
            _say(f'remote node bench_plant (other host) tripped at step {found["step"]}: {found["cause"]}')
    readable = True
    try:
        metrics: dict[str, Any] = bag_metrics(run.bag, cfg, None if by is None else _cause(by))
    except Exception as exc:  # noqa: BLE001 - report and keep the exit code
        _say(f'{message}; could not analyse the bag: {exc}')
        if by is None:
            return code or ExitCode.FAILED
        # Interrupted: the metrics JSON still ends stdout, with the steps the recorder reported reaching.
        reached_steps = min(max(recorder_progress(run.out) or 0, 0), cfg.n_steps)
        metrics, readable = empty_metrics(cfg, _cause(by), reached_steps), False
    if code == ExitCode.INTERRUPTED and metrics['complete']:
        # Every step was in before the nodes stopped: the run stands, as its metrics say.
        code, message = ExitCode.OK, f'run complete ({by} came after its last step)'
    steps, reached = int(metrics['steps']), float(metrics['duration_reached'])
    _say(f'{message}; {steps} of {cfg.n_steps} steps (t = {reached:.4f} s of {cfg.duration:g} s reached) in {wall:.1f} s wall')
    if opts.plots and steps > 1 and readable:
        try:
            for png in summary_plots(run.bag, run.out):
                _say(f'plot {png}')
        except ImportError:  # no matplotlib: the metrics still count
            pass
        except OSError as exc:  # a full disk: the metrics still count
            _say(f'no plots: {exc.strerror} on {describe_disk(run.out)}')
    if opts.bench is not None:
        link = bench_link_summary(run.out / LOGS_DIR / f'{C.NODE_BENCH_IO}.log')
        if link is not None:
            metrics['bench_link'] = link
            n = max(int(link.get('step', 0)) + 1, 1)
            _say(
                f'bench link ({link.get("bench")}): {link.get("misses")} missed deadlines in {n} steps '
                f'({100.0 * int(link.get("misses", 0)) / n:.2f} %), {link.get("stale_commands")} stale commands, '
                f'round trip p50 {link.get("round_trip_p50_us")} us, p99 {link.get("round_trip_p99_us")} us; '
                f'refused datagrams {link.get("refused")}'
            )
    timing = read_timing(run.bag) if readable else None
    if timing is not None:
        _say(timing_line(timing))
    _say(f'bag {run.bag}')
    emit(metrics, '-')
    return code


def bench_link_summary(log: Path) -> dict[str, Any] | None:
    """bench_io's closing summary (its last ``bench_io: {...}`` line), or None."""
    try:
        lines = [ln for ln in log.read_text(errors='replace').splitlines() if ln.startswith('bench_io: {')]
        found: dict[str, Any] | None = json.loads(lines[-1][len('bench_io: ') :]) if lines else None
    except (OSError, ValueError):
        return None
    return found


def _ignore_stop_signals() -> None:
    """The run is over (every process stopped, the JSON printed): a stop signal now has nothing to stop.

    Why: the interpreter's teardown resets Python's signal handlers to the default action, and a second
    SIGTERM of a double stop that landed there ended the launcher with -15 instead of its exit code."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


if __name__ == '__main__':
    _code = main()
    _ignore_stop_signals()
    sys.exit(_code)
