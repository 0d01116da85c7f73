"""A paced loop's real-time measures: the garbage collector out of the loop, and (``--rt``) the loop
thread under SCHED_FIFO, on one core, with its memory locked.

Why the collector: a generation-0 collection runs whenever allocations pass a threshold, i.e. in the
middle of some step, and a full one takes milliseconds with the objects of six nodes and rclpy: steps
late at 4 kHz. Paced, :class:`GcControl` freezes what start-up built (never scanned again), turns the
automatic collector off and collects generation 0 (then, rarely, 1) in small steps only while the loop
waits for its next release with time to spare. Most garbage is freed by reference counting anyway;
the collector only finds cycles.

Why ``--rt`` (:data:`~rrsa_msgs_py.envvars.RT_ENV`): without it the loop thread shares the cores with
every other process by the fair scheduler. Each measure is tried and, where the system refuses it (no
CAP_SYS_NICE, a container's limits), one stderr line says so and the run goes on. Pure standard library.
"""

from __future__ import annotations

import ctypes
import gc
import os
import sys
import threading
from dataclasses import dataclass

from ..envvars import LOOP_GC_ENV, RT_ENV

#: SCHED_FIFO priority of the loop thread with ``--rt`` (1..99; the kernel's IRQ threads run at 50).
RT_PRIORITY = 50
_MCL_CURRENT = 1
_MCL_FUTURE = 2
#: A generation-0 collection only with at least this much time before the next release, s.
GC_SLACK_S = 100e-6
#: ... and only once this many objects are pending in generation 0 (CPython's automatic threshold: 2000).
GC_GEN0_PENDING = 700
#: Every this many generation-0 collections, one of generation 1 (what the automatic collector does at 10).
GC_GEN1_EVERY = 10


@dataclass
class GcControl:
    """The collector of a paced loop process: frozen start-up, collections only in the loop's slack."""

    active: bool = False
    collections: int = 0

    def start(self) -> None:
        """After start-up (the nodes are built): freeze what exists, turn the automatic collector off."""
        if self.active or os.environ.get(LOOP_GC_ENV, '1') == '0':
            return
        gc.collect()
        gc.freeze()
        gc.disable()
        self.active = True

    def slack(self, seconds: float) -> None:
        """The loop has ``seconds`` before its next release: collect a little if it is worth it."""
        if not self.active or seconds < GC_SLACK_S or gc.get_count()[0] < GC_GEN0_PENDING:
            return
        self.collections += 1
        gc.collect(1 if self.collections % GC_GEN1_EVERY == 0 else 0)

    def stop(self) -> None:
        if self.active:
            self.active = False
            gc.enable()
            gc.unfreeze()


def rt_requested(env: dict[str, str] | None = None) -> bool:
    """Whether the launcher's ``--rt`` is set for this process (:data:`RT_ENV`)."""
    return (os.environ if env is None else env).get(RT_ENV, '') not in ('', '0')


def _say(what: str) -> None:
    try:
        sys.stderr.write(f'[rt] {what}\n')
        sys.stderr.flush()
    except OSError:
        pass


def _others_to(cores: set[int]) -> list[str]:
    """Every other thread of this process onto ``cores`` (Linux: affinity is per thread)."""
    me = threading.get_native_id()
    try:
        tids = [int(t) for t in os.listdir('/proc/self/task')]
    except OSError as exc:
        _say(f"--rt: the other threads cannot be listed ({exc}); they may share the loop's core")
        return ['others_affinity']
    failed = 0
    for tid in tids:
        if tid == me:
            continue
        try:
            os.sched_setaffinity(tid, cores)
        except OSError:
            failed += 1  # a thread that ended meanwhile
    if failed == len(tids) - 1 and failed:
        _say(f"--rt: the other threads could not be moved off the loop's core ({failed} refused)")
        return ['others_affinity']
    return []


def apply_rt(priority: int = RT_PRIORITY, others_elsewhere: bool = False) -> list[str]:
    """SCHED_FIFO at ``priority`` and one core for the calling thread (the loop's), ``mlockall`` for
    the process; with ``others_elsewhere`` the process's other threads (and those they start) on the
    other cores; returns what was refused (each also one stderr line)."""
    refused: list[str] = []
    if not sys.platform.startswith('linux'):
        _say('--rt: not Linux, running without SCHED_FIFO, CPU affinity or locked memory')
        return ['all']
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        refused.append('sched_fifo')
        _say(f'--rt: SCHED_FIFO priority {priority} refused ({exc}); the loop runs at normal priority')
    try:
        cores = sorted(os.sched_getaffinity(0))
        # The last allowed core: the first ones take most interrupts and other processes.
        os.sched_setaffinity(0, {cores[-1]})
    except (OSError, AttributeError, IndexError) as exc:
        refused.append('affinity')
        _say(f'--rt: CPU affinity refused ({exc}); the loop may move between cores')
    else:
        if others_elsewhere and len(cores) > 1:
            refused += _others_to(set(cores[:-1]))
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if int(libc.mlockall(_MCL_CURRENT | _MCL_FUTURE)) != 0:
            err = ctypes.get_errno()
            raise OSError(err, os.strerror(err))
    except (OSError, AttributeError) as exc:
        refused.append('mlockall')
        _say(f'--rt: mlockall refused ({exc}); memory may be paged out')
    return refused
