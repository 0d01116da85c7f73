"""Run the node graph on a scenario: the lab's run script (``scripts/run_graph.sh``).

Starts every node as its own process (``ros2 run PKG EXE`` when ``ros2`` is on PATH, else
the very executables ``ros2 run`` would start, from the colcon install), on the
``ROS_DOMAIN_ID`` of the environment or a free one it picks and prints, localhost-only
unless ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is already set; waits for the recorder to close the
bag at the scenario's end; stops every process; prints the metrics JSON computed from the
bag as the last line of stdout. If a node dies or the run stalls, it stops the rest, keeps
the bag, names the node and exits 1; Ctrl-C does the same (exit 130). Exit codes and the
words for a node's end come from :mod:`rrsa_msgs_py.exit_codes`.

Stopping a process is ros2/launch's ladder (:func:`stop_processes`): SIGINT, SIGTERM after
``sigterm_timeout`` (5 s), SIGKILL after another ``sigkill_timeout`` (5 s). The domain lock is
:mod:`rrsa_hil.graph.domain`, the Fast DDS profile :mod:`rrsa_hil.graph.fastdds`.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import IO, Any

import yaml

from rrsa_hil.analysis.report import summary_plots
from rrsa_hil.bag.reader import metrics_of, read_run
from rrsa_hil.bag.repair import needs_repair, repair_bag
from rrsa_hil.config import scenario
from rrsa_hil.config.run import RunConfig
from rrsa_hil.errors import HilError
from rrsa_hil.graph.domain import held_domain, pick_domain
from rrsa_hil.graph.fastdds import fastdds_profile
from rrsa_hil.output import UsageError, emit, parse_sets
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import ExitCode, describe

# held_domain is re-exported: tests import it from here (its home is graph.domain).
__all__ = ['ROOT', 'GraphRun', 'Proc', 'bag_metrics', 'held_domain', 'main', 'stop_processes']

ROOT = Path(__file__).resolve().parents[4]

#: ros2/launch's defaults (``ExecuteLocal``: launch configurations ``sigterm_timeout`` and
#: ``sigkill_timeout``, 5 s each): seconds from SIGINT to SIGTERM, and from SIGTERM to SIGKILL.
SIGTERM_TIMEOUT = 5.0
SIGKILL_TIMEOUT = 5.0


@dataclass
class Proc:
    """A node's process and its open log file."""

    name: str
    popen: subprocess.Popen[bytes]
    log: IO[bytes]


def _signal_group(popen: subprocess.Popen[Any], sig: signal.Signals) -> None:
    """``sig`` to the process group of ``popen`` (its own session: the node and its children)."""
    try:
        os.killpg(popen.pid, sig)
    except ProcessLookupError:
        pass


