"""Run the node graph on a scenario: the lab's run script (``scripts/run_graph.sh``).

Starts every node as its own process (``ros2 run PKG EXE`` when ``ros2`` is on PATH, else
the very executables ``ros2 run`` would start, from the colcon install), on the
``ROS_DOMAIN_ID`` of the environment or a free one it picks and prints, localhost-only
unless ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is already set; waits for the recorder to close the
bag at the scenario's end; stops every process; prints the metrics JSON computed from the
bag as the last line of stdout. If a node dies or the run stalls, it stops the rest, keeps
the bag, names the node and exits 1; Ctrl-C does the same (exit 130).
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import yaml

from rrsa_hil.config.run import RunConfig
from rrsa_hil.errors import HilError
from rrsa_msgs_py import contract as C

ROOT = Path(__file__).resolve().parents[4]


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen[bytes]
    log: IO[bytes]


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


#: Fast DDS profile the run's processes get unless the environment names one: the writers'
#: heartbeat every 50 ms instead of Fast DDS's 3 s. When the recorder falls behind (seven
#: processes on two cores) samples on their way to it are dropped and re-sent after the next
#: heartbeat; with 3 s, the writers of a node that crashed are gone before that repair and
#: the bag misses steps the loop did run.
FASTDDS_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="rrsa_run_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
"""
_PROFILE_VARS = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE')


def fastdds_profile(env: dict[str, str], folder: Path) -> Path | None:
    """Write :data:`FASTDDS_XML` into ``folder`` and point ``env`` at it, unless ``env`` names a
    profile already or selects another RMW; the path written, or None."""
    if any(env.get(v) for v in _PROFILE_VARS) or env.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') not in (
        'rmw_fastrtps_cpp',
        'rmw_fastrtps_dynamic_cpp',
    ):
        return None
    path = folder / 'fastdds.xml'
    path.write_text(FASTDDS_XML)
    for v in _PROFILE_VARS:
        env[v] = str(path)
    return path


def pick_domain(ids: Sequence[int] = range(100, 200)) -> tuple[int, Any]:
    """A domain ID of ``ids`` no other run or test of ours holds (a lock file per ID), and the
    open lock file that holds it (close it to release the ID)."""
    order = list(ids)
    random.shuffle(order)
    for d in order:
        fh = open(f'/tmp/rrsa-domain-{d}.lock', 'w')  # noqa: SIM115 - held for the whole run
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return d, fh
        except OSError:
            fh.close()
    msg = f'no free ROS domain ID in {min(ids)}..{max(ids)}'
    raise HilError(msg)


