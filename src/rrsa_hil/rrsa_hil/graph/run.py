"""One run of the node graph: :class:`GraphRun` starts its processes, watches them and stops them.

Every node is its own process (``ros2 run PKG EXE`` when ``ros2`` is on PATH, else the very executables
``ros2 run`` would start, from the colcon install; :func:`rrsa_hil.graph.plan.command`), on the run's
ROS domain (:attr:`GraphOptions.domain`, else a free one picked and locked here,
:mod:`rrsa_hil.graph.domain`), localhost-only unless ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is already set.
The run ends when the recorder closes the bag (without a recorder here: when this host's nodes have
made their steps); a node that dies ends it too, named (:meth:`GraphRun.describe_exit`). Its options
come checked (:class:`~rrsa_hil.graph.options.GraphOptions`): nothing is checked again here.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import replace
from pathlib import Path
from typing import IO

import yaml

from rrsa_hil.bag.repair import copy_atomic
from rrsa_hil.bag.runfiles import BAG_DIR, LOGS_DIR, PARAMS_FILE, STATS_FILE
from rrsa_hil.config.run import RunConfig
from rrsa_hil.errors import HilError
from rrsa_hil.graph.domain import (
    DomainBusy,
    DomainHold,
    absent_nodes,
    hold_domain,
    nodes_on_domain,
    parse_domain_id,
    pick_domain,
    set_discovery,
)
from rrsa_hil.graph.fastdds import fastdds_profile
from rrsa_hil.graph.options import GraphOptions
from rrsa_hil.graph.outdir import OUT_LOCK, RUN_MARKER, claim_out, record_domain
from rrsa_hil.graph.plan import (
    COMPOSED,
    GRAPH_NODES,
    LIVE_VIEW,
    LIVE_VIEW_PARAMS,
    command,
    live_view_parameters,
    node_parameters,
    nodes_for,
)
from rrsa_hil.graph.processes import Interrupted, Proc, StopSignals, die_with_parent, stop_processes
from rrsa_hil.graph.progress import describe_exit, last_error, log_lines, recorder_progress
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.envvars import EXECUTOR_ENV, LAUNCHER_PID_ENV, ORPHAN_KILL_ENV
from rrsa_msgs_py.exit_codes import ExitCode, describe, run_script_code

#: The bench emulator's per-tick log in the run's logs folder (``--bench emulator``).
EMULATOR_LOG = 'bench_emulator.csv'
#: Domains the launcher tries, when it picks one, before it gives up on finding one without nodes.
DOMAIN_TRIES = 5


def write_atomic(path: Path, text: str) -> None:
    """``text`` into ``path`` through a temporary file and ``os.replace``: never a truncated file."""
    tmp = path.with_name(f'.{path.name}.tmp')
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


class GraphRun:
    """One run of the graph (a context manager that always stops its processes)."""

    def __init__(
        self,
        cfg: RunConfig,
        out: Path,
        storage: str = 'mcap',
        stall_timeout: float = 10.0,
        env: Mapping[str, str] | None = None,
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
        """A run of ``cfg`` into ``out`` (the options of :class:`GraphOptions`, checked here once; the
        domain is ``env``'s ``ROS_DOMAIN_ID``, else one picked): ``force``: replace a previous run's
        output in ``out``; ``live_port``: also start the live view (Foxglove WebSocket server on that
        port), outside the run: its end is no failure of the run, and the loop does not wait for it;
        ``compose``: None (a process per node), ``loop`` (the loop nodes in one process, the recorder in
        its own) or ``all`` (the recorder in that process too); ``executor``: how the nodes spin (None:
        the environment's, else ``waitset``); ``rate``: pace the loop to the wall clock at this factor of
        real time (None: as fast as it goes); ``nodes``: the nodes this host runs (None: all; the others
        run on another host, on the same domain); ``peers``, ``discovery``: see
        :func:`rrsa_hil.graph.domain.set_discovery`. :meth:`from_options` takes options already checked."""
        base = dict(os.environ if env is None else env)
        options = GraphOptions(
            out=out,
            force=force,
            storage=storage,
            stall_timeout=stall_timeout,
            start_timeout=start_timeout,
            compose=compose,
            executor=executor,
            rate=rate,
            compression=compression,
            live=live_port,
            nodes=None if nodes is None else tuple(nodes),
            peers=tuple(peers),
            discovery=discovery,
            domain=parse_domain_id(base.get('ROS_DOMAIN_ID'), 'ROS_DOMAIN_ID', base),
        )
        options.validate(cfg.mode)
        self._setup(cfg, options, base, quiet)

    @classmethod
    def from_options(cls, cfg: RunConfig, options: GraphOptions, env: Mapping[str, str], quiet: bool = False) -> GraphRun:
        """A run of ``options`` as they are (checked by :meth:`GraphOptions.validate`, ``options.out`` set)
        in ``env`` (its ``ROS_DOMAIN_ID`` is replaced by ``options.domain``)."""
        run = cls.__new__(cls)
        run._setup(cfg, options, dict(env), quiet)
        return run

    def _setup(self, cfg: RunConfig, options: GraphOptions, env: dict[str, str], quiet: bool) -> None:
        if options.out is None:
            msg = 'GraphRun needs options.out (the run folder)'
            raise HilError(msg)
        # Absolute: the path goes into the nodes' parameters and travels with the bag.
        self.out = options.out.resolve()
        self.options = replace(options, out=self.out)
        self.cfg = cfg
        self.bag = self.out / BAG_DIR
        self.params_file = self.out / PARAMS_FILE
        every = nodes_for(cfg.mode, options.bench is not None)
        #: The nodes this host runs (recorder first, as :func:`nodes_for`), and those another host runs.
        self.local = [n for n in every if options.nodes is None or n in options.nodes]
        self.remote = [n for n in every if n not in self.local]
        #: Set when the run ended because nodes of the other host vanished (their names).
        self.vanished: list[str] = []
        # The run's domain is the options' (parsed once), never a stale or empty ROS_DOMAIN_ID of ``env``.
        self.env = env
        self.env.pop('ROS_DOMAIN_ID', None)
        if options.domain is not None:
            self.env['ROS_DOMAIN_ID'] = str(options.domain)
        self.quiet = quiet
        self.procs: list[Proc] = []
        #: The run's hold on its domain (:func:`~rrsa_hil.graph.domain.hold_domain`), from before the domain's check to the end.
        self._lock: DomainHold | None = None
        #: The lock of ``out`` (:func:`claim_out`), held from the start to the end of the run.
        self._out_lock: IO[str] | None = None
        #: Loop nodes that left by themselves with their run complete (not a failure).
        self._done: set[str] = set()
        #: The live view's process (not in ``procs``: nothing of the run waits for it or counts its exit).
        self.live: Proc | None = None
        #: The launcher's stop signals (set by the run script): a signal makes :meth:`stop` stop every
        #: process at once, and no process is left half started by one (:meth:`StopSignals.deferred`).
        self.signals: StopSignals | None = None
        #: Whether this run claimed ``out`` (it then holds the run's folder, its logs and its bag).
        self.claimed = False
        #: The bench emulator's process (``--bench emulator``), and the bench's address bench_io talks to.
        self.emulator: Proc | None = None
        self.bench_url: str | None = options.bench if options.bench not in (None, 'emulator') else None

    @property
    def compose(self) -> str | None:
        return self.options.compose

    @property
    def rate(self) -> float | None:
        return self.options.rate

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
        except BaseException as exc:
            if not self.procs and not isinstance(exc, Interrupted):
                # Refused: out as it was. Interrupted, the folder is the run's: it gets a 0-step bag.
                self._unclaim(existed)
            self.__exit__()  # the nodes started so far, the domain lock
            raise

    @property
    def interrupted(self) -> bool:
        """Whether the launcher got a stop signal (:attr:`signals`)."""
        return self.signals is not None and self.signals.event.is_set()

    def _spawning(self) -> AbstractContextManager[None]:
        """A block that starts a process: a stop signal waits for its end (the process is then in ``procs``)."""
        return self.signals.deferred() if self.signals is not None else nullcontext()

    def _unclaim(self, existed: bool) -> None:
        """A run refused before any node started (domain busy, no install) leaves ``out`` as it
        found it: empty (:func:`claim_out` made sure), or not there at all. Done while the lock is
        still held, so that no other run can have taken the lock file we remove."""
        if self._out_lock is None:
            return
        shutil.rmtree(self.out / LOGS_DIR, ignore_errors=True)
        for name in (PARAMS_FILE, RUN_MARKER, OUT_LOCK):
            (self.out / name).unlink(missing_ok=True)
        if not existed:
            with contextlib.suppress(OSError):  # something else was put there meanwhile: keep it
                self.out.rmdir()

    def _start(self) -> GraphRun:
        opts = self.options
        self._out_lock = claim_out(self.out, opts.force)
        self.claimed = True
        discovery = set_discovery(self.env, opts.peers, opts.discovery)
        self.env.setdefault('PYTHONUNBUFFERED', '1')
        if opts.executor is not None:
            self.env[EXECUTOR_ENV] = opts.executor
        # A node stops when this process is gone, even killed by SIGKILL (lockstep.run_node).
        self.env[LAUNCHER_PID_ENV] = str(os.getpid())
        logs = self.out / LOGS_DIR
        logs.mkdir(exist_ok=True)
        profile = fastdds_profile(self.env, logs)
        if profile is not None:
            self.log(f'Fast DDS profile {profile} (writer heartbeat 50 ms)')
        self._take_domain()
        if opts.peers or opts.discovery or self.remote:
            self.log(discovery)
        if opts.bench == 'emulator':
            self._start_emulator(logs)
        self.write_params()
        if opts.live is not None:
            # First: it subscribes (best-effort) while the loop nodes start, so it sees the run from step 0 on.
            live_params = logs / LIVE_VIEW_PARAMS
            write_atomic(live_params, yaml.safe_dump(live_view_parameters(self.cfg, opts.live), sort_keys=False))
            cmd = command(LIVE_VIEW, live_params)
            with self._spawning():
                log = open(logs / f'{LIVE_VIEW}.log', 'wb')  # noqa: SIM115 - closed in stop()
                p = subprocess.Popen(
                    cmd,
                    env=self.env,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,
                    preexec_fn=self._orphan_death(),
                )
                self.live = Proc(LIVE_VIEW, p, log)
            self.log(f'live view on ws://localhost:{opts.live} (Foxglove: Open connection)')
        for name, cmd in self.commands():
            with self._spawning():
                log = open(logs / f'{name}.log', 'wb')  # noqa: SIM115 - closed in stop()
                p = subprocess.Popen(
                    cmd,
                    env=self.env,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,
                    preexec_fn=self._orphan_death(),
                )
                self.procs.append(Proc(name, p, log))
        if opts.bench is not None:
            self._bring_up_bench_io()
        how = ' '.join(self.commands()[-1][1][:3])
        what = ', '.join(p.name for p in self.procs)
        if self.remote:
            what += f" (this host's part; the other host runs {', '.join(self.remote)})"
        if opts.compose is not None:
            loop = ', '.join(n for n in nodes_for(self.cfg.mode) if n != C.NODE_RECORDER or opts.compose == 'all')
            what += f' ({COMPOSED}: {loop} in one process)'
        self.log(f'started {what} ({how} ...)' + (f', paced at {opts.rate:g} x real time' if opts.rate else ''))
        return self

    def _start_emulator(self, logs: Path) -> None:
        """``rrsa bench-emulator`` on a free localhost port at the run's ``rate`` (1.0 by default), with
        the run's bench parameters; its per-tick log is ``logs/bench_emulator.csv``."""
        opts = self.options
        rate = opts.rate if opts.rate is not None else 1.0
        cmd = [
            sys.executable, '-m', 'rrsa_hil.cli.main', 'bench-emulator', '--port', '0', '--rate', repr(rate),
            '--log', str(logs / EMULATOR_LOG), '--bench-json', json.dumps(self.cfg.bench.as_dict()),
        ]  # fmt: skip
        if opts.lockstep_check:
            # A check of the values, not of timing: the drive's watchdog at 1 s of emulator time, so that a
            # graph process stalled by a loaded machine does not fault the drive mid-check.
            cmd += ['--lockstep-check', '--fault-time', '1000']
        with self._spawning():
            log = open(logs / 'bench_emulator.log', 'wb')  # noqa: SIM115 - closed in stop()
            p = subprocess.Popen(
                cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, preexec_fn=self._orphan_death()
            )
            self.emulator = Proc('bench_emulator', p, log)
        t0 = time.monotonic()
        while True:
            text = (logs / 'bench_emulator.log').read_text(errors='replace')
            m = re.search(r'listening on ([\d.]+):(\d+)', text)
            if m:
                self.bench_url = f'udp://{m.group(1)}:{m.group(2)}'
                break
            if p.poll() is not None or time.monotonic() - t0 > 30.0:
                msg = f'the bench emulator did not start: {text.strip()[-500:] or describe(p.returncode or 0)}'
                raise HilError(msg)
            time.sleep(0.05)
        mode = ', lockstep check' if opts.lockstep_check else ''
        self.log(f'bench emulator on {self.bench_url} at rate {rate:g}{mode} (log {logs / EMULATOR_LOG})')

    def _bring_up_bench_io(self) -> None:
        """Drive bench_io through configure (socket, handshake) and activate (drive enabled), by its
        standard lifecycle services (``rrsa lifecycle``, ``ros2 lifecycle``'s calls)."""
        for transition in ('configure', 'activate'):
            cmd = [sys.executable, '-m', 'rrsa_hil.cli.main', 'lifecycle', 'set', f'/{C.NODE_BENCH_IO}', transition]
            r = subprocess.run([*cmd, '--timeout', '30'], env=self.env, capture_output=True, text=True, check=False)
            if r.returncode != 0:
                p = next(p for p in self.procs if p.name == C.NODE_BENCH_IO)
                why = self._last_error(p)
                msg = f'bench_io: {why}' if why else f'bench_io: {transition} failed: {r.stderr.strip() or r.returncode}'
                raise HilError(msg)
            self.log(f'bench_io: {transition} done ({C.NODE_BENCH_IO} talks to {self.bench_url})')

    def _orphan_death(self) -> Callable[[], None]:
        """The kernel's parent-death signal, armed before a node's process imports anything: killed
        while it still starts up (seconds on a loaded machine), the launcher's nodes leave with it
        (SIGTERM: nothing to save yet; SIGKILL with ``RRSA_ORPHAN_KILL=1``, the bench's). The node's
        own stop handling (``rrsa_msgs_py.lockstep.run_nodes``) arms the same signal again."""
        kill = self.env.get(ORPHAN_KILL_ENV) == '1'
        return die_with_parent(signal.SIGKILL if kill else signal.SIGTERM)

    def write_params(self) -> None:
        """The nodes' parameter file of the run (``params.yaml``: what the bag's ``rrsa_params.yaml`` copies)."""
        opts = self.options
        params = node_parameters(
            self.cfg,
            self.bag,
            opts.storage,
            opts.stall_timeout,
            opts.start_timeout,
            opts.pace,
            opts.bag_compression,
            self.bench_url,
        )
        if opts.lockstep_check and C.NODE_BENCH_IO in params:
            # The emulator in its lockstep check waits for each command: the run checks equality, not
            # timing; a deadline of 50 periods after the command is missed only by a stalled process.
            params[C.NODE_BENCH_IO]['ros__parameters']['deadline_periods'] = 50.0
        write_atomic(self.params_file, yaml.safe_dump(params, sort_keys=False))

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
        """Settle the run's domain: the options' (``--domain``, ``ROS_DOMAIN_ID``), refused
        (:class:`DomainBusy`) if nodes of the graph are alive on it, or one picked and locked here
        without such nodes."""
        if self.options.domain is not None:
            dom = self.options.domain
            self.env['ROS_DOMAIN_ID'] = str(dom)
            # The lock first: two runs started at the same moment both pass a check of the domain.
            self._lock = hold_domain(dom, self.local, GRAPH_NODES, str(self.out))
            how = 'given' if self._lock.handed_by is None else f'given, held for this run by pid {self._lock.handed_by}'
            self.log(f'ROS_DOMAIN_ID={dom} ({how})')
            record_domain(self.out, dom)
            found = self._others()
            if found:
                msg = f'nodes of another run are alive on ROS domain {dom}: {", ".join(found)} ' + (
                    '(stop them, or pass another --domain on every host)'
                    if self.remote
                    else '(stop them, or set another ROS_DOMAIN_ID)'
                )
                raise DomainBusy(msg)
            return
        busy: list[DomainHold] = []  # held while we look further, so that no other ID repeats
        try:
            for _ in range(DOMAIN_TRIES):
                picked, fh = pick_domain()
                hold = hold_domain(picked, self.local, GRAPH_NODES, str(self.out), fh)
                self.env['ROS_DOMAIN_ID'] = str(picked)
                found = self._others()
                if not found:
                    self._lock = hold
                    self.log(f'ROS_DOMAIN_ID={picked} (picked)')
                    record_domain(self.out, picked)
                    return
                busy.append(hold)
                self.log(f'ROS domain {picked} has nodes of another run alive ({", ".join(found)}): picking another')
        finally:
            for held in busy:
                held.close()
        msg = f'nodes of other runs are alive on {DOMAIN_TRIES} ROS domains in a row; stop them (ros2 node list names them)'
        raise DomainBusy(msg)

    def _log_lines(self, p: Proc) -> tuple[Path, list[str]]:
        """Node ``p``'s log file and its lines so far."""
        return log_lines(self.out, p)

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
        start_timeout = self.options.start_timeout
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
                self.log(f'live view ended ({describe(self.live.popen.returncode)}); the run goes on: see {self.out / LOGS_DIR}')
            rc = rec.popen.poll() if rec is not None else None
            if rec is not None and rc is not None:
                if rc == ExitCode.OK:
                    return ExitCode.OK, 'run complete'
                if rc == ExitCode.DISK_FULL:
                    return run_script_code(rc), f'recorder: {self._last_error(rec) or "disk full"}'
                if rc == ExitCode.STALLED:
                    why = self._last_error(rec) or 'the run stalled'
                    return run_script_code(rc), f'recorder: {why}; see {self.out / LOGS_DIR}'
                # A composed process (--compose all) holds the bench: its trip keeps its code.
                return run_script_code(rc), self.describe_exit(rec, rc)
            loop = [p for p in self.procs if p is not rec]
            for p in loop:
                prc = p.popen.poll()
                # A loop node leaves by itself once its run is complete: the recorder may still be
                # taking its last samples (a node that stops short makes the recorder stall).
                if prc is not None and not (prc == ExitCode.OK and self._left_done(p)):
                    # A trip keeps its code (rrsa simulate's for the same trip); any other end is FAILED.
                    # A node that left with 0 before its run was complete failed all the same.
                    return run_script_code(prc) or ExitCode.FAILED, self.describe_exit(p, prc)
            if rec is None:
                # The other host records: this host's part ends when each of its nodes has left with its run complete.
                if all(p.popen.poll() is not None for p in loop):
                    return ExitCode.OK, f"this host's part of the run complete ({', '.join(p.name for p in loop)})"
                # No recorder here to end a run that never starts (its start_timeout): the launcher does.
                started = started or any(self._started(p) for p in loop)
                if not started and now - t0 > start_timeout:
                    return ExitCode.FAILED, f'the run did not start within {start_timeout:g} s'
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
        a trip of the other host's bench is named by the launcher from the bag. A failure of a node of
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

    def _last_error(self, p: Proc) -> str:
        """The text of the last ERROR line of node ``p``'s log ('' if none)."""
        return last_error(self._log_lines(p)[1])

    def describe_exit(self, p: Proc, code: int) -> str:
        """One sentence on why node ``p`` ended (:func:`rrsa_hil.graph.progress.describe_exit`)."""
        log, lines = self._log_lines(p)
        return describe_exit(p.name, code, log, lines, self.cfg.mode, self.compose)

    def stop(self) -> None:
        """Stop every process: the loop nodes first, then the recorder once it has taken what was
        still on its way to it (it may lag the loop by a few hundred steps; stopping it at once
        would lose them from the bag).

        Interrupted (:attr:`interrupted`, also while this runs): every process at once, recorder
        included. Why: the run must stop within a second of the signal, and a composed process that
        holds the recorder (``--compose all``) went on stepping while the launcher waited for its
        recorder to go quiet. A recorder takes what is still on its way itself on SIGINT (it spins
        until its inputs are quiet, ``rrsa_msgs_py.lockstep.run_node``'s ``drain``); so does the
        composed process, its loop nodes no longer stepping."""
        rec = [self.recorder] if self.recorder is not None else []
        nodes = [p for p in self.procs if p not in rec]
        live = [self.live] if self.live is not None else []
        if self.interrupted:
            stop_processes([p.popen for p in nodes + rec + live])
        else:
            stop_processes([p.popen for p in nodes + live])
            if rec and rec[0].popen.poll() is None:
                self._drain()
            stop_processes([p.popen for p in rec])
        # The bench last: bench_io has disabled the drive; the emulator's summary line closes its log.
        if self.emulator is not None:
            stop_processes([self.emulator.popen])
        for p in self.procs + live + ([self.emulator] if self.emulator is not None else []):
            if not p.log.closed:
                p.log.close()

    def _drain(self, quiet_s: float = 1.2, limit_s: float = 5.0) -> None:
        """Until the recorder's message count (its progress file, every 0.5 s) stops growing."""
        t0 = time.monotonic()
        last, since = recorder_progress(self.out, 'messages'), t0
        while self.procs[0].popen.poll() is None and time.monotonic() - t0 < limit_s and not self.interrupted:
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
