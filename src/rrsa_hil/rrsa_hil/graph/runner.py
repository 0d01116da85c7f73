"""Run the node graph on a scenario: the lab's run script (``scripts/run_graph.sh``).

Starts every node as its own process (``ros2 run PKG EXE`` when ``ros2`` is on PATH, else
the very executables ``ros2 run`` would start, from the colcon install), on the
``ROS_DOMAIN_ID`` of the environment or a free one it picks and prints, localhost-only
unless ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is already set; waits for the recorder to close the
bag at the scenario's end; stops every process; prints the metrics JSON computed from the
bag as the last line of stdout. If a node dies or the run stalls, it stops the rest, keeps
the bag, names the node and exits 1 (4, :attr:`ExitCode.TRIPPED`, when the bench's interlock
tripped: ``rrsa simulate``'s code for the same trip); Ctrl-C does the same (exit 130). Exit codes and the
words for a node's end come from :mod:`rrsa_msgs_py.exit_codes`.

Stopping a process is ros2/launch's ladder (:func:`stop_processes`): SIGINT, SIGTERM after
``sigterm_timeout`` (5 s), SIGKILL after another ``sigkill_timeout`` (5 s). The domain lock is
:mod:`rrsa_hil.graph.domain`, the Fast DDS profile :mod:`rrsa_hil.graph.fastdds`.

Disk (issue 11): a run whose bag will not fit on ``--out``'s file system is refused before it
starts, with both figures (:func:`check_disk_space`, exit 2). A disk that fills during the run
stops the recorder with one line naming the disk and the step reached (:attr:`ExitCode.DISK_FULL`,
the run script's exit code too); the bag is repaired (:func:`rrsa_hil.bag.repair.repair_bag`) and
keeps its ``rrsa_params.yaml`` (copied atomically by the recorder at the start); the cleanup
does not fail on the full disk (no plots then).

No run outlives its launcher, and no run overwrites another (issue 11):

* SIGTERM and SIGHUP (a closed terminal, a dropped ssh session) stop the run as Ctrl-C does.
  A SIGKILL of the launcher cannot be caught: each node then stops by itself (the kernel's
  parent-death signal, and a watch of the launcher's pid, :data:`LAUNCHER_PID_ENV`; see
  ``rrsa_msgs_py.lockstep.run_node``), and the recorder closes the bag. A node whose run is
  complete leaves by itself too.
* Before starting, the launcher asks its domain which nodes are alive
  (:func:`~rrsa_hil.graph.domain.nodes_on_domain`). Nodes of the graph found there (orphans of
  a killed run, a graph started by hand) would join this run: with a ``ROS_DOMAIN_ID`` from the
  environment it refuses with one line naming them (exit 2); on a domain it picked itself it
  says so and picks another.
* ``--out`` must be empty or new (a non-empty one is refused, exit 2, unless ``--force``, which
  replaces a previous run's output and nothing else), and it is locked for the whole run
  (:data:`OUT_LOCK`, ``flock``): a second run on the same ``--out`` is refused while the first
  runs. The default ``runs/<scenario>-<time>`` gets a ``-2``, ``-3``, ... suffix when it exists.
  An ``--out`` that cannot be created or written gives one line, exit 2.

A graph across hosts (issue 13): ``--nodes NAME[,NAME...]`` starts only those nodes here; another
host runs the rest with its own launcher, on the same ROS domain (``--domain N`` or ``ROS_DOMAIN_ID``:
required, as a domain picked here would not be the other host's). ``--peers ADDR[,ADDR...]`` adds
those hosts to discovery (``ROS_STATIC_PEERS``; it stays ``LOCALHOST`` for everything else),
``--discovery subnet`` opens it to the LAN (:func:`rrsa_hil.graph.domain.set_discovery`). The start
gate of every node counts remote subscribers as local ones (DDS matching knows no hosts), so both
sides start together. The side without the recorder ends when each of its nodes has made its
``n_steps`` and left (exit 0; one line says the bag is on the other host); it ends the run itself if
none of its nodes starts within ``--start-timeout``. When a node of this host stops on a watchdog or
the recorder on a stall, the launcher asks the domain which of the other host's nodes are gone
(:func:`rrsa_hil.graph.domain.absent_nodes`) and names them: ``[graph] remote node bench_plant
(other host) vanished at step 849`` (exit 1; 4 when the bag shows that remote bench's trip).
``--compose`` is refused with ``--nodes``: the composed executable builds the whole loop.

``--live [PORT]`` (issue 15) also starts the live view (:mod:`rrsa_hil.nodes.live_view`, a
Foxglove WebSocket server on ``PORT``, default 8765), first, with its own parameter file
(``logs/live_view_params.yaml``). It is outside the run: nothing waits for it, its exit is
logged and is no failure of the run, and it is stopped with the loop nodes.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import IO, Any

import yaml

from rrsa_hil.analysis.report import summary_plots
from rrsa_hil.bag.io import BAG_SIZE_SAFETY, describe_disk, existing_parent, expected_bag_bytes
from rrsa_hil.bag.reader import metrics_of, read_run, read_timing, read_trip
from rrsa_hil.bag.repair import copy_atomic, needs_repair, repair_bag
from rrsa_hil.config import scenario
from rrsa_hil.config.run import RunConfig
from rrsa_hil.errors import HilError
from rrsa_hil.graph.domain import (
    DISCOVERY_RANGES,
    MAX_DOMAIN_ID,
    DiscoveryError,
    DomainBusy,
    absent_nodes,
    held_domain,
    nodes_on_domain,
    pick_domain,
    set_discovery,
)
from rrsa_hil.graph.fastdds import fastdds_profile
from rrsa_hil.output import UsageError, emit, parse_sets
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.envvars import EXECUTOR_ENV, EXECUTORS, LAUNCHER_PID_ENV, NO_ROS2CLI_ENV
from rrsa_msgs_py.exit_codes import ExitCode, describe

# held_domain is re-exported: tests import it from here (its home is graph.domain).
__all__ = ['ROOT', 'GraphRun', 'OutDirError', 'Proc', 'bag_metrics', 'claim_out', 'held_domain', 'main', 'stop_processes']

ROOT = Path(__file__).resolve().parents[4]

#: ros2/launch's defaults (``ExecuteLocal``: launch configurations ``sigterm_timeout`` and
#: ``sigkill_timeout``, 5 s each): seconds from SIGINT to SIGTERM, and from SIGTERM to SIGKILL.
SIGTERM_TIMEOUT = 5.0
SIGKILL_TIMEOUT = 5.0
#: Lock file of a run inside its output folder (holds the pid of the run that has it).
OUT_LOCK = '.rrsa-run.lock'
#: What a run writes into its output folder: a folder holding one of these is a previous run's.
RUN_MARKERS = ('params.yaml', 'bag', 'logs')
#: Domains the launcher tries, when it picks one, before it gives up on finding one without nodes.
DOMAIN_TRIES = 5
#: Every node name of the graph (both modes): any of these alive on the domain belongs to another run.
GRAPH_NODES = (
    C.NODE_RECORDER,
    C.NODE_POWER_MONITOR,
    C.NODE_BENCH_PLANT,
    C.NODE_COMPENSATOR,
    C.NODE_RRSA_CONTROLLER,
    C.NODE_QUARTER_CAR,
    C.NODE_ROAD_PROFILE,
)


class OutDirError(HilError):
    """The output folder cannot be used: not empty, in use by another run, not writable."""


def _names(entries: Sequence[Path], most: int = 4) -> str:
    names = sorted(e.name for e in entries)
    return ', '.join(names[:most]) + (f' and {len(names) - most} more' if len(names) > most else '')


def claim_out(out: Path, force: bool = False) -> IO[str]:
    """Create ``out`` if needed and lock it for one run; the open lock file (close it to release).

    Refused (:class:`OutDirError`, one sentence): another run holds the lock; ``out`` is not
    empty and ``force`` is not set; ``force`` is set but ``out`` is not a previous run's output
    (it holds none of :data:`RUN_MARKERS`: ``--force`` never empties an arbitrary folder);
    ``out`` cannot be created or written (read-only, a file, a path through a file). With
    ``force`` a previous run's output is deleted once the lock is held.
    """
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        msg = f'--out {out} is a file, not a folder'
        raise OutDirError(msg) from None
    except OSError as exc:
        msg = f'--out {out} cannot be created: {exc.strerror or exc}'
        raise OutDirError(msg) from None
    was_run = any((out / m).exists() for m in RUN_MARKERS)
    new_lock = not (out / OUT_LOCK).exists()
    try:
        fh = open(out / OUT_LOCK, 'a+')  # noqa: SIM115 - returned open: it holds the lock
    except OSError as exc:
        msg = f'--out {out} is not writable: {exc.strerror or exc}'
        raise OutDirError(msg) from None
    locked = False
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            locked = True
        except OSError:
            fh.seek(0)
            holder = fh.read().strip()
            msg = f'--out {out} is in use by another run' + (f' (pid {holder})' if holder.isdigit() else '')
            raise OutDirError(msg) from None
        entries = [e for e in out.iterdir() if e.name != OUT_LOCK]
        if entries and not force:
            msg = (
                f'--out {out} is not empty ({_names(entries)}): a run never overwrites another; '
                'choose another --out or pass --force'
            )
            raise OutDirError(msg)
        if entries and not was_run:
            msg = f'--out {out} is not a run folder ({_names(entries)}): --force replaces only the output of a previous run'
            raise OutDirError(msg)
        for e in entries:
            if e.is_dir() and not e.is_symlink():
                shutil.rmtree(e)
            else:
                e.unlink()
        fh.seek(0)
        fh.truncate()
        fh.write(f'{os.getpid()}\n')
        fh.flush()
    except OutDirError:
        if new_lock and locked:  # a refused folder is left as it was (our lock file removed while we hold it)
            (out / OUT_LOCK).unlink(missing_ok=True)
        fh.close()
        raise
    except OSError as exc:
        fh.close()
        msg = f'--out {out} is not writable: {exc.strerror or exc}'
        raise OutDirError(msg) from None
    return fh


def unique_out(base: Path) -> Path:
    """``base``, or ``base-2``, ``base-3``, ... : the first that did not exist, created here (atomically:
    two runs started in the same second get two folders)."""
    try:
        base.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        msg = f'{base.parent} cannot be created: {exc.strerror or exc}'
        raise OutDirError(msg) from None
    for i in range(1, 1000):
        path = base if i == 1 else base.with_name(f'{base.name}-{i}')
        try:
            path.mkdir()
        except FileExistsError:
            continue
        except OSError as exc:
            msg = f'{path} cannot be created: {exc.strerror or exc}'
            raise OutDirError(msg) from None
        return path
    msg = f'no free output folder name for {base}'
    raise OutDirError(msg)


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


#: The recorder's progress file in a run's folder (rewritten every 0.5 s: steps, messages, ...).
STATS_FILE = Path('logs') / 'recorder_stats.json'


def recorder_progress(out: Path, key: str = 'steps') -> int | None:
    """``key`` of the recorder's progress file of the run in ``out`` (``steps``: steps taken on every
    per-step topic; ``messages``: messages received), None before its first report or on a torn read."""
    try:
        return int(json.loads((out / STATS_FILE).read_text())[key])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def nodes_for(mode: str) -> list[str]:
    """Nodes of a run, recorder first (it must be subscribed before step 0)."""
    loop = [C.NODE_BENCH_PLANT, C.NODE_COMPENSATOR] if mode == 'hil' else [C.NODE_RRSA_CONTROLLER]
    return [C.NODE_RECORDER, C.NODE_POWER_MONITOR, *loop, C.NODE_QUARTER_CAR, C.NODE_ROAD_PROFILE]


def node_parameters(
    cfg: RunConfig,
    bag: Path,
    storage: str,
    stall_timeout: float,
    start_timeout: float = 60.0,
    rate: float | None = None,
    compression: str | None = None,
) -> dict[str, dict[str, Any]]:
    """node -> ros__parameters for a run (``rate``: the pace, for the step driver and the recorder; None: full
    speed; ``compression``: the bag's chunk compression, zstd|none, default zstd, or none when paced).

    Why none when paced: compressing a 256 KiB chunk holds the recorder's thread ~1-2 ms; composed at
    real time that made 3x more late steps (README "Speed")."""
    if compression is None:
        compression = 'none' if rate else 'zstd'
    if compression not in COMPRESSIONS:
        msg = f'compression must be one of {", ".join(COMPRESSIONS)}, got {compression!r}'
        raise UsageError(msg)
    run = {'mode': cfg.mode, 'duration': float(cfg.duration), 'use_sim_time': True}
    pace = {'rate': float(rate or 0.0)}
    by = cfg.node_parameters()
    out = {
        C.NODE_ROAD_PROFILE: {**run, **pace, **by['road_profile']},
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
            'stats_file': str(bag.parent / STATS_FILE),
            # Disk full: the recorder frees this reserve for its last line and the repair; it copies the run's
            # parameters into the bag as soon as it is created (see nodes/recorder.py).
            'reserve_file': str(bag.parent / 'logs' / 'recorder.reserve'),
            'run_params': str(bag.parent / 'params.yaml'),
            'compression': compression,
            'comfort_weighting': cfg.comfort_weighting,
            **pace,
        },
    }
    return {n: {'ros__parameters': p} for n, p in out.items() if n in nodes_for(cfg.mode)}


#: The live view's executable (package rrsa_hil): not a loop node, started only with ``--live``.
LIVE_VIEW = 'live_view'
#: The composed graph's executable (package rrsa_hil, :mod:`rrsa_hil.nodes.composed`): the loop
#: nodes (``--compose loop``), or the loop nodes and the recorder (``--compose all``), in one process.
COMPOSED = 'graph'
#: Chunk compressions of the recorder's MCAP bag (its parameter ``compression``).
COMPRESSIONS = ('zstd', 'none')
#: ``--compose`` choices: what goes into the one process.
COMPOSE_MODES = ('loop', 'all')


def live_view_parameters(cfg: RunConfig, port: int) -> dict[str, dict[str, Any]]:
    """ros__parameters of the live view (its own file: the run's params.yaml travels with the bag)."""
    limit = float(cfg.controller.current_limit)
    return {LIVE_VIEW: {'ros__parameters': {'mode': cfg.mode, 'port': int(port), 'current_limit': limit, 'use_sim_time': True}}}


def check_nodes(nodes: Sequence[str] | None, mode: str, compose: str | None = None) -> None:
    """Refuse (:class:`UsageError`, naming the name and the valid ones) a ``--nodes`` list with a name
    that is not a node of a ``mode`` run, an empty one, or one with ``--compose`` (a split graph runs a
    process per node: the composed executable builds the whole loop)."""
    if nodes is None:
        return
    every = nodes_for(mode)
    unknown = [n for n in nodes if n not in every]
    if unknown or not nodes:
        what = f'unknown node {", ".join(repr(n) for n in unknown)}' if unknown else 'no node named'
        msg = f'--nodes: {what} (the nodes of a {mode} run: {", ".join(every)})'
        raise UsageError(msg)
    if compose is not None and set(nodes) != set(every):
        msg = '--compose cannot be combined with --nodes: a graph split across hosts runs one process per node'
        raise UsageError(msg)


def command(node: str, params_file: Path, options: Sequence[str] = ()) -> list[str]:
    """``ros2 run`` command line of a node (or of :data:`LIVE_VIEW`, :data:`COMPOSED`), or the
    installed executable itself; ``options`` go before ``--ros-args``."""
    pkg = 'rrsa_hil' if node in (LIVE_VIEW, COMPOSED) else C.NODE_PACKAGES[node]
    tail = [*options, '--ros-args', '--params-file', str(params_file)]
    if shutil.which('ros2') and not os.environ.get(NO_ROS2CLI_ENV):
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
        force: bool = False,
        live_port: int | None = None,
        compose: str | None = None,
        executor: str | None = None,
        rate: float | None = None,
        compression: str | None = None,
        nodes: Sequence[str] | None = None,
        peers: Sequence[str] = (),
        discovery: str | None = None,
    ) -> None:
        """``force``: replace a previous run's output in ``out`` (else a non-empty ``out`` is refused);
        ``live_port``: also start the live view (Foxglove WebSocket server on that port), outside the
        run: its end is no failure of the run, and the loop does not wait for it;
        ``compose``: None (a process per node, the default), ``loop`` (the loop nodes in one process,
        the recorder in its own) or ``all`` (the recorder in that process too);
        ``executor``: how the nodes spin (:data:`EXECUTORS`; None: the environment's, else ``waitset``);
        ``rate``: pace the loop to the wall clock at this factor of real time (None: as fast as it goes);
        ``nodes``: the nodes of the graph this host runs (None: all; issue 13, a graph across hosts: the
        others run on another host, on the same ``ROS_DOMAIN_ID``, which the environment must name);
        ``peers``: hosts to discover besides this one (``ROS_STATIC_PEERS``), ``discovery``: ``subnet`` to
        discover on the LAN (:func:`rrsa_hil.graph.domain.set_discovery`)."""
        if compose is not None and compose not in COMPOSE_MODES:
            msg = f'compose must be one of {", ".join(COMPOSE_MODES)}, got {compose!r}'
            raise UsageError(msg)
        if executor is not None and executor not in EXECUTORS:
            msg = f'executor must be one of {", ".join(EXECUTORS)}, got {executor!r}'
            raise UsageError(msg)
        if rate is not None and not (rate > 0.0 and rate < float('inf')):
            msg = f'--rate must be a positive factor of real time (1.0: real time), got {rate}'
            raise UsageError(msg)
        every = nodes_for(cfg.mode)
        check_nodes(nodes, cfg.mode, compose)
        #: The nodes this host runs (recorder first, as :func:`nodes_for`), and those another host runs.
        self.local = [n for n in every if nodes is None or n in nodes]
        self.remote = [n for n in every if n not in self.local]
        self.peers = tuple(peers)
        self.discovery = discovery
        #: Set when the run ended because nodes of the other host vanished (their names).
        self.vanished: list[str] = []
        self.compose = compose
        self.executor = executor
        self.rate = rate
        self.compression = compression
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
        self.force = force
        #: The lock of ``out`` (:func:`claim_out`), held from the start to the end of the run.
        self._out_lock: IO[str] | None = None
        #: Loop nodes that left by themselves with their run complete (not a failure).
        self._done: set[str] = set()
        self.live_port = live_port
        #: The live view's process (not in ``procs``: nothing of the run waits for it or counts its exit).
        self.live: Proc | None = None

    def log(self, text: str) -> None:
        if not self.quiet:
            try:
                sys.stderr.write(f'[run_graph] {text}\n')
                sys.stderr.flush()
            except OSError:  # a closed terminal (SIGHUP): the run must still stop cleanly
                pass

    def __enter__(self) -> GraphRun:
        existed = self.out.exists()
        try:
            return self._start()
        except BaseException:
            if not self.procs:
                self._unclaim(existed)
            self.__exit__()  # the nodes started so far, the domain lock
            raise

    def _unclaim(self, existed: bool) -> None:
        """A run refused before any node started (domain busy, no install) leaves ``out`` as it
        found it: empty (:func:`claim_out` made sure), or not there at all. Done while the lock is
        still held, so that no other run can have taken the lock file we remove."""
        if self._out_lock is None:
            return
        shutil.rmtree(self.out / 'logs', ignore_errors=True)
        for name in ('params.yaml', OUT_LOCK):
            (self.out / name).unlink(missing_ok=True)
        if not existed:
            try:
                self.out.rmdir()
            except OSError:  # something else was put there meanwhile: keep it
                pass

    def _start(self) -> GraphRun:
        if (self.remote or self.peers) and 'ROS_DOMAIN_ID' not in self.env:
            msg = (
                'a run across hosts (--nodes, --peers) needs the same ROS domain on every host: '
                f'pass --domain N (0..{MAX_DOMAIN_ID}) or set ROS_DOMAIN_ID, the same on each host'
            )
            raise UsageError(msg)
        self._out_lock = claim_out(self.out, self.force)
        discovery = set_discovery(self.env, self.peers, self.discovery)
        self.env.setdefault('PYTHONUNBUFFERED', '1')
        if self.executor is not None:
            self.env[EXECUTOR_ENV] = self.executor
        # A node stops when this process is gone, even killed by SIGKILL (lockstep.run_node).
        self.env[LAUNCHER_PID_ENV] = str(os.getpid())
        (self.out / 'logs').mkdir(exist_ok=True)
        profile = fastdds_profile(self.env, self.out / 'logs')
        if profile is not None:
            self.log(f'Fast DDS profile {profile} (writer heartbeat 50 ms)')
        self._take_domain()
        if self.peers or self.discovery or self.remote:
            self.log(discovery)
        params = node_parameters(
            self.cfg, self.bag, self.storage, self.stall_timeout, self.start_timeout, self.rate, self.compression
        )
        self.params_file = self.out / 'params.yaml'
        write_atomic(self.params_file, yaml.safe_dump(params, sort_keys=False))
        if self.live_port is not None:
            # First: it subscribes (best-effort) while the loop nodes start, so it sees the run from step 0 on.
            live_params = self.out / 'logs' / 'live_view_params.yaml'
            write_atomic(live_params, yaml.safe_dump(live_view_parameters(self.cfg, self.live_port), sort_keys=False))
            log = open(self.out / 'logs' / f'{LIVE_VIEW}.log', 'wb')  # noqa: SIM115 - closed in stop()
            cmd = command(LIVE_VIEW, live_params)
            p = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
            self.live = Proc(LIVE_VIEW, p, log)
            self.log(f'live view on ws://localhost:{self.live_port} (Foxglove: Open connection)')
        for name, cmd in self.commands():
            log = open(self.out / 'logs' / f'{name}.log', 'wb')  # noqa: SIM115 - closed in stop()
            p = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
            self.procs.append(Proc(name, p, log))
        how = ' '.join(self.commands()[-1][1][:3])
        what = ', '.join(p.name for p in self.procs)
        if self.remote:
            what += f" (this host's part; the other host runs {', '.join(self.remote)})"
        if self.compose is not None:
            loop = ', '.join(n for n in nodes_for(self.cfg.mode) if n != C.NODE_RECORDER or self.compose == 'all')
            what += f' ({COMPOSED}: {loop} in one process)'
        self.log(f'started {what} ({how} ...)' + (f', paced at {self.rate:g} x real time' if self.rate else ''))
        return self

    def commands(self) -> list[tuple[str, list[str]]]:
        """(process name, command line) of each process of the run, the recorder's process first
        (:meth:`wait` watches it for the run's end)."""
        if self.compose is None:
            return [(node, command(node, self.params_file)) for node in self.local]
        opts = ['--mode', self.cfg.mode]
        if self.compose == 'all':
            return [(COMPOSED, command(COMPOSED, self.params_file, [*opts, '--recorder']))]
        return [
            (C.NODE_RECORDER, command(C.NODE_RECORDER, self.params_file)),
            (COMPOSED, command(COMPOSED, self.params_file, opts)),
        ]

    def _others(self) -> list[str]:
        """Nodes of the graph alive on the domain of ``self.env`` (another run's), the other host's part
        of this run (:attr:`remote`) left out."""
        found = [n for n in nodes_on_domain(self.env, GRAPH_NODES) if n in GRAPH_NODES]
        there = [n for n in found if n in self.remote]
        if there:
            self.log(f"the other host's part is on the domain already: {', '.join(there)}")
        return [n for n in found if n not in self.remote]

    def _take_domain(self) -> None:
        """Settle the run's domain: the environment's, refused (:class:`DomainBusy`) if nodes of the
        graph are alive on it, or one picked and locked here without such nodes."""
        if 'ROS_DOMAIN_ID' in self.env:
            dom = self.env['ROS_DOMAIN_ID']
            self.log(f'ROS_DOMAIN_ID={dom} (from the environment)')
            found = self._others()
            if found:
                msg = f'nodes of another run are alive on ROS domain {dom}: {", ".join(found)} ' + (
                    '(stop them, or pass another --domain on every host)'
                    if self.remote
                    else '(stop them, or set another ROS_DOMAIN_ID)'
                )
                raise DomainBusy(msg)
            return
        busy: list[IO[str]] = []  # held while we look further, so that no other ID repeats
        try:
            for _ in range(DOMAIN_TRIES):
                picked, fh = pick_domain()
                self.env['ROS_DOMAIN_ID'] = str(picked)
                found = self._others()
                if not found:
                    self._lock = fh
                    self.log(f'ROS_DOMAIN_ID={picked} (picked)')
                    return
                busy.append(fh)
                self.log(f'ROS domain {picked} has nodes of another run alive ({", ".join(found)}): picking another')
        finally:
            for fh in busy:
                fh.close()
        msg = f'nodes of other runs are alive on {DOMAIN_TRIES} ROS domains in a row; stop them (ros2 node list names them)'
        raise DomainBusy(msg)

    def _left_done(self, p: Proc) -> bool:
        """Whether loop node ``p`` (ended with exit 0) left because its run was complete."""
        if p.name not in self._done and 'run complete' in '\n'.join(self._log_lines(p)[1][-20:]):
            self._done.add(p.name)
        return p.name in self._done

    @property
    def recorder(self) -> Proc | None:
        """The process holding the recorder (its own, or the composed one with ``--compose all``), None when
        another host records (``--nodes`` without it)."""
        if self.procs and (self.procs[0].name == C.NODE_RECORDER or self.compose == 'all'):
            return self.procs[0]
        return None

    def wait(self, timeout: float | None = None) -> tuple[int, str]:
        """Wait for the recorder to finish (without a recorder here: for this host's nodes to finish
        their run); (exit code of the run script, message). In a run across hosts a failure here is
        checked against the other host's nodes: those that vanished are named (:meth:`_blame_remote`)."""
        code, message = self._wait(timeout)
        if code != ExitCode.OK and self.remote:
            code, message = self._blame_remote(code, message)
        return code, message

    def _wait(self, timeout: float | None) -> tuple[int, str]:
        rec = self.recorder
        t0 = time.monotonic()
        last_report = t0
        live_reported = False
        started = False
        while True:
            now = time.monotonic()
            if not self.quiet and now - last_report > 2.0 and (self.out / STATS_FILE).exists():
                last_report = now
                done = recorder_progress(self.out)
                if done is not None:
                    self.log(
                        f'step {done}/{self.cfg.n_steps} ({100.0 * done / self.cfg.n_steps:.0f} %, '
                        f't = {done / self.cfg.fs:.2f} s of {self.cfg.duration:g} s)'
                    )
            if self.live is not None and not live_reported and self.live.popen.poll() is not None:
                # Not a failure of the run (the loop never waits for the view): say so once and go on.
                live_reported = True
                self.log(f'live view ended ({describe(self.live.popen.returncode)}); the run goes on: see {self.out / "logs"}')
            rc = rec.popen.poll() if rec is not None else None
            if rec is not None and rc is not None:
                if rc == ExitCode.OK:
                    return ExitCode.OK, 'run complete'
                if rc == ExitCode.DISK_FULL:
                    return ExitCode.DISK_FULL, f'recorder: {self._last_error(rec) or "disk full"}'
                if rc == ExitCode.STALLED:
                    return ExitCode.FAILED, f'recorder: {self._last_error(rec) or "the run stalled"}; see {self.out / "logs"}'
                # A composed process (--compose all) holds the bench: its trip keeps its code.
                return ExitCode.TRIPPED if rc == ExitCode.TRIPPED else ExitCode.FAILED, self.describe_exit(rec, rc)
            loop = [p for p in self.procs if p is not rec]
            for p in loop:
                prc = p.popen.poll()
                # A loop node leaves by itself once its run is complete: the recorder may still be
                # taking its last samples (a node that stops short makes the recorder stall).
                if prc is not None and not (prc == ExitCode.OK and self._left_done(p)):
                    # A trip keeps its code (rrsa simulate's for the same trip); any other end is FAILED.
                    code = ExitCode.TRIPPED if prc == ExitCode.TRIPPED else ExitCode.FAILED
                    return code, self.describe_exit(p, prc)
            if rec is None:
                # The other host records: this host's part ends when each of its nodes has left with its run complete.
                if all(p.popen.poll() is not None for p in loop):
                    return ExitCode.OK, f"this host's part of the run complete ({', '.join(p.name for p in loop)})"
                # No recorder here to end a run that never starts (its start_timeout): the launcher does.
                started = started or any(self._started(p) for p in loop)
                if not started and now - t0 > self.start_timeout:
                    return ExitCode.FAILED, f'the run did not start within {self.start_timeout:g} s'
            if timeout is not None and time.monotonic() - t0 > timeout:
                return ExitCode.FAILED, f'run did not finish within {timeout:.0f} s'
            time.sleep(0.05)

    def _started(self, p: Proc) -> bool:
        """Whether node ``p`` passed its start gate (its 'starting' log line)."""
        return any(f'[{p.name}]' in line and ': starting' in line for line in self._log_lines(p)[1])

    def _step_reached(self) -> int | None:
        """The step this host's part stopped at: the lowest 'stalled at step K' of its nodes' logs (a
        watchdog, the recorder's stall), else the recorder's step count; None if neither says."""
        steps = [int(m) for p in self.procs for line in self._log_lines(p)[1] for m in re.findall(r'stalled at step (\d+)', line)]
        if steps:
            return min(steps)
        return recorder_progress(self.out)

    def _blame_remote(self, code: int, message: str) -> tuple[int, str]:
        """A run across hosts failed here: ask the domain which nodes of the other host are gone.

        Why ask: this host only sees its own nodes stop (a watchdog: an input stopped coming; the
        recorder's stall); the cause is usually a node of the other host that vanished (killed, its
        host down, the link cut). Those not on the domain any more are named with the step reached;
        a trip of the other host's bench is named by :func:`main` from the bag. A failure of a node of
        this host (killed, crashed, tripped) keeps its own message: the other host's nodes are alive."""
        if any(p.popen.poll() not in (None, ExitCode.OK, ExitCode.WATCHDOG, ExitCode.STALLED) for p in self.procs):
            return code, message
        answer: list[list[str] | HilError] = []

        def ask() -> None:
            try:
                answer.append(absent_nodes(self.env, self.remote))
            except HilError as exc:
                answer.append(exc)

        asking = threading.Thread(target=ask, name='absent-nodes', daemon=True)
        asking.start()
        # Meanwhile the loop nodes here stop (the run is over; the recorder drains in stop()): the
        # question, ~2 s when a node is gone, then costs the launcher no time of its own.
        stop_processes([p.popen for p in self.procs if p is not self.recorder])
        asking.join()
        gone = answer[0] if answer else HilError('no answer')
        if isinstance(gone, HilError):
            return code, f"{message} (could not ask the domain for the other host's nodes: {gone})"
        if not gone:
            return code, message
        self.vanished = gone
        step = self._step_reached()
        who = f'remote node {gone[0]}' if len(gone) == 1 else f'remote nodes {", ".join(gone)}'
        if step is not None:
            line = f'[graph] {who} (other host) vanished at step {step}'
        else:  # no step made: they never came
            line = (
                f'[graph] {who} (other host) not found on ROS domain {self.env.get("ROS_DOMAIN_ID")}: '
                "check --peers, --domain and that the other host's launcher runs"
            )
        try:
            sys.stderr.write(line + '\n')
            sys.stderr.flush()
        except OSError:
            pass
        return ExitCode.FAILED, f'{line[len("[graph] ") :]}; here: {message}'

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
        named = [line for line in lines if line.startswith('[graph] node ')]
        if named:  # a composed process: the node that ended it, in its own words (lockstep.run_nodes)
            return f'{named[0][len("[graph] ") :]} (in the composed process {p.name}; log {log})'
        if p.name == COMPOSED:  # killed, or died without a word: every node in it is gone
            inside = [n for n in nodes_for(self.cfg.mode) if n != C.NODE_RECORDER or self.compose == 'all']
            return f'composed process {p.name} ({", ".join(inside)}) {describe(code)} (log {log})'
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
        rec = [self.recorder] if self.recorder is not None else []
        nodes = [p for p in self.procs if p not in rec]
        live = [self.live] if self.live is not None else []
        stop_processes([p.popen for p in nodes + live])
        if rec and rec[0].popen.poll() is None:
            self._drain()
        stop_processes([p.popen for p in rec])
        for p in self.procs + live:
            p.log.close()

    def _drain(self, quiet_s: float = 1.2, limit_s: float = 5.0) -> None:
        """Until the recorder's message count (its progress file, every 0.5 s) stops growing."""
        t0 = time.monotonic()
        last, since = recorder_progress(self.out, 'messages'), t0
        while self.procs[0].popen.poll() is None and time.monotonic() - t0 < limit_s:
            time.sleep(0.1)
            now, n = time.monotonic(), recorder_progress(self.out, 'messages')
            if n != last:
                last, since = n, now
            elif now - since > quiet_s:
                return

    def __exit__(self, *exc: object) -> None:
        self.stop()
        # Only a folder this run claimed: a refused --out holds another run's bag.
        if self._out_lock is not None and self.bag.is_dir():
            # The run's parameters travel with the bag (analysis needs masses, limits, ratios).
            # Atomic, and a full disk only costs this copy (the recorder made one at the start).
            try:
                copy_atomic(self.params_file, self.bag / 'rrsa_params.yaml')
            except OSError as exc:
                self.log(f'could not refresh {self.bag / "rrsa_params.yaml"}: {exc.strerror}')
        if self._lock is not None:
            self._lock.close()
            self._lock = None
        if self._out_lock is not None:
            self._out_lock.close()
            self._out_lock = None


def timing_line(timing: dict[str, Any]) -> str:
    """The run summary's sentence on the step timing the recorder measured (:func:`read_timing`)."""
    text = (
        f'wall time per step p50 {timing.get("wall_per_step_p50_us", 0):.0f} us, '
        f'p99 {timing.get("wall_per_step_p99_us", 0):.0f} us, max {timing.get("wall_per_step_max_us", 0):.0f} us'
    )
    rate = float(timing.get('rate', 0.0))
    if rate > 0:
        steps = int(timing.get('steps', 0))
        late = int(timing.get('late_steps', 0))
        text += (
            f'; paced at {rate:g} x real time: {late} of {steps} steps late '
            f'({100.0 * float(timing.get("late_fraction", 0.0)):.2f} %; '
            f'{int(timing.get("late_over_period", 0))} by more than a further step), '
            f'latest by {float(timing.get("lateness_max_us", 0.0)):.0f} us'
        )
    return text


def bag_metrics(bag: Path, cfg: RunConfig) -> dict[str, Any]:
    """The run's metrics (the JSON the run script prints) computed from its bag."""
    limit = cfg.controller.current_limit if cfg.mode == 'hil' else None
    trip = read_trip(bag) if cfg.mode == 'hil' else None
    return metrics_of(read_run(bag), cfg.quarter_car.static_load, limit, cfg.comfort_weighting, cfg.n_steps, trip)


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


def write_atomic(path: Path, text: str) -> None:
    """``text`` into ``path`` through a temporary file and ``os.replace``: never a truncated file."""
    tmp = path.with_name(f'.{path.name}.tmp')
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


#: Names of the signals that interrupted the run (empty: Ctrl-C, Python's own SIGINT handler).
_INTERRUPTED_BY: list[str] = []


def _interrupt(signum: int, frame: FrameType | None) -> None:
    """SIGTERM and SIGHUP handler of the run script: stop the run as Ctrl-C does.

    A closed terminal may send SIGHUP more than once: the repeats are ignored, so that they
    cannot cut the stopping of the nodes short.
    """
    _INTERRUPTED_BY.append(signal.Signals(signum).name)
    if signum == signal.SIGHUP:
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
    raise KeyboardInterrupt


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='run_graph.sh', description='Run the RRSA node graph on a scenario.')
    ap.add_argument('scenario', nargs='?', default='iso_b_70')
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE')
    ap.add_argument(
        '--params',
        type=Path,
        metavar='FILE',
        help="parameter file (node: {ros__parameters: {...}}, e.g. rrsa identify's bench_params.yaml), before --set",
    )
    ap.add_argument('--duration', type=float)
    ap.add_argument('--seed', type=int)
    ap.add_argument('--mode', choices=('hil', 'vehicle'))
    ap.add_argument(
        '--out',
        type=Path,
        help='output folder: new or empty (default runs/<scenario>-<time>); locked for the whole run',
    )
    ap.add_argument('--force', action='store_true', help="replace a previous run's output in --out")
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
    ap.add_argument(
        '--compose',
        nargs='?',
        const='loop',
        choices=COMPOSE_MODES,
        default=None,
        help='the loop nodes in one process (loop, the default of --compose; the recorder in its own) '
        'or the recorder too (all); without it: one process per node',
    )
    ap.add_argument(
        '--compression',
        choices=COMPRESSIONS,
        default=None,
        help="the bag's MCAP chunk compression (default zstd; none with --rate: it keeps the pace)",
    )
    ap.add_argument('--executor', choices=EXECUTORS, default=None, help='how the nodes spin (default waitset)')
    ap.add_argument(
        '--rate',
        type=float,
        default=None,
        metavar='FACTOR',
        help='pace the loop to the wall clock: 1.0 real time, 0.25 quarter speed (default: as fast as it goes)',
    )
    ap.add_argument(
        '--live',
        nargs='?',
        type=int,
        const=8765,
        default=None,
        metavar='PORT',
        help='watch the run in Foxglove: a live view on ws://localhost:PORT (default 8765)',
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
        help='hosts to discover besides this one (ROS_STATIC_PEERS; discovery stays off the rest of the network)',
    )
    ap.add_argument(
        '--discovery',
        choices=DISCOVERY_RANGES,
        default=None,
        help='localhost (default: this machine and the --peers) or subnet (multicast discovery on the LAN)',
    )
    ap.add_argument(
        '--domain',
        type=int,
        metavar='N',
        help=f'ROS domain ID of the run (0..{MAX_DOMAIN_ID}; default: ROS_DOMAIN_ID, else a free one picked here); '
        'a run across hosts needs the same one on every host',
    )
    return ap


