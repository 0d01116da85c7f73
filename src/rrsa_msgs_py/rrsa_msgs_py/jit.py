"""numba's ``njit`` for the pure cores' kernels, typed for mypy.

Compiled code is cached on disk (``cache=True``): ``scripts/setup.sh`` compiles every kernel once
(:mod:`rrsa_hil.sim.warm`), so that a run, a node or a timed benchmark loads machine code
and never compiles. numba writes a cache file to a temporary name and renames it into place, so
processes that start together read whole files; two that find no cache both compile and the last
rename wins (test/test_jit.py starts two at once).

Where the cache lives: ``NUMBA_CACHE_DIR`` when set, else numba's default, ``__pycache__`` beside
each source file (the worktree's src/, which the editable install and the colcon symlink install
both import from).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar('F', bound=Callable[..., Any])


def njit(*, cache: bool = True) -> Callable[[F], F]:
    """``numba.njit(cache=cache)`` (no fast-math: IEEE arithmetic, the same as CPython's floats)."""

    def wrap(fn: F) -> F:
        return cast(F, numba.njit(cache=cache)(fn))

    return wrap
