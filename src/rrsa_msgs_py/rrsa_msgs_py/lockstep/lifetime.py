"""A node process's lifetime: its main (:func:`run_node`, :func:`run_nodes`), stop signals, the
parent watch, the loop thread's priority and timer slack, the drain after a fault, the CPU line.

:func:`run_node` is the ``main()`` of every node of the graph, the recorder and the bag player.
It ties the node's lifetime to the process that started it (:class:`ParentWatch`): when the
launcher is gone (SIGKILL, OOM kill, closed terminal) the node stops as on SIGTERM, so a run
never leaves a node behind to join the next run on its domain.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from ..envvars import LAUNCHER_PID_ENV, LOOP_NICE_ENV, ORPHAN_KILL_ENV
from ..exit_codes import ExitCode, describe
from ..params import ParameterError
from ..profiling import PROFILE
from . import safepoint
from .node import LockstepNode, NodeExit
from .spin import DESTROYED, spin_lockstep, spin_nodes

#: A node that :func:`run_node` runs.
N = TypeVar('N', bound=Node)
#: Environment variable naming the launcher's pid: the process whose end ends the node (set by the
#: run script; covers ``ros2 run`` and a shell script between the launcher and the node).
PARENT_PID_ENV = LAUNCHER_PID_ENV
#: Wall-clock period of the parent watch, s (a few syscalls a period).
PARENT_WATCH_S = 0.5

_PR_SET_PDEATHSIG = 1
#: Set once this process got SIGINT or SIGTERM (from the launcher, the kernel's parent-death signal
#: or :class:`ParentWatch`): the watch then sends nothing more, as a second signal would cut the
#: node's clean stop (the recorder closing its bag) short.
TERMINATING = threading.Event()


#: A stop signal this soon after the first is the same stop signalled twice (the kernel's parent-death
#: signal and the parent watch, or those and the launcher's own), s: ignored. Later ones (a second
#: Ctrl-C) still cut the flush short.
REPEAT_SIGNAL_S = 1.0
_FIRST_STOP: list[float] = []
#: Whether a stop signal may raise now (one raise per arming; :func:`run_nodes` arms it where it
#: catches the KeyboardInterrupt). Unarmed, a signal is only recorded (:data:`TERMINATING`).
_ARMED = [False]
#: A stop signal came while unarmed and has not raised yet (:func:`_arm` raises it).
_PENDING = [False]


def _on_stop_signal(signum: int, frame: object) -> None:
    """SIGINT and SIGTERM: KeyboardInterrupt in the main thread (rclpy's context still valid).

    Why the repeat rule: a second SIGTERM a few ms after the first once landed in ``run_nodes``'
    ``finally`` before it ignored the signals, and the recorder left without closing its bag.
    Why the arming: a signal outside the ``try`` of :func:`run_nodes` (before it, or in one of its
    ``except`` clauses) left a KeyboardInterrupt traceback in the node's log.
    Why the deferral (:mod:`.safepoint`): raised inside the handling of a message, it lost that
    message (a hole in the bag) or cut the recorder's MCAP mid-record.
    """
    now = time.monotonic()
    if _FIRST_STOP and now - _FIRST_STOP[0] < REPEAT_SIGNAL_S:
        return
    if not _FIRST_STOP:
        _FIRST_STOP.append(now)
    TERMINATING.set()
    if _ARMED[0]:
        _ARMED[0] = False
        if safepoint.DEFER[0]:
            # Inside the wait-set loop: raised there before its next message, not inside this one.
            safepoint.PENDING[0] = True
            return
        raise KeyboardInterrupt
    _PENDING[0] = True


def _arm() -> None:
    """Let the next stop signal raise (at once, if one came while unarmed)."""
    if _PENDING[0]:
        _PENDING[0] = False
        raise KeyboardInterrupt
    _ARMED[0] = True


def set_parent_death_signal(sig: signal.Signals = signal.SIGTERM) -> bool:
    """Linux: have the kernel send ``sig`` to this process when its parent dies (``prctl``).

    Only the direct parent counts (and its thread that started us): with ``ros2 run`` or a shell
    script in between, :class:`ParentWatch` covers the launcher. False where unsupported.
    """
    if not sys.platform.startswith('linux'):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


# LOOP_NICE_ENV (envvars): the nice value (0..19) of a node's loop thread relative to rmw's own threads.
#: Default of :data:`LOOP_NICE_ENV`. Why: a graph running as fast as it goes keeps every core busy
#: with its loop threads; discovery (answering a new participant: ``ros2 node list``, ``ros2 topic
#: echo``) and message reception run in rmw's threads, which then waited behind the loops. Lowering
#: only the loop threads lets those run first; the loops keep their order among themselves.
LOOP_NICE = 5


def lower_loop_priority(env: dict[str, str] | None = None) -> int:
    """Lower the calling thread's priority by :data:`LOOP_NICE_ENV` (Linux nice is per thread);
    returns the nice value set (0: unchanged or unsupported)."""
    raw = (os.environ if env is None else env).get(LOOP_NICE_ENV, '')
    nice = int(raw) if raw.strip().lstrip('-').isdigit() else LOOP_NICE
    nice = max(0, min(19, nice))
    if nice == 0 or not sys.platform.startswith('linux'):
        return 0
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + nice)
    except OSError:
        return 0
    return nice


_PR_SET_TIMERSLACK = 29
#: Timer slack of a paced node's main thread, ns (Linux default 50 000).
TIMER_SLACK_NS = 1000


def set_timer_slack(ns: int = TIMER_SLACK_NS) -> bool:
    """Linux: let timed waits of the calling thread wake within ``ns`` of their time.

    Why: with the default 50 us slack, a wait set's wait that finds nothing ready costs ~100 us even
    with a zero timeout (rmw_fastrtps waits on a condition variable; 30 us with 1 us slack), and a
    paced step's release comes up to that late. Only the paced step driver's thread sets it: for
    every thread of every node (DDS threads inherit it) it cost throughput in the measurements
    (more, shorter sleeps). False where unsupported.
    """
    if not sys.platform.startswith('linux'):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_TIMERSLACK, int(ns), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def _start_time(pid: int) -> str | None:
    """Start time of ``pid`` (``/proc/PID/stat`` field 22, clock ticks since boot), None if gone.

    With the pid it tells a process from a later one that reuses the pid.
    """
    try:
        stat = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return None
    fields = stat[stat.rfind(')') + 2 :].split()
    return fields[19] if len(fields) > 19 and fields[0] != 'Z' else None


def orphan_signal(env: dict[str, str] | None = None) -> signal.Signals:
    """What ends a node whose launcher is gone: SIGTERM (a clean stop, the recorder closes its bag),
    or SIGKILL with :data:`ORPHAN_KILL_ENV` = ``1`` (runs whose output nobody keeps: the benchmark's)."""
    return signal.SIGKILL if (os.environ if env is None else env).get(ORPHAN_KILL_ENV) == '1' else signal.SIGTERM


class ParentWatch:
    """A daemon thread that sends SIGTERM to this process once the process that started it is gone.

    Gone means: the parent changed (``os.getppid()``: we were re-parented to init or a subreaper),
    or the launcher named by :data:`PARENT_PID_ENV` no longer runs (or is a zombie, or its pid
    now belongs to another process). SIGTERM, not an exit from the thread: the node then stops in
    its main thread exactly as when the launcher stops it (the recorder closes its bag).
    Checked every :data:`PARENT_WATCH_S` s of wall clock; nothing is watched without a parent
    (started by init, e.g. a container's entry point).
    """

    def __init__(self, period: float = PARENT_WATCH_S, env: dict[str, str] | None = None) -> None:
        self.period = period
        self.ppid = os.getppid()
        raw = (os.environ if env is None else env).get(PARENT_PID_ENV, '')
        self.launcher = int(raw) if raw.isdigit() else None
        self.launcher_start = _start_time(self.launcher) if self.launcher else None
        self.reason: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='parent-watch', daemon=True)

    def gone(self) -> str | None:
        """Why the parent counts as gone (None while it runs)."""
        if self.ppid > 1 and os.getppid() != self.ppid:
            return f'parent process {self.ppid} is gone'
        if self.launcher is not None and (self.launcher_start is None or _start_time(self.launcher) != self.launcher_start):
            return f'launcher process {self.launcher} is gone'
        return None

    def start(self) -> ParentWatch:
        if self.ppid > 1 or self.launcher is not None:
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            reason = self.gone()
            if TERMINATING.is_set():
                return
            if reason is not None:
                self.reason = reason
                sys.stderr.write(f'[parent-watch] {reason}: stopping\n')
                sys.stderr.flush()
                os.kill(os.getpid(), orphan_signal())
                return


def run_node(
    factory: Callable[[], N],
    args: list[str] | None = None,
    *,
    spin: Callable[[N], int | None] = spin_lockstep,
    interrupted: ExitCode = ExitCode.OK,
    drain: tuple[str, ...] = (),
) -> None:
    """Jazzy main() of one node: :func:`run_nodes` with ``factory`` alone, spun by ``spin(node)``
    (``drain``: the node's name to have it take what is still on its way on a stop signal: the recorder)."""

    def spin_one(nodes: list[Node]) -> int | None:
        return spin(nodes[0])  # type: ignore[arg-type]

    run_nodes([factory], args, spin=spin_one, interrupted=interrupted, drain=drain)


def run_nodes(
    factories: list[Callable[[], Node]],
    args: list[str] | None = None,
    *,
    spin: Callable[[list[Node]], int | None] = spin_nodes,
    interrupted: ExitCode = ExitCode.OK,
    drain: tuple[str, ...] = (),
) -> None:
    """Jazzy main(): init, spin, clean shutdown on Ctrl-C, SIGTERM or external shutdown.

    One node per process (``ros2 run``, :func:`run_node`), or several in one (composition,
    ``rrsa_hil``'s ``graph`` executable): the nodes are built in order in one context and spun
    together by ``spin(nodes)`` (default :func:`spin_nodes`); what it returns is the exit code
    of the process (None: :attr:`ExitCode.OK`). A node ends early with :class:`NodeExit`
    (:meth:`LockstepNode.stop_with`): alone in its process it ends the process with its code;
    composed, a node whose run is complete leaves the others running, and a fault of one
    ends the process with that node's code after one stderr line naming it
    (``[graph] node NAME ...``), the others' outputs flushed and the nodes named in ``drain``
    (the recorder) spun until their inputs are quiet, so the bag keeps the last samples.
    Ctrl-C, SIGTERM or an external shutdown leave with ``interrupted``, a
    :class:`ParameterError` (bad parameter) with :attr:`ExitCode.USAGE` and its message on
    stderr. Whatever the end, crash included, every node's ``destroy_node()`` runs (the
    recorder closes its bag there), in reverse order of construction.

    SIGINT and SIGTERM (how the run script stops a node) raise KeyboardInterrupt while the
    context is still valid (rclpy's own handler would shut it down first), so a lockstep node
    waits for its last samples to be acknowledged before it leaves
    (:meth:`LockstepNode.flush_outputs`).

    The process's lifetime is its parent's: the kernel sends SIGTERM when the parent dies
    (:func:`set_parent_death_signal`) and :class:`ParentWatch` does when the parent or the
    launcher (:data:`PARENT_PID_ENV`) is gone; both end as a SIGTERM from the launcher does.
    Once the nodes are being destroyed, SIGINT and SIGTERM are ignored (run_nodes is a process's
    main, never called twice): only SIGKILL cuts the recorder's closing of its bag short.
    """
    signal.signal(signal.SIGINT, _on_stop_signal)
    signal.signal(signal.SIGTERM, _on_stop_signal)
    set_parent_death_signal(orphan_signal())
    watch = ParentWatch().start()
    # The parent may have died before the death signal was armed.
    gone = watch.gone()
    if gone:
        watch.stop()
        sys.stderr.write(f'[parent-watch] {gone}: not starting\n')
        raise SystemExit(int(interrupted))
    nodes: list[Node] = []
    code: int = ExitCode.OK
    composed = len(factories) > 1
    spun = False  # the CPU line only for a process that ran (not after a refused parameter)
    try:
        _arm()
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        for factory in factories:
            # A node that holds a file from its constructor on (the recorder's bag) is built whole: a stop
            # signal meanwhile raises once it is in ``nodes``, so its destroy_node() closes that file (a
            # SIGINT inside the recorder's constructor left a 0-byte bag for the launcher to rebuild).
            whole = bool(getattr(factory, 'BUILD_WHOLE', False))
            if whole:
                _ARMED[0] = False
            nodes.append(factory())
            if whole:
                _arm()
        # Now that rmw's threads exist (they keep their priority): see LOOP_NICE.
        lower_loop_priority()

        spun = True
        code = spin(nodes) or ExitCode.OK
    except NodeExit as exc:
        _ARMED[0] = False
        code = int(exc.code) if isinstance(exc.code, int) else ExitCode.FAILED
        if composed and code != ExitCode.OK:
            sys.stderr.write(f'[graph] node {exc.node} {describe(code)}' + (f': {exc.message}' if exc.message else '') + '\n')
            sys.stderr.flush()
            _after_fault(nodes, exc.node, drain)
    except (KeyboardInterrupt, ExternalShutdownException):
        _ARMED[0] = False
        code = interrupted
        try:
            _arm()  # a second stop signal (not a repeat) cuts the flush short
            for n in nodes:
                if isinstance(n, LockstepNode) and id(n) not in DESTROYED:
                    n.flush_outputs()
            # Quickly: a stopped run must be gone within a second of the signal (the loop stepped no more).
            _drain([n for n in nodes if id(n) not in DESTROYED and n.get_name() in drain], STOP_DRAIN_QUIET_S, once=True)
        except (KeyboardInterrupt, NodeExit):  # a second Ctrl-C: leave now
            pass
        finally:
            _ARMED[0] = False
    except ParameterError as exc:
        _ARMED[0] = False
        sys.stderr.write(f'{exc}\n')
        code = ExitCode.USAGE
    finally:
        _ARMED[0] = False
        # Nothing cuts the end short (a parent-death signal after the launcher's own, a watch
        # that fired meanwhile): the recorder closes its bag here. SIGKILL still ends it.
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        watch.stop()
        name = EXE_NAME if composed else (nodes[0].get_name() if nodes and id(nodes[0]) not in DESTROYED else '')
        for n in reversed(nodes):
            if id(n) not in DESTROYED:
                DESTROYED.add(id(n))
                n.destroy_node()
        rclpy.try_shutdown()
        if spun:
            _report_cpu(name)
            if PROFILE is not None:
                PROFILE.write(max((getattr(n, 'n_steps', 0) for n in nodes), default=0))
    if TERMINATING.is_set():
        # Stopped by a signal: leave now. The interpreter's teardown (rmw's participant among it) took
        # another 0.5 s on the loaded lab PC; the nodes are destroyed and the bag is closed already.
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError, ValueError):
                stream.flush()
        os._exit(int(code))
    if code != ExitCode.OK:
        raise SystemExit(int(code))


