"""A run's processes: :class:`Proc` (a node's process and its log) and how they are stopped.

Stopping a process is ros2/launch's ladder (:func:`stop_processes`): SIGINT, SIGTERM after
``sigterm_timeout`` (5 s), SIGKILL after another ``sigkill_timeout`` (5 s), each to the process
group (every process is started in a session of its own). A process that has not yet set up its
own stop handling (still importing: no SIGTERM handler yet) gets SIGTERM at once instead of SIGINT: it
has nothing to save, and SIGINT would leave a KeyboardInterrupt traceback in its log.

The launcher's own stop signals are :class:`StopSignals`: SIGINT, SIGTERM and SIGHUP interrupt the
run once (:class:`Interrupted`); any later one is only counted, so that nothing cuts the stopping of
the nodes short and no traceback reaches the terminal.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import IO, Any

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


_PR_SET_PDEATHSIG = 1


def die_with_parent(sig: signal.Signals = signal.SIGKILL) -> Callable[[], None]:
    """A ``preexec_fn`` for :class:`subprocess.Popen`: the child gets ``sig`` from the kernel when the
    process that starts it ends, however it ends (SIGKILL included: no handler of the parent runs then).

    For helpers that hold nothing to save (a benchmark's outside reader, a round-trip peer, a graph
    query): SIGKILL by default. Linux only (``prctl(PR_SET_PDEATHSIG)``, kept across ``exec``);
    elsewhere a no-op. The parent may die between the fork and the ``prctl``: the child then sees
    another parent and leaves at once. The death signal comes when the parent's *thread* that
    started the child ends: start such helpers from the main thread."""
    parent = os.getpid()
    prctl = None
    if sys.platform.startswith('linux'):
        # Looked up here: the child of a threaded parent must not dlopen between fork and exec.
        with suppress(OSError, AttributeError):
            prctl = ctypes.CDLL(None, use_errno=True).prctl

    def preexec() -> None:
        if prctl is None:
            return
        prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent:
            os._exit(1)

    return preexec


#: The signals that stop a run (Ctrl-C, ``kill``, a closed terminal).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Interrupted(KeyboardInterrupt):
    """The run was interrupted by a stop signal (``signame``: ``SIGINT``, ``SIGTERM``, ``SIGHUP``)."""

    def __init__(self, signame: str) -> None:
        super().__init__(signame)
        self.signame = signame


class StopSignals:
    """The launcher's handler of :data:`STOP_SIGNALS`.

    Every signal is recorded (:attr:`received`, :attr:`event`); only the first one raises, and only
    while :attr:`armed` (the run's start-up and its wait): :class:`Interrupted` in the main thread.
    Why once: a second Ctrl-C, or a closed terminal's repeated SIGHUP, raised in the middle of
    stopping the nodes left a traceback and nodes half stopped; the stop takes well under a second,
    so there is nothing for a second signal to hurry. Not armed (imports, the run's own end), a signal
    is only recorded: :meth:`arm` raises it then, or the run's end reports it. Within :meth:`deferred`
    (starting a process: a half-made Popen would leave a node nobody stops) the raise waits for its end.
    A signal ignored when the launcher started (``nohup``; SIGINT of a job started in the background)
    stays ignored.
    """

    def __init__(self) -> None:
        self.received: list[str] = []
        self.event = threading.Event()
        self.armed = False
        self._raised = False
        self._deferred = 0
        self._previous: dict[signal.Signals, Any] = {}

    def install(self) -> StopSignals:
        for sig in STOP_SIGNALS:
            if sig == signal.SIGTERM or signal.getsignal(sig) is not signal.SIG_IGN:
                self._previous[sig] = signal.signal(sig, self._on_signal)
        return self

    def restore(self) -> None:
        """The handlers from before :meth:`install` (a caller that runs :func:`main` in-process)."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        self._previous.clear()

    @property
    def first(self) -> str | None:
        """The name of the first stop signal received (None: none)."""
        return self.received[0] if self.received else None

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.received.append(signal.Signals(signum).name)
        self.event.set()
        self._maybe_raise()

    def _maybe_raise(self) -> None:
        if self.received and self.armed and not self._raised and not self._deferred:
            self._raised = True
            raise Interrupted(self.received[0])

    def arm(self) -> None:
        """From now on the first signal interrupts (at once, if one came already)."""
        self.armed = True
        self._maybe_raise()

    def disarm(self) -> None:
        """From now on signals are only recorded (the run is ending by itself)."""
        self.armed = False

    @contextmanager
    def deferred(self) -> Iterator[None]:
        """A block that a signal does not interrupt: the raise comes at its end."""
        self._deferred += 1
        try:
            yield
        finally:
            self._deferred -= 1
        self._maybe_raise()


def _handles_sigterm(pid: int) -> bool:
    """Whether process ``pid`` has a handler of SIGTERM (``/proc/PID/status`` SigCgt; True where unknown)."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('SigCgt:'):
                return bool(int(line.split()[1], 16) >> (signal.SIGTERM - 1) & 1)
    except (OSError, ValueError, IndexError):
        pass
    return True


def _signal_group(popen: subprocess.Popen[Any], sig: signal.Signals) -> None:
    """``sig`` to the process group of ``popen`` (its own session: the node and its children).

    SIGINT to a process without its stop handling yet (no SIGTERM handler: still importing) is sent
    as SIGTERM: its default action ends it silently, where SIGINT would leave a traceback (or, ignored
    as in a background job, nothing until the next rung)."""
    if sig == signal.SIGINT and not _handles_sigterm(popen.pid):
        sig = signal.SIGTERM
    with suppress(ProcessLookupError):
        os.killpg(popen.pid, sig)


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
            with suppress(subprocess.TimeoutExpired):
                p.wait(timeout=None if deadline is None else max(0.0, deadline - time.monotonic()))
