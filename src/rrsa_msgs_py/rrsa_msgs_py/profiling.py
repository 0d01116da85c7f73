"""Where a step's CPU goes, by node and by kind (``RRSA_PROFILE=1``; README "Speed", profile table).

Off (the default) it costs nothing: the lockstep layer wraps its take, decode, encode, publish and
callback functions in :meth:`StepProfile.timed` only when the profile is on, when the node is built.
On, each wrapped call adds ~0.2 us (two ``perf_counter_ns``), and at the end of the process one
stderr line ``[profile] {json}`` gives, per node, the nanoseconds spent in each kind:

``take``     ``take_message`` of the loop subscriptions (rcl/rmw + the copy out of the DDS history);
``decode``   the contract's CDR decoders; ``encode`` its encoders;
``publish``  ``Publisher.publish`` of raw bytes (rmw: into the DDS history, then the transport: a
             local reader directly, a reader in another process through shared memory / UDP);
``callback`` the node's whole loop callback (``physics`` = callback - decode - encode - publish);
``record``   the recorder's callback (write into the MCAP chunk, compression at chunk ends);

and, per process, ``main_thread`` (CPU of the thread that runs the loop: the above plus the wait set,
timers, services and the Python loop around them) and ``process`` (all threads: the rest is what
rmw / Fast DDS spends in its own threads, receiving, acknowledging, discovering).
Pure standard library.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any, TypeVar

from .envvars import PROFILE_ENV

#: Prefix of the profile's stderr line.
PROFILE_TAG = '[profile] '
F = TypeVar('F', bound=Callable[..., Any])


class StepProfile:
    """Nanoseconds per (node, kind), accumulated by the wrappers :meth:`timed` returns."""

    def __init__(self) -> None:
        self.ns: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
        self.calls: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
        #: The longest single call per (node, kind), ns (a real-time loop's budget is per call).
        self.max_ns: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
        #: CPU of the composed loop's thread, ns (set by it when it ends; 0: the loop runs on the main thread).
        self.loop_thread_ns = 0

    def timed(self, node: str, kind: str, fn: F) -> F:
        """``fn`` with the time of each call added to ``(node, kind)``."""
        acc = self.ns[node]
        calls = self.calls[node]
        longest = self.max_ns[node]
        clock = time.perf_counter_ns

        def wrapper(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = clock() - t0
                acc[kind] += dt
                calls[kind] += 1
                if dt > longest[kind]:
                    longest[kind] = dt

        return wrapper  # type: ignore[return-value]

    def report(self, steps: int) -> dict[str, Any]:
        """The figures of the process so far (what :meth:`write` prints)."""
        t = os.times()
        return {
            'steps': steps,
            'nodes': {n: dict(k) for n, k in self.ns.items()},
            'calls': {n: dict(k) for n, k in self.calls.items()},
            'max_ns': {n: dict(k) for n, k in self.max_ns.items()},
            'main_thread_ns': int(time.thread_time_ns()),
            'loop_thread_ns': self.loop_thread_ns,
            'process_ns': int((t.user + t.system) * 1e9),
        }

    def write(self, steps: int) -> None:
        try:
            sys.stderr.write(PROFILE_TAG + json.dumps(self.report(steps)) + '\n')
            sys.stderr.flush()
        except OSError:
            pass


def profile_from_env(env: dict[str, str] | None = None) -> StepProfile | None:
    """A :class:`StepProfile` when :data:`PROFILE_ENV` asks for one, else None."""
    value = (os.environ if env is None else env).get(PROFILE_ENV, '')
    return StepProfile() if value not in ('', '0') else None


#: This process's profile (None: off).
PROFILE = profile_from_env()
