"""Discrete linear time-invariant blocks stepped one sample at a time.

Pure numpy/scipy/stdlib. Every linear block of the installation (quarter car, bench plant, PID,
compensators) is held as a discrete state space ``x[k+1] = A x[k] + B u[k]``,
``y[k] = C x[k] + D u[k]``. The engine and the nodes step the same objects, one sample per
call, so their arithmetic is identical.

Why generated code: a 4 kHz loop in CPython spends most of its time in per-call overhead;
numpy's small matrix products cost about a microsecond each, more than the arithmetic. The
step function is therefore generated once per matrix set as straight-line float code (the
coefficients inlined with ``repr``, exact). The same function steps numpy arrays of
configurations elementwise, which is how batched studies run.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

_Step = Callable[[Sequence[Any], Sequence[Any]], tuple[list[Any], list[Any]]]


def _lin(row: np.ndarray, names: Sequence[str]) -> str:
    terms = [f'{float(a)!r}*{n}' for a, n in zip(row, names) if a != 0.0]
    return ' + '.join(terms) if terms else '0.0'


def compile_step(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> _Step:
    """Straight-line ``(x, u) -> (x_next, y)`` for the given matrices (shapes n x n, n x m, p x n, p x m)."""
    n, m, p = a.shape[0], b.shape[1], c.shape[0]
    xs = [f'x{i}' for i in range(n)]
    us = [f'u{j}' for j in range(m)]
    lines = ['def step(x, u):']
    if n:
        lines.append(f'    {", ".join(xs)}, = x')
    if m:
        lines.append(f'    {", ".join(us)}, = u')
    for i in range(p):
        lines.append(f'    y{i} = {_lin(np.concatenate([c[i], d[i]]), xs + us)}')
    for i in range(n):
        lines.append(f'    n{i} = {_lin(np.concatenate([a[i], b[i]]), xs + us)}')
    lines.append(f'    return [{", ".join(f"n{i}" for i in range(n))}], [{", ".join(f"y{i}" for i in range(p))}]')
    scope: dict[str, Any] = {}
    exec('\n'.join(lines), scope)  # noqa: S102 - source built above from float reprs only
    step: _Step = scope['step']
    return step


class DiscreteLti:
    """A discrete state-space block with its state.

    Args:
        a, b, c, d: matrices, shapes (n, n), (n, m), (p, n), (p, m).
        dt: sample time in s (kept for analysis; stepping does not use it).
    """

    def __init__(self, a: Any, b: Any, c: Any, d: Any, dt: float) -> None:
        self.a = np.atleast_2d(np.asarray(a, dtype=float))
        n = self.a.shape[0]
        self.b = np.asarray(b, dtype=float).reshape(n, -1)
        self.c = np.asarray(c, dtype=float).reshape(-1, n)
        self.d = np.asarray(d, dtype=float).reshape(self.c.shape[0], self.b.shape[1])
        self.dt = float(dt)
        self._step = compile_step(self.a, self.b, self.c, self.d)
        self.x: list[Any] = [0.0] * n

    @property
    def n_states(self) -> int:
        return int(self.a.shape[0])

    def reset(self, x0: Sequence[Any] | None = None) -> None:
        """Set the state (zeros by default)."""
        self.x = list(x0) if x0 is not None else [0.0] * self.n_states

    def step(self, u: Sequence[Any]) -> list[Any]:
        """Output for input ``u`` at this sample, then advance the state one sample."""
        self.x, y = self._step(self.x, u)
        return y

    def peek(self, u: Sequence[Any]) -> tuple[list[Any], list[Any]]:
        """(next state, output) for ``u`` without changing the state."""
        return self._step(self.x, u)

    def dc_gain(self) -> np.ndarray:
        """Steady-state gain C (I - A)^-1 B + D, shape (p, m)."""
        eye = np.eye(self.n_states)
        return self.c @ np.linalg.solve(eye - self.a, self.b) + self.d


#: (A, B, C, D) of a state space.
Matrices = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def series_matrices(first: Matrices, second: Matrices) -> Matrices:
    """(A, B, C, D) of ``second`` fed by the output of ``first`` (single input, single output),
    states [first's, second's]."""
    a0, b0, c0, d0 = first
    a1, b1, c1, d1 = second
    n0, n1 = a0.shape[0], a1.shape[0]
    a = np.zeros((n0 + n1, n0 + n1))
    a[:n0, :n0] = a0
    a[n0:, :n0] = b1 @ c0
    a[n0:, n0:] = a1
    return a, np.vstack([b0, b1 @ d0]), np.hstack([d1 @ c0, c1]), d1 @ d0


def series(first: DiscreteLti, second: DiscreteLti) -> DiscreteLti:
    """``second`` after ``first`` as one block (see :func:`series_matrices`)."""
    return DiscreteLti(*series_matrices((first.a, first.b, first.c, first.d), (second.a, second.b, second.c, second.d)), first.dt)


def sos_lti(sos: Any, dt: float) -> DiscreteLti:
    """Second-order sections (``scipy.signal`` sos rows) in series as one block: each section its own
    two states, so that every state stays near unit scale (a single companion form of the product
    does not: see rrsa_compensator.controller's Tustin designs)."""
    # lazy: scipy.signal takes seconds to import; the bench_plant node needs it only with a sensor filter
    import scipy.signal as sig

    m: Matrices = (np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1)))
    for sec in np.atleast_2d(sos):
        ai, bi, ci, di = sig.tf2ss(sec[:3], sec[3:])
        m = series_matrices(m, (np.asarray(ai), np.asarray(bi), np.asarray(ci), np.asarray(di)))
    return DiscreteLti(*m, dt)


def zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of x' = A x + B u over dt (inputs held)."""
    n, m = a.shape[0], b.shape[1]
    big = np.zeros((n + m, n + m))
    big[:n, :n] = a
    big[:n, n:] = b
    # Not at module level: every node imports this module, only a model discretised from continuous
    # matrices needs expm; lazy: scipy.linalg costs ~0.5 s of a process's start
    from scipy.linalg import expm

    e = expm(big * dt)
    return e[:n, :n], e[:n, n:]