#: How a composed process names itself in its CPU line when its nodes have left.
EXE_NAME = 'graph'


def _report_cpu(name: str) -> None:
    """One stderr line with the process's CPU time (user + system, s) and its threads' count: the
    run's profile table (README "Speed") is made of these lines of the nodes' logs."""
    t = os.times()
    try:
        sys.stderr.write(f'[cpu] {name or "process"} {t.user + t.system:.3f} s (user {t.user:.3f}, system {t.system:.3f})\n')
        sys.stderr.flush()
    except OSError:
        pass


def _after_fault(nodes: list[Node], culprit: str, drain: tuple[str, ...]) -> None:
    """A composed node stopped on a fault: the others flush what they sent, the draining nodes
    (the recorder) take it; a second fault meanwhile changes nothing (the first one is the cause)."""
    try:
        _ARMED[0] = not _PENDING[0]  # a stop signal meanwhile cuts this short
        for n in nodes:
            if isinstance(n, LockstepNode) and id(n) not in DESTROYED and n.get_name() != culprit:
                n.flush_outputs()
        _drain([n for n in nodes if id(n) not in DESTROYED and n.get_name() in drain])
    except (NodeExit, KeyboardInterrupt):
        pass
    finally:
        _ARMED[0] = False


#: A draining node is spun until no loop message came for this long, s (at most :data:`DRAIN_LIMIT_S`).
DRAIN_QUIET_S = 0.3
DRAIN_LIMIT_S = 5.0
#: The quiet of the drain after a stop signal, s: the loop nodes stop at once, what they still had
#: on its way comes within this.
STOP_DRAIN_QUIET_S = 0.1


def _drain(nodes: list[Node], quiet_s: float = DRAIN_QUIET_S, once: bool = False) -> None:
    """Spin ``nodes`` (the recorder) until their loop inputs are quiet for ``quiet_s`` (``once``: one
    such spin, else again while anything came, up to :data:`DRAIN_LIMIT_S`)."""
    if not nodes or not nodes[0].context.ok():
        return
    deadline = time.monotonic() + DRAIN_LIMIT_S
    while time.monotonic() < deadline:
        before = sum(getattr(n, 'received', 0) for n in nodes)
        spin_nodes(nodes, kind='waitset', idle_s=quiet_s)
        if once or sum(getattr(n, 'received', 0) for n in nodes) == before:
            return
