"""A run's processes: :class:`Proc` (a node's process and its log) and how they are stopped.

Stopping a process is ros2/launch's ladder (:func:`stop_processes`): SIGINT, SIGTERM after
``sigterm_timeout`` (5 s), SIGKILL after another ``sigkill_timeout`` (5 s), each to the process
group (every process is started in a session of its own).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass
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
