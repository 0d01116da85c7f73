"""Stability of the bench and of the HIL loop from the composed discrete loop.

Poles are reported as continuous equivalents ``s = ln(z) / dt`` (1/s), so that a real part
is a growth rate; poles at z = 0 (pure one-sample delays of the discrete PID) are left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rrsa_bench_sim.bench import BenchParams
from rrsa_hil.config.run import RunConfig
from rrsa_hil.sim.linear import build_loop
from rrsa_qcm.quarter_car import natural_frequencies


@dataclass(frozen=True)
class StabilityResult:
    """Poles (continuous equivalents, 1/s), the largest real part, and the verdict."""

    poles: np.ndarray
    max_real_part: float
    stable: bool

    @property
    def dominant_hz(self) -> float:
        """Frequency of the pole with the largest real part, Hz."""
        p = self.poles[np.argmax(self.poles.real)]
        return abs(p.imag) / (2.0 * math.pi)

    def as_dict(self) -> dict[str, Any]:
        order = np.argsort(-self.poles.real)
        return {
            'poles': [[float(p.real), float(p.imag)] for p in self.poles[order]],
            'max_real_part': self.max_real_part,
            'stable': self.stable,
            'dominant_frequency_hz': self.dominant_hz,
        }


def _result(zpoles: np.ndarray, dt: float) -> StabilityResult:
    zp = zpoles[np.abs(zpoles) > 1e-9]
    s = np.log(zp.astype(complex)) / dt
    mx = float(np.max(s.real)) if len(s) else -math.inf
    return StabilityResult(s, mx, bool(np.all(np.abs(zpoles) < 1.0)))


def analyse(cfg: RunConfig, design_bench: BenchParams | None = None) -> dict[str, Any]:
    """``{'bench': ..., 'hil': ..., 'natural_frequencies_hz': [f1, f2]}``; ``design_bench`` as in
    :func:`rrsa_hil.sim.linear.build_loop`."""
    dt = 1.0 / cfg.fs
    nf = natural_frequencies(cfg.quarter_car)
    return {
        'bench': _result(build_loop(cfg, 'bench', design_bench).poles(), dt).as_dict(),
        'hil': _result(build_loop(cfg, 'hil', design_bench).poles(), dt).as_dict(),
        'vehicle': _result(build_loop(cfg, 'vehicle').poles(), dt).as_dict(),
        'natural_frequencies_hz': [nf.body_hz, nf.wheel_hz],
    }