def stop_processes(
    popens: Sequence[subprocess.Popen[Any]],
    sigterm_timeout: float = SIGTERM_TIMEOUT,
    sigkill_timeout: float = SIGKILL_TIMEOUT,
) -> None:
    """Stop ``popens`` as ``ros2 launch`` stops its processes, and reap them: SIGINT (a node's
    clean shutdown), SIGTERM to those still running ``sigterm_timeout`` s later, SIGKILL to
    those still running another ``sigkill_timeout`` s later. Each signal goes to the process
    group (every process is started in a session of its own)."""
    ladder: tuple[tuple[signal.Signals, float | None], ...] = (
        (signal.SIGINT, sigterm_timeout),
        (signal.SIGTERM, sigkill_timeout),
        (signal.SIGKILL, None),
    )
    for sig, timeout in ladder:
        alive = [p for p in popens if p.poll() is None]
        if not alive:
            return
        for p in alive:
            _signal_group(p, sig)
        deadline = None if timeout is None else time.monotonic() + timeout
        for p in alive:
            try:
                p.wait(timeout=None if deadline is None else max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass


def nodes_for(mode: str) -> list[str]:
    """Nodes of a run, recorder first (it must be subscribed before step 0)."""
    loop = [C.NODE_BENCH_PLANT, C.NODE_COMPENSATOR] if mode == 'hil' else [C.NODE_RRSA_CONTROLLER]
    return [C.NODE_RECORDER, C.NODE_POWER_MONITOR, *loop, C.NODE_QUARTER_CAR, C.NODE_ROAD_PROFILE]


def node_parameters(
    cfg: RunConfig, bag: Path, storage: str, stall_timeout: float, start_timeout: float = 60.0
) -> dict[str, dict[str, Any]]:
    """node -> ros__parameters for a run."""
    run = {'mode': cfg.mode, 'duration': float(cfg.duration), 'use_sim_time': True}
    by = cfg.node_parameters()
    out = {
        C.NODE_ROAD_PROFILE: {**run, **by['road_profile']},
        C.NODE_QUARTER_CAR: {**run, 'vehicle': cfg.vehicle, 'tau_bench': cfg.bench.tau_bench, **by['quarter_car']},
        C.NODE_BENCH_PLANT: {**run, **by['bench_plant']},
        C.NODE_COMPENSATOR: {**run, **by['compensator']},
        C.NODE_RRSA_CONTROLLER: {**run, **by['rrsa_controller'], **by['power_monitor']},
        C.NODE_POWER_MONITOR: {**run, **by['power_monitor']},
        C.NODE_RECORDER: {
            **run,
            'bag': str(bag),
            'storage': storage,
            'stall_timeout': stall_timeout,
            'start_timeout': start_timeout,
            'stats_file': str(bag.parent / 'logs' / 'recorder_stats.json'),
            'comfort_weighting': cfg.comfort_weighting,
        },
    }
    return {n: {'ros__parameters': p} for n, p in out.items() if n in nodes_for(cfg.mode)}


def command(node: str, params_file: Path) -> list[str]:
    """``ros2 run`` command line of a node, or the installed executable itself."""
    pkg = C.NODE_PACKAGES[node]
    tail = ['--ros-args', '--params-file', str(params_file)]
    if shutil.which('ros2') and not os.environ.get('RRSA_NO_ROS2CLI'):
        return ['ros2', 'run', pkg, node, *tail]
    exe = ROOT / 'install' / pkg / 'lib' / pkg / node
    if not exe.exists():
        msg = f'{exe} not found: run scripts/setup.sh (colcon build) first'
        raise HilError(msg)
    return [str(exe), *tail]


class GraphRun:
    """One run of the graph (a context manager that always stops its processes)."""

    def __init__(
        self,
        cfg: RunConfig,
        out: Path,
        storage: str = 'mcap',
        stall_timeout: float = 10.0,
        env: dict[str, str] | None = None,
        quiet: bool = False,
        start_timeout: float = 60.0,
    ) -> None:
        self.cfg = cfg
        # Absolute: the path goes into the nodes' parameters and travels with the bag.
        self.out = out.resolve()
        self.bag = self.out / 'bag'
        self.storage = storage
        self.stall_timeout = stall_timeout
        self.start_timeout = start_timeout
        self.env = dict(os.environ if env is None else env)
        self.quiet = quiet
        self.procs: list[Proc] = []
        self._lock: IO[str] | None = None

    def log(self, text: str) -> None:
        if not self.quiet:
            sys.stderr.write(f'[run_graph] {text}\n')
            sys.stderr.flush()

    def __enter__(self) -> GraphRun:
        try:
            return self._start()
        except BaseException:
            self.__exit__()  # the nodes started so far, the domain lock
            raise

    def _start(self) -> GraphRun:
        self.out.mkdir(parents=True, exist_ok=True)
        if self.bag.exists():
            shutil.rmtree(self.bag)
        if 'ROS_DOMAIN_ID' not in self.env:
            dom, self._lock = pick_domain()
            self.env['ROS_DOMAIN_ID'] = str(dom)
            self.log(f'ROS_DOMAIN_ID={dom} (picked)')
        else:
            self.log(f'ROS_DOMAIN_ID={self.env["ROS_DOMAIN_ID"]} (from the environment)')
        self.env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        self.env.setdefault('PYTHONUNBUFFERED', '1')
        params = node_parameters(self.cfg, self.bag, self.storage, self.stall_timeout, self.start_timeout)
        self.params_file = self.out / 'params.yaml'
        self.params_file.write_text(yaml.safe_dump(params, sort_keys=False))
        (self.out / 'logs').mkdir(exist_ok=True)
        profile = fastdds_profile(self.env, self.out / 'logs')
        if profile is not None:
            self.log(f'Fast DDS profile {profile} (writer heartbeat 50 ms)')
        for node in nodes_for(self.cfg.mode):
            cmd = command(node, self.params_file)
            log = open(self.out / 'logs' / f'{node}.log', 'wb')  # noqa: SIM115 - closed in stop()
            p = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
            self.procs.append(Proc(node, p, log))
        how = ' '.join(command(C.NODE_ROAD_PROFILE, self.params_file)[:3])
        self.log(f'started {", ".join(p.name for p in self.procs)} ({how} ...)')
        return self

    def wait(self, timeout: float | None = None) -> tuple[int, str]:
        """Wait for the recorder to finish; (exit code of the run script, message)."""
        rec = self.procs[0]
        t0 = time.monotonic()
        last_report = t0
        stats = self.out / 'logs' / 'recorder_stats.json'
        while True:
            now = time.monotonic()
            if not self.quiet and now - last_report > 2.0 and stats.exists():
                last_report = now
                try:
                    st = json.loads(stats.read_text())
                    done = int(st['steps'])
                    self.log(
                        f'step {done}/{self.cfg.n_steps} ({100.0 * done / self.cfg.n_steps:.0f} %, '
                        f't = {done / self.cfg.fs:.2f} s of {self.cfg.duration:g} s)'
                    )
                except (ValueError, KeyError, OSError):
                    pass
            rc = rec.popen.poll()
            if rc is not None:
                if rc == ExitCode.OK:
                    return ExitCode.OK, 'run complete'
                if rc == ExitCode.STALLED:
                    return ExitCode.FAILED, f'recorder: {self._last_error(rec) or "the run stalled"}; see {self.out / "logs"}'
                return ExitCode.FAILED, self.describe_exit(rec, rc)
            for p in self.procs[1:]:
                prc = p.popen.poll()
                if prc is not None:
                    return ExitCode.FAILED, self.describe_exit(p, prc)
            if timeout is not None and time.monotonic() - t0 > timeout:
                return ExitCode.FAILED, f'run did not finish within {timeout:.0f} s'
            time.sleep(0.05)

    def _log_lines(self, p: Proc) -> tuple[Path, list[str]]:
        """Node ``p``'s log file and its lines so far."""
        log = self.out / 'logs' / f'{p.name}.log'
        p.log.flush()
        return log, log.read_text(errors='replace').splitlines() if log.exists() else []

    def _last_error(self, p: Proc) -> str:
        """The text of the last ERROR line of node ``p``'s log ('' if none)."""
        errors = [line.split(']: ', 1)[-1] for line in self._log_lines(p)[1] if line.startswith('[ERROR]')]
        return errors[-1] if errors else ''

    def describe_exit(self, p: Proc, code: int) -> str:
        """One sentence on why node ``p`` ended (its TRIP or WATCHDOG line when it left one)."""
        log, lines = self._log_lines(p)
        cause = ''
        for line in lines:
            for tag in ('TRIP:', 'WATCHDOG:'):
                if tag in line:
                    cause = line[line.index(tag) :]
        return f'node {p.name} {describe(code)}' + (f': {cause}' if cause else '') + f' (log {log})'

    def stop(self) -> None:
        """Stop every process: the loop nodes first, then the recorder once it has taken what was
        still on its way to it (it may lag the loop by a few hundred steps; stopping it at once
        would lose them from the bag)."""
        rec, nodes = self.procs[:1], self.procs[1:]
        stop_processes([p.popen for p in nodes])
        if rec and rec[0].popen.poll() is None:
            self._drain()
        stop_processes([p.popen for p in rec])
        for p in self.procs:
            p.log.close()

    def _drain(self, quiet_s: float = 1.2, limit_s: float = 5.0) -> None:
        """Until the recorder's message count (its progress file, every 0.5 s) stops growing."""
        stats = self.out / 'logs' / 'recorder_stats.json'

        def received() -> int | None:
            try:
                n = json.loads(stats.read_text()).get('messages')
            except (OSError, ValueError, AttributeError):
                return None
            return int(n) if isinstance(n, int) else None

        t0 = time.monotonic()
        last, since = received(), t0
        while self.procs[0].popen.poll() is None and time.monotonic() - t0 < limit_s:
            time.sleep(0.1)
            now, n = time.monotonic(), received()
            if n != last:
                last, since = n, now
            elif now - since > quiet_s:
                return

    def __exit__(self, *exc: object) -> None:
        self.stop()
        if self.bag.is_dir():
            # The run's parameters travel with the bag (analysis needs masses, limits, ratios).
            shutil.copy(self.params_file, self.bag / 'rrsa_params.yaml')
        if self._lock is not None:
            self._lock.close()
            self._lock = None


def bag_metrics(bag: Path, cfg: RunConfig) -> dict[str, Any]:
    """The run's metrics (the JSON the run script prints) computed from its bag."""
    limit = cfg.controller.current_limit if cfg.mode == 'hil' else None
    return metrics_of(read_run(bag), cfg.quarter_car.static_load, limit, cfg.comfort_weighting)


def _interrupt(signum: int, frame: FrameType | None) -> None:
    """SIGTERM handler of the run script: stop the run as Ctrl-C does."""
    raise KeyboardInterrupt


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='run_graph.sh', description='Run the RRSA node graph on a scenario.')
    ap.add_argument('scenario', nargs='?', default='iso_b_70')
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE')
    ap.add_argument('--duration', type=float)
    ap.add_argument('--seed', type=int)
    ap.add_argument('--mode', choices=('hil', 'vehicle'))
    ap.add_argument('--out', type=Path)
    ap.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    ap.add_argument(
        '--stall-timeout',
        type=float,
        default=10.0,
        help='s without a loop message, once running, before the recorder ends the run',
    )
    ap.add_argument(
        '--start-timeout', type=float, default=60.0, help='s to the first loop message before the recorder ends the run'
    )
    ap.add_argument('--no-plots', action='store_true')
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """The run script; returns its exit code (an :class:`ExitCode`)."""
    args = _parser().parse_args(argv)
    # SIGTERM stops the run like Ctrl-C: every node stopped, the bag closed.
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        overrides = parse_sets(args.set)
        for key in ('duration', 'seed', 'mode'):
            if getattr(args, key) is not None:
                overrides[key] = getattr(args, key)
        cfg = scenario.load(args.scenario, overrides)
    except (UsageError, HilError, ValueError) as exc:
        sys.stderr.write(f'run_graph: error: {exc}\n')
        return ExitCode.USAGE
    out = args.out or ROOT / 'runs' / f'{cfg.name}-{time.strftime("%Y%m%d-%H%M%S")}'
    code, message = int(ExitCode.FAILED), ''
    interrupted = False
    t0 = time.monotonic()
    with GraphRun(cfg, out, args.storage, args.stall_timeout, start_timeout=args.start_timeout) as run:
        try:
            code, message = run.wait(timeout=max(120.0, cfg.duration * 200.0))
        except KeyboardInterrupt:
            interrupted, code, message = True, ExitCode.INTERRUPTED, 'interrupted (Ctrl-C): stopping every node'
    wall = time.monotonic() - t0
    sys.stderr.write(f'[run_graph] {message}; {cfg.n_steps} steps of {cfg.duration:g} s in {wall:.1f} s wall\n')
    if needs_repair(run.bag):
        rep = repair_bag(run.bag)
        sys.stderr.write(
            f'[run_graph] recorder did not close the bag: rebuilt it from what was on disk '
            f'({sum(rep.counts.values())} messages; original kept in {rep.partial})\n'
        )
    if not run.bag.exists():
        sys.stderr.write(f'[run_graph] no bag at {run.bag}\n')
        return code or ExitCode.FAILED
    try:
        metrics = bag_metrics(run.bag, cfg)
    except Exception as exc:  # noqa: BLE001 - report and keep the exit code
        sys.stderr.write(f'[run_graph] could not analyse the bag: {exc}\n')
        return code or ExitCode.FAILED
    if not args.no_plots:
        try:
            for png in summary_plots(run.bag, out):
                sys.stderr.write(f'[run_graph] plot {png}\n')
        except ImportError:  # no matplotlib: the metrics still count
            pass
    sys.stderr.write(f'[run_graph] bag {run.bag}\n')
    if interrupted:
        return code
    emit(metrics, '-')
    return code


if __name__ == '__main__':
    sys.exit(main())