def split_names(text: str | None) -> list[str]:
    """``'a, b,,c'`` -> ``['a', 'b', 'c']`` (a comma-separated option; None: [])."""
    return [t.strip() for t in (text or '').split(',') if t.strip()]


def check_peers(peers: Sequence[str]) -> None:
    """Refuse (:class:`UsageError`) a ``--peers`` entry this host cannot resolve: rmw_fastrtps would
    fail every node with 'Unable to resolve peer' instead."""
    for peer in peers:
        try:
            socket.getaddrinfo(peer, None, socket.AF_INET)
        except (OSError, UnicodeError) as exc:
            msg = f'--peers: cannot resolve {peer!r} to an IPv4 address ({exc})'
            raise UsageError(msg) from None


def main(argv: Sequence[str] | None = None) -> int:
    """The run script; returns its exit code (an :class:`ExitCode`)."""
    args = _parser().parse_args(argv)
    # SIGTERM and SIGHUP (a closed terminal) stop the run like Ctrl-C: every node stopped, the bag closed.
    signal.signal(signal.SIGTERM, _interrupt)
    signal.signal(signal.SIGHUP, _interrupt)
    try:
        # A parameter file (e.g. rrsa identify's bench_params.yaml) sits between the scenario and --set.
        overrides = scenario.load_params_file(args.params) if args.params else {}
        overrides.update(parse_sets(args.set))
        for key in ('duration', 'seed', 'mode'):
            if getattr(args, key) is not None:
                overrides[key] = getattr(args, key)
        cfg = scenario.load(args.scenario, overrides)
    except (UsageError, HilError, ValueError) as exc:
        sys.stderr.write(f'run_graph: error: {exc}\n')
        return ExitCode.USAGE
    out = args.out or ROOT / 'runs' / f'{cfg.name}-{time.strftime("%Y%m%d-%H%M%S")}'
    if args.force and args.out is None:
        sys.stderr.write('run_graph: error: --force needs --out (the default output folder is always new)\n')
        return ExitCode.USAGE
    nodes = split_names(args.nodes) if args.nodes is not None else None
    peers = split_names(args.peers)
    env = dict(os.environ)
    try:
        check_nodes(nodes, cfg.mode, args.compose)
        if args.domain is not None:
            if not 0 <= args.domain <= MAX_DOMAIN_ID:
                msg = f'--domain must be 0..{MAX_DOMAIN_ID} (Fast DDS ports), got {args.domain}'
                raise UsageError(msg)
            env['ROS_DOMAIN_ID'] = str(args.domain)
        if nodes is not None or peers:
            if 'ROS_DOMAIN_ID' not in env:
                msg = (
                    f'{"--nodes" if nodes is not None else "--peers"}: a run across hosts needs the same ROS domain on '
                    f'every host: pass --domain N (0..{MAX_DOMAIN_ID}) or set ROS_DOMAIN_ID, the same on each host'
                )
                raise UsageError(msg)
            check_peers(peers)
        compressed = (args.compression or ('none' if args.rate else 'zstd')) == 'zstd'
        if nodes is None or C.NODE_RECORDER in nodes:
            check_disk_space(out, cfg, args.storage, compressed)
    except UsageError as exc:
        sys.stderr.write(f'run_graph: error: {exc}\n')
        return ExitCode.USAGE
    code, message = int(ExitCode.FAILED), ''
    interrupted = False
    t0 = time.monotonic()
    try:
        if args.out is None:
            out = unique_out(out)  # never a previous run's folder, even one started the same second
        with GraphRun(
            cfg,
            out,
            args.storage,
            args.stall_timeout,
            start_timeout=args.start_timeout,
            force=args.force,
            live_port=args.live,
            compose=args.compose,
            executor=args.executor,
            rate=args.rate,
            compression=args.compression,
            env=env,
            nodes=nodes,
            peers=peers,
            discovery=args.discovery,
        ) as run:
            try:
                code, message = run.wait(timeout=max(120.0, cfg.duration * 200.0))
            except KeyboardInterrupt:
                by = _INTERRUPTED_BY[0] if _INTERRUPTED_BY else 'Ctrl-C'
                interrupted, code, message = True, ExitCode.INTERRUPTED, f'interrupted ({by}): stopping every node'
    except (OutDirError, DomainBusy, UsageError, DiscoveryError) as exc:
        sys.stderr.write(f'run_graph: error: {exc}\n')
        return ExitCode.USAGE
    except HilError as exc:  # no free domain, no install, a failed graph query: nothing was started
        sys.stderr.write(f'run_graph: error: {exc}\n')
        return ExitCode.FAILED
    wall = time.monotonic() - t0
    sys.stderr.write(f'[run_graph] {message}; {cfg.n_steps} steps of {cfg.duration:g} s in {wall:.1f} s wall\n')
    if run.recorder is None:
        # The other host records: no bag here to check, analyse or plot.
        sys.stderr.write(
            f'[run_graph] ran part of the graph on this host ({", ".join(run.local)}); the other host runs '
            f'{", ".join(run.remote)}: the bag is on the other host, in the --out of its run; logs here in {run.out / "logs"}\n'
        )
        if C.NODE_BENCH_PLANT in run.vanished:
            # Without the bag this host cannot tell a trip from a loss; the recording side can.
            sys.stderr.write(
                '[run_graph] whether the remote bench_plant tripped or was lost: see the launcher on the other '
                'host (exit 4 and a "tripped at step" line when its bag shows a trip)\n'
            )
        return code
    if needs_repair(run.bag):
        try:
            rep = repair_bag(run.bag)
        except (HilError, OSError) as exc:
            sys.stderr.write(f'[run_graph] could not repair the bag {run.bag}: {exc}\n')
            return code or ExitCode.FAILED
        kept = f'original kept in {rep.partial}' if rep.partial is not None else 'original deleted: the disk was full'
        sys.stderr.write(
            f'[run_graph] recorder did not close the bag: rebuilt it from what was on disk '
            f'({sum(rep.counts.values())} messages; {kept})\n'
        )
    if not run.bag.exists():
        sys.stderr.write(f'[run_graph] no bag at {run.bag}\n')
        return code or ExitCode.FAILED
    if run.vanished and C.NODE_BENCH_PLANT in run.vanished and cfg.mode == 'hil':
        # The other host's bench may have tripped (its ERROR status reached our recorder before it left).
        try:
            found = read_trip(run.bag)
        except Exception:  # noqa: BLE001 - an unreadable bag is reported by the metrics below
            found = None
        if found is not None:
            code = ExitCode.TRIPPED
            sys.stderr.write(
                f'[run_graph] remote node bench_plant (other host) tripped at step {found["step"]}: {found["cause"]}\n'
            )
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
        except OSError as exc:  # a full disk: the metrics still count
            sys.stderr.write(f'[run_graph] no plots: {exc.strerror} on {describe_disk(out)}\n')
    timing = read_timing(run.bag)
    if timing is not None:
        sys.stderr.write(f'[run_graph] {timing_line(timing)}\n')
    sys.stderr.write(f'[run_graph] bag {run.bag}\n')
    if interrupted:
        return code
    emit(metrics, '-')
    return code


if __name__ == '__main__':
    sys.exit(main())
