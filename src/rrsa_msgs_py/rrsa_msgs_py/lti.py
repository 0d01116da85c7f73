"""Discrete linear time-invariant blocks stepped one sample at a time.

Pure numpy/scipy/numba/stdlib. Every linear block of the installation (quarter car, bench plant,
PID, compensators) is held as a discrete state space ``x[k+1] = A x[k] + B u[k]``,
``y[k] = C x[k] + D u[k]``, its state in a float64 array. The nodes step a block one sample per
call (:meth:`DiscreteLti.step`); the engine's fused loops (rrsa_hil.sim.fused) call the very same
compiled kernels (:func:`lti_output`, :func:`lti_advance`) on the very same state arrays, so their
arithmetic is identical.

Why compiled kernels (numba, ``cache=True``; docs/performance.md): a 4 kHz loop in CPython spends
most of its time in per-call overhead, numpy's small matrix products cost about a microsecond
each. Each row is summed left to right over its non-zero coefficients (the order of the
generated straight-line code the kernels replaced, so the figures of earlier runs stand), with
no fast-math: IEEE double arithmetic, the same in Python and in the kernel.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .jit import njit


@njit(cache=True)
def lti_output(c: np.ndarray, d: np.ndarray, x: np.ndarray, u: np.ndarray, y: np.ndarray) -> None:
    """y = C x + D u (rows summed left to right over their non-zero coefficients)."""
    for i in range(c.shape[0]):
        s = 0.0
        for j in range(c.shape[1]):
            if c[i, j] != 0.0:
                s += c[i, j] * x[j]
        for j in range(d.shape[1]):
            if d[i, j] != 0.0:
                s += d[i, j] * u[j]
        y[i] = s


@njit(cache=True)
def lti_next(a: np.ndarray, b: np.ndarray, x: np.ndarray, u: np.ndarray, xn: np.ndarray) -> None:
    """xn = A x + B u (xn must not be x)."""
    for i in range(a.shape[0]):
        s = 0.0
        for j in range(a.shape[1]):
            if a[i, j] != 0.0:
                s += a[i, j] * x[j]
        for j in range(b.shape[1]):
            if b[i, j] != 0.0:
                s += b[i, j] * u[j]
        xn[i] = s


@njit(cache=True)
def lti_advance(a: np.ndarray, b: np.ndarray, x: np.ndarray, u: np.ndarray) -> None:
    """x <- A x + B u, in place."""
    xn = np.empty(a.shape[0])
    lti_next(a, b, x, u, xn)
    x[:] = xn


@njit(cache=True)
def lti_step(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, x: np.ndarray, u: np.ndarray, y: np.ndarray) -> None:
    """y = C x + D u, then x <- A x + B u."""
    lti_output(c, d, x, u, y)
    lti_advance(a, b, x, u)


@njit(cache=True)
def lti_step1(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, x: np.ndarray, u0: float) -> float:
    """A single-input single-output block: its output for ``u0``, then x <- A x + B u0."""
    s = 0.0
    for j in range(c.shape[1]):
        if c[0, j] != 0.0:
            s += c[0, j] * x[j]
    if d[0, 0] != 0.0:
        s += d[0, 0] * u0
    n = a.shape[0]
    xn = np.empty(n)
    for i in range(n):
        t = 0.0
        for j in range(n):
            if a[i, j] != 0.0:
                t += a[i, j] * x[j]
        if b[i, 0] != 0.0:
            t += b[i, 0] * u0
        xn[i] = t
    x[:] = xn
    return s


class DiscreteLti:
    """A discrete state-space block with its state.

    Args:
        a, b, c, d: matrices, shapes (n, n), (n, m), (p, n), (p, m).
        dt: sample time in s (kept for analysis; stepping does not use it).
    """

    def __init__(self, a: Any, b: Any, c: Any, d: Any, dt: float) -> None:
        # C-contiguous float64 matrices: the kernels' argument types stay one (one compiled version each).
        self.a = np.ascontiguousarray(np.atleast_2d(np.asarray(a, dtype=float)))
        n = self.a.shape[0]
        self.b = np.ascontiguousarray(np.asarray(b, dtype=float).reshape(n, -1))
        self.c = np.ascontiguousarray(np.asarray(c, dtype=float).reshape(-1, n))
        self.d = np.ascontiguousarray(np.asarray(d, dtype=float).reshape(self.c.shape[0], self.b.shape[1]))
        self.dt = float(dt)
        #: The state, shape (n,): the array the kernels step in place.
        self.state = np.zeros(n)
        self._u = np.zeros(self.b.shape[1])
        self._y = np.zeros(self.c.shape[0])

    @property
    def x(self) -> list[float]:
        """The state as a list of floats (a copy; assign to set it)."""
        return [float(v) for v in self.state]

    @x.setter
    def x(self, values: Sequence[Any]) -> None:
        self.state[:] = np.asarray(values, dtype=float)

    @property
    def n_states(self) -> int:
        return int(self.a.shape[0])

    def reset(self, x0: Sequence[Any] | None = None) -> None:
        """Set the state (zeros by default)."""
        self.state[:] = 0.0 if x0 is None else np.asarray(x0, dtype=float)

    def step(self, u: Sequence[Any]) -> list[Any]:
        """Output for input ``u`` at this sample, then advance the state one sample."""
        uu = self._u
        uu[:] = u
        y = self._y
        lti_step(self.a, self.b, self.c, self.d, self.state, uu, y)
        return [float(v) for v in y]

    def peek(self, u: Sequence[Any]) -> tuple[list[Any], list[Any]]:
        """(next state, output) for ``u`` without changing the state."""
        uu = np.asarray(u, dtype=float).reshape(self.b.shape[1])
        y = np.empty(self.c.shape[0])
        xn = np.empty(self.n_states)
        lti_output(self.c, self.d, self.state, uu, y)
        lti_next(self.a, self.b, self.state, uu, xn)
        return [float(v) for v in xn], [float(v) for v in y]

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
