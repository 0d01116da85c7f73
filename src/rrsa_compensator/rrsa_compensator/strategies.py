"""RRSA control strategies for vehicle mode (force on the sprung mass, N).

All of them read the quarter car at the current step (deflection zs - zu in m, sprung speed
zs' and relative speed zs' - zu' in m/s) and give the force F on the sprung mass for this
step (the damper pushes the unsprung mass with -F):

- passive: ``F = -c (zs' - zu')``
- sky-hook: ``F = -c_s zs' - c (zs' - zu')``
- spring negation: ``F = ks (zs - zu) - c (zs' - zu')`` (cancels the suspension spring about
  the loaded equilibrium; the actuator does not carry the static weight).

Coefficients may be floats or numpy arrays (one configuration per element).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rrsa_msgs_py.jit import njit
from rrsa_msgs_py.params import ParamSet, param

from .errors import CompensatorParameterError


@dataclass(frozen=True)
class StrategyParams(ParamSet):
    """Parameters of the ``rrsa_controller`` node."""

    error = CompensatorParameterError
    prefix = 'rrsa_controller'

    strategy: str = param('passive', 'RRSA control strategy', choices=('passive', 'skyhook', 'spring_negation'))
    c: float = param(2500.0, 'relative (passive) damping coefficient c', 'Ns/m', lo=0.0, hi=20000.0)
    c_s: float = param(10000.0, 'sky-hook damping coefficient c_s', 'Ns/m', lo=0.0, hi=100000.0)
    spring_stiffness: float = param(
        43900.0, 'suspension stiffness cancelled by spring negation (vehicle ks)', 'N/m', lo=0.0, hi=1e7
    )


def strategy_gains(p: StrategyParams, c: Any = None, c_s: Any = None) -> tuple[Any, Any, Any]:
    """(k_defl, k_vs, k_vrel) with F = k_defl (zs - zu) + k_vs zs' + k_vrel (zs' - zu').

    ``c``/``c_s`` override the parameters (numpy arrays for batched configurations).
    """
    c = p.c if c is None else c
    if p.strategy == 'passive':
        return 0.0, 0.0, -c
    if p.strategy == 'skyhook':
        return 0.0, -(p.c_s if c_s is None else c_s), -c
    return p.spring_stiffness, 0.0, -c


@njit(cache=True)
def strategy_force_step(k_defl: float, k_vs: float, k_vrel: float, deflection: float, vs: float, v_rel: float) -> float:
    """Force on the sprung mass of one step, N (the engine's fused loop runs this kernel too)."""
    return k_defl * deflection + k_vs * vs + k_vrel * v_rel


def strategy_force(gains: tuple[Any, Any, Any], deflection: Any, vs: Any, v_rel: Any) -> Any:
    """Force on the sprung mass, N, for gains from :func:`strategy_gains` (floats: the kernel
    :func:`strategy_force_step`; arrays: elementwise, the same operations)."""
    k_defl, k_vs, k_vrel = gains
    args = (k_defl, k_vs, k_vrel, deflection, vs, v_rel)
    if all(type(a) is float for a in args):
        return strategy_force_step(*args)
    return k_defl * deflection + k_vs * vs + k_vrel * v_rel
