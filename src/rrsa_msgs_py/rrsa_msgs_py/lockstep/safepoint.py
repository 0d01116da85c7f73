"""Where a stop signal takes effect while the wait-set loop runs: between two messages, never inside one.

A stop signal (SIGINT, SIGTERM: :func:`~rrsa_msgs_py.lockstep.lifetime.run_nodes`) raises
KeyboardInterrupt in the main thread. Raised wherever the main thread happens to be, it cut the
loop inside the handling of one message: between ``take_message`` and its callback (the message
taken was lost while the recorder, draining after the signal, took the ones after it: a bag with
one step missing in the middle of a topic), between a hand-off's ``popleft`` and its delivery, or
inside the recorder's write or checkpoint of its MCAP (a file cut mid-record, repaired by the
launcher). So while :func:`~rrsa_msgs_py.lockstep.spin.spin_nodes`' wait-set loop runs
(:data:`DEFER`), the signal handler only notes the signal (:data:`PENDING`); the loop raises it at
its next safe point (before the next message), and so do the waits inside a callback that may
last (a backpressure wait on a full history, a node's flush of its outputs): :func:`check`.
"""

from __future__ import annotations

#: [whether a stop signal is to be noted, not raised]: set while the wait-set loop runs.
DEFER = [False]
#: [whether a noted stop signal waits to be raised at the next safe point].
PENDING = [False]


def check() -> None:
    """A safe point: raise the noted stop signal (KeyboardInterrupt), if any."""
    if PENDING[0]:
        PENDING[0] = False
        raise KeyboardInterrupt
