"""The ROS domain lock: one ``ROS_DOMAIN_ID`` per run or test on this machine.

Two graphs on one domain join each other (a second run's nodes would step the first run's
loop). Every run of the run script and every ROS test therefore holds its domain ID through a
lock file, ``/tmp/rrsa-domain-<ID>.lock`` (``flock``, released when the file is closed, also
when the process dies): another checkout, CI job or pytest worker on the same machine picks
another ID, or waits for this one.

Domain IDs: the run script picks from 100..199 (:data:`RUN_DOMAINS`); Fast DDS's default
port mapping refuses IDs above 232 (UDP ports past 65535), so IDs above that need a profile
with another port base (the fault suite has one).
"""

from __future__ import annotations

import fcntl
import os
import random
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import IO

from rrsa_hil.errors import HilError

#: Domain IDs the run script picks from when the environment names none.
RUN_DOMAINS = range(100, 200)


def lock_path(domain: int) -> str:
    """The lock file of ``domain`` (shared by every run and test of every checkout)."""
    return f'/tmp/rrsa-domain-{domain}.lock'


def _try_lock(domain: int) -> IO[str] | None:
    fh = open(lock_path(domain), 'w')  # noqa: SIM115 - returned open: it holds the lock
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        return None
    return fh


def pick_domain(ids: Sequence[int] = RUN_DOMAINS, wait: float = 0.0) -> tuple[int, IO[str]]:
    """A domain ID of ``ids`` that no other run or test holds, and the open lock file that
    holds it (close it to release the ID). ``wait``: seconds to keep trying while every ID is
    held (0: fail at once)."""
    order = list(ids)
    if not order:
        msg = 'no ROS domain ID to pick from'
        raise HilError(msg)
    deadline = time.monotonic() + wait
    while True:
        random.shuffle(order)
        for d in order:
            fh = _try_lock(d)
            if fh is not None:
                return d, fh
        if time.monotonic() >= deadline:
            which = str(order[0]) if len(order) == 1 else f'{min(order)}..{max(order)}'
            msg = f'no free ROS domain ID in {which}' + (f' (waited {wait:g} s)' if wait else '')
            raise HilError(msg)
        time.sleep(0.2)


@contextmanager
def held_domain(ids: Sequence[int] = RUN_DOMAINS, wait: float = 0.0) -> Iterator[int]:
    """:func:`pick_domain` for a ``with`` block: the ID is released when the block ends."""
    dom, fh = pick_domain(ids, wait)
    try:
        yield dom
    finally:
        fh.close()


def domain_env(domain: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (default: this process's environment) on ``domain``, discovery on localhost only."""
    env = dict(os.environ if base is None else base)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env
