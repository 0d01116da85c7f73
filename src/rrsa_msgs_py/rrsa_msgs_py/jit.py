"""numba's ``njit`` for the pure cores' kernels, typed for mypy.

Compiled code is cached on disk (``cache=True``): ``scripts/setup.sh`` compiles every kernel once
(:mod:`rrsa_hil.sim.warm`), so that a run, a node or a timed benchmark loads machine code
and never compiles. numba writes a cache file to a temporary name and renames it into place, so
processes that start together read whole files; two that find no cache both compile and the last
rename wins (test/test_jit.py starts two at once).

Where the cache lives: ``NUMBA_CACHE_DIR`` when set, else numba's default, ``__pycache__`` beside
each source file (the worktree's src/, which the editable install and the colcon symlink install
both import from: build/PKG/PKG is a link to src/PKG/PKG).

Stale code: numba checks a cached kernel against its own file's time stamp only, not against the
kernels it calls in other files (the fused loop inlines the cores' kernels). So this module stamps the
digest of every kernel file (:data:`KERNEL_FILES`) beside its own cache; when the digest changes, the
kernel caches of those files are removed before anything loads them, and the next call compiles.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

import numba

#: The files holding kernels, package/module paths under src/PKG/ (or under an installed PKG/).
KERNEL_FILES = (
    'rrsa_msgs_py/jit.py',
    'rrsa_msgs_py/lti.py',
    'rrsa_qcm/quarter_car.py',
    'rrsa_bench_sim/interlock.py',
    'rrsa_bench_sim/rrsa_electric.py',
    'rrsa_compensator/ats.py',
    'rrsa_compensator/controller.py',
    'rrsa_compensator/strategies.py',
    'rrsa_hil/sim/fused.py',
)


def _kernel_paths() -> list[Path]:
    pkg = Path(__file__).resolve().parent
    found = []
    for rel in KERNEL_FILES:
        top, _, rest = rel.partition('/')
        for cand in (pkg.parents[1] / top / top / rest, pkg.parent / top / rest):
            if cand.is_file():
                found.append(cand)
                break
    return found


def _drop_stale_caches() -> None:
    """Remove the kernel caches of :data:`KERNEL_FILES` when their sources changed since the stamp."""
    if os.environ.get('NUMBA_CACHE_DIR'):
        return  # a cache of the user's choosing: numba's own checks only
    paths = _kernel_paths()
    digest = hashlib.sha256(b''.join(p.read_bytes() for p in paths)).hexdigest()
    stamp = Path(__file__).resolve().parent / '__pycache__' / 'rrsa-kernels.sha256'
    with contextlib.suppress(OSError):
        if stamp.read_text() == digest:
            return
    for p in paths:
        for f in (p.parent / '__pycache__').glob(f'{p.stem}.*.nb[ic]'):
            with contextlib.suppress(OSError):
                f.unlink()
    with contextlib.suppress(OSError):
        stamp.parent.mkdir(exist_ok=True)
        tmp = stamp.with_suffix(f'.{os.getpid()}')
        tmp.write_text(digest)
        tmp.replace(stamp)


_drop_stale_caches()

F = TypeVar('F', bound=Callable[..., Any])


def njit(*, cache: bool = True) -> Callable[[F], F]:
    """``numba.njit(cache=cache)`` (no fast-math: IEEE arithmetic, the same as CPython's floats)."""

    def wrap(fn: F) -> F:
        return cast(F, numba.njit(cache=cache)(fn))

    return wrap