@contextmanager
def held_domain(ids: Sequence[int] = range(100, 200)) -> Iterator[int]:
    """:func:`pick_domain` for a ``with`` block: the ID is released when the block ends."""
    dom, fh = pick_domain(ids)
    try:
        yield dom
    finally:
        fh.close()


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
        self._lock: Any = None

    def log(self, text: str) -> None:
        if not self.quiet:
            sys.stderr.write(f'[run_graph] {text}\n')
            sys.stderr.flush()

    def __enter__(self) -> GraphRun:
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
        """Wait for the recorder to finish; (exit code, message)."""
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
                if rc == 0:
                    return 0, 'run complete'
                if rc == 3:
                    return 1, f'recorder: {self._last_error(rec) or "the run stalled"}; see {self.out / "logs"}'
                return 1, self.describe_exit(rec, rc)
            for p in self.procs[1:]:
                prc = p.popen.poll()
                if prc is not None:
                    return 1, self.describe_exit(p, prc)
            if timeout is not None and time.monotonic() - t0 > timeout:
                return 1, f'run did not finish within {timeout:.0f} s'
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
        what = {4: 'tripped', 5: 'stopped by its watchdog', -9: 'was killed (SIGKILL)', -15: 'was terminated'}
        verb = what.get(code, f'died (exit code {code})')
        return f'node {p.name} {verb}' + (f': {cause}' if cause else '') + f' (log {log})'

    def stop(self) -> None:
        """Stop every process: the loop nodes first, then the recorder once it has taken what was
        still on its way to it (it may lag the loop by a few hundred steps; stopping it at once
        would lose them from the bag)."""
        rec, nodes = self.procs[:1], self.procs[1:]
        self._interrupt(nodes)
        if rec and rec[0].popen.poll() is None:
            self._drain()
        self._interrupt(rec)
        for p in self.procs:
            p.log.close()

    def _interrupt(self, procs: list[Proc]) -> None:
        """SIGINT ``procs``, SIGKILL those still there after 5 s."""
        for p in procs:
            if p.popen.poll() is None:
                try:
                    os.killpg(p.popen.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + 5.0
        for p in procs:
            try:
                p.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.popen.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.popen.wait()

    def _drain(self, quiet_s: float = 1.2, limit_s: float = 5.0) -> None:
        """Until the recorder's message count (its progress file, every 0.5 s) stops growing."""
        stats = self.out / 'logs' / 'recorder_stats.json'

        def received() -> Any:
            try:
                return json.loads(stats.read_text()).get('messages')
            except (OSError, ValueError):
                return None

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


def bag_metrics(bag: Path, cfg: RunConfig) -> dict[str, Any]:
    from rrsa_hil.bag.reader import metrics_of, read_bag

    return metrics_of(read_bag(bag), cfg.quarter_car.static_load, cfg.controller.current_limit if cfg.mode == 'hil' else None)


def main(argv: Sequence[str] | None = None) -> int:
    from rrsa_hil.config import scenario
    from rrsa_hil.output import UsageError, emit, parse_sets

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
    args = ap.parse_args(argv)
    # SIGTERM stops the run like Ctrl-C: every node stopped, the bag closed.
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        overrides = parse_sets(args.set)
        for key in ('duration', 'seed', 'mode'):
            if getattr(args, key) is not None:
                overrides[key] = getattr(args, key)
        cfg = scenario.load(args.scenario, overrides)
    except (UsageError, HilError, ValueError) as exc:
        sys.stderr.write(f'run_graph: error: {exc}\n')
        return 2
    out = args.out or ROOT / 'runs' / f'{cfg.name}-{time.strftime("%Y%m%d-%H%M%S")}'
    code, message = 1, ''
    interrupted = False
    t0 = time.monotonic()
    with GraphRun(cfg, out, args.storage, args.stall_timeout, start_timeout=args.start_timeout) as run:
        try:
            code, message = run.wait(timeout=max(120.0, cfg.duration * 200.0))
        except KeyboardInterrupt:
            interrupted, code, message = True, 130, 'interrupted (Ctrl-C): stopping every node'
    wall = time.monotonic() - t0
    sys.stderr.write(f'[run_graph] {message}; {cfg.n_steps} steps of {cfg.duration:g} s in {wall:.1f} s wall\n')
    from rrsa_hil.bag.repair import needs_repair, repair_bag

    if needs_repair(run.bag):
        rep = repair_bag(run.bag)
        sys.stderr.write(
            f'[run_graph] recorder did not close the bag: rebuilt it from what was on disk '
            f'({sum(rep.counts.values())} messages; original kept in {rep.partial})\n'
        )
    if not run.bag.exists():
        sys.stderr.write(f'[run_graph] no bag at {run.bag}\n')
        return code or 1
    try:
        metrics = bag_metrics(run.bag, cfg)
    except Exception as exc:  # noqa: BLE001 - report and keep the exit code
        sys.stderr.write(f'[run_graph] could not analyse the bag: {exc}\n')
        return code or 1
    if not args.no_plots:
        try:
            from rrsa_hil.analysis.plots import summary_plots

            for png in summary_plots(run.bag, out):
                sys.stderr.write(f'[run_graph] plot {png}\n')
        except ImportError:
            pass
    sys.stderr.write(f'[run_graph] bag {run.bag}\n')
    if interrupted:
        return code
    emit(metrics, '-')
    return code


if __name__ == '__main__':
    sys.exit(main())
