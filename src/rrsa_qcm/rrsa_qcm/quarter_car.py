"""2-DOF quarter car about its loaded equilibrium, discrete at the loop rate.

Units: m, m/s, m/s^2, N, kg. State ``[zs, vs, zu, vu, zr]`` (sprung and unsprung positions
and speeds from the loaded equilibrium, road height). Inputs per step ``[w, F]``: the road
velocity held over the step (so the road is piecewise linear, exactly as the road profile
produces it) and the damper force F on the sprung mass (+F pushes the sprung mass up and
the unsprung mass down), both held over the step (zero-order hold, as on the real-time unit).

The equations (docs/modelling.md)::

    ms zs'' = -ks (zs - zu) - cs (zs' - zu') + F
    mu zu'' =  ks (zs - zu) + cs (zs' - zu') - F + (Ft - Fz0)
    Ft = max(0, Fz0 + kt (zr - zu) + ct (zr' - zu'))

are linear while the tyre is in contact and linear again when it has lifted off
(Ft = 0, the unsprung mass feels -Fz0). Each is discretised exactly (ZOH); the step takes
the contact state from the tyre force at the start of the step, so lift-off is resolved to
one sample (250 us), which is what a 4 kHz real-time unit does too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rrsa_msgs_py.lti import DiscreteLti, zoh
from rrsa_msgs_py.oneline import shown
from rrsa_msgs_py.params import ParamSet, param
from rrsa_msgs_py.timebase import DT

from .errors import QcmParameterError

G = 9.81  # m/s^2


@dataclass(frozen=True)
class QuarterCarParams(ParamSet):
    """Quarter-car parameters (defaults: the Jeep Renegade of the HIL studies)."""

    error = QcmParameterError
    prefix = 'quarter_car'

    sprung_mass: float = param(416.5, 'sprung mass ms', 'kg', lo=1.0, hi=5000.0)
    unsprung_mass: float = param(40.0, 'unsprung mass mu', 'kg', lo=1.0, hi=2000.0)
    spring_stiffness: float = param(23256.0, 'suspension stiffness ks', 'N/m', lo=0.0, hi=1e7)
    passive_damping: float = param(0.0, 'passive suspension damping cs', 'Ns/m', lo=0.0, hi=1e5)
    tyre_stiffness: float = param(223e3, 'tyre stiffness kt', 'N/m', lo=1.0, hi=1e8)
    tyre_damping: float = param(0.0, 'tyre damping ct', 'Ns/m', lo=0.0, hi=1e5)
    tau_qc: float = param(
        0.115, 'linkage ratio: suspension deflection per RRSA rotation', 'm/rad', lo=1e-4, hi=10.0, lo_open=True
    )

    @property
    def static_load(self) -> float:
        """Fz0 = (ms + mu) g, N."""
        return (self.sprung_mass + self.unsprung_mass) * G


PRESETS: dict[str, QuarterCarParams] = {
    'jeep': QuarterCarParams(),
    'stelvio': QuarterCarParams(
        sprung_mass=521.75,
        unsprung_mass=55.0,
        spring_stiffness=43900.0,
        passive_damping=0.0,
        tyre_stiffness=255e3,
        tyre_damping=50.0,
        tau_qc=0.115,
    ),
}


def preset(name: str) -> QuarterCarParams:
    """The named vehicle (``jeep`` or ``stelvio``)."""
    try:
        return PRESETS[name]
    except KeyError:
        msg = f'invalid parameter vehicle: must be one of {", ".join(PRESETS)}, got {shown(name)}'
        raise QcmParameterError(msg) from None


@dataclass(frozen=True)
class NaturalFrequencies:
    """Undamped 2-DOF frequencies, Hz: body (sprung) and wheel-hop (unsprung) modes."""

    body_hz: float
    wheel_hz: float


def natural_frequencies(p: QuarterCarParams) -> NaturalFrequencies:
    """Roots of ``ms mu w^4 - (kt ms + ks (ms + mu)) w^2 + ks kt = 0``."""
    ms, mu, ks, kt = p.sprung_mass, p.unsprung_mass, p.spring_stiffness, p.tyre_stiffness
    w2 = np.roots([ms * mu, -(kt * ms + ks * (ms + mu)), ks * kt])
    w = np.sqrt(np.sort(w2.real)) / (2.0 * math.pi)
    return NaturalFrequencies(float(w[0]), float(w[1]))


def continuous_model(p: QuarterCarParams, contact: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of ``x' = A x + B [w, F, 1]`` (the constant input carries -Fz0 off the ground)."""
    ms, mu = p.sprung_mass, p.unsprung_mass
    ks, cs = p.spring_stiffness, p.passive_damping
    kt, ct = (p.tyre_stiffness, p.tyre_damping) if contact else (0.0, 0.0)
    a = np.array(
        [
            [0.0, 1.0, 0.0, 0.0, 0.0],
            [-ks / ms, -cs / ms, ks / ms, cs / ms, 0.0],
            [0.0, 0.0, 0.0, 1.0, 0.0],
            [ks / mu, cs / mu, -(ks + kt) / mu, -(cs + ct) / mu, kt / mu],
            [0.0, 0.0, 0.0, 0.0, 0.0],
        ]
    )
    b = np.array(
        [
            [0.0, 0.0, 0.0],
            [0.0, 1.0 / ms, 0.0],
            [0.0, 0.0, 0.0],
            [ct / mu, -1.0 / mu, 0.0 if contact else -p.static_load / mu],
            [1.0, 0.0, 0.0],
        ]
    )
    return a, b


@dataclass(frozen=True)
class QcSample:
    """Quarter-car signals at one sample (floats, or arrays for a batch).

    zs, zu (m), vs, vu (m/s), acc_s, acc_u (m/s^2), tyre_force Ft (N, >= 0),
    v_rel = vs - vu (m/s), deflection = zs - zu (m), force F on the sprung mass (N).
    """

    zs: Any
    vs: Any
    zu: Any
    vu: Any
    acc_s: Any
    acc_u: Any
    tyre_force: Any
    v_rel: Any
    deflection: Any
    force: Any


class QuarterCar:
    """The quarter car stepped at ``dt`` s (default the loop step ``DT`` = 1/4000 s).

    Schedule: the state at step k gives ``theta_ref`` (no feedthrough); ``step(zr, w, F)``
    takes the road of step k and the damper force of step k, returns the signals of step k
    and advances to step k+1.
    """

    def __init__(self, params: QuarterCarParams, dt: float = DT) -> None:
        self.params = params
        self.dt = dt
        out_c = np.zeros((0, 5))
        blocks = []
        for contact in (True, False):
            a, b = continuous_model(params, contact)
            ad, bd = zoh(a, b, dt)
            blocks.append(DiscreteLti(ad, bd, out_c, np.zeros((0, 3)), dt))
        self._contact, self._lifted = blocks
        #: [zs, vs, zu, vu, zr]: a list of floats, or an array of shape (5, batch) for a batch.
        self.x: Any = [0.0] * 5

    def reset(self, x0: list[Any] | None = None) -> None:
        """Back to the loaded equilibrium (or ``x0`` = [zs, vs, zu, vu, zr])."""
        if x0 is None:
            self.x = [0.0] * 5
        elif isinstance(x0[0], np.ndarray):
            self.x = np.array(x0, dtype=float)  # batch: shape (5, batch)
        else:
            self.x = list(x0)

    @property
    def deflection(self) -> Any:
        """zs - zu at the current step, m."""
        return self.x[0] - self.x[2]

    @property
    def theta_ref(self) -> Any:
        """Reference RRSA rotation (zs - zu) / tau_qc at the current step, rad."""
        return (self.x[0] - self.x[2]) / self.params.tau_qc

    @property
    def omega_ref(self) -> Any:
        """Reference RRSA speed (vs - vu) / tau_qc, rad/s."""
        return (self.x[1] - self.x[3]) / self.params.tau_qc

    def step(self, zr: Any, w: Any, force: Any) -> QcSample:
        """Signals of this step for road (zr, w) and damper force ``force``; then advance."""
        p = self.params
        zs, vs, zu, vu, _ = self.x
        fz0 = p.static_load
        spring = p.spring_stiffness * (zs - zu) + p.passive_damping * (vs - vu)
        ft_lin = fz0 + p.tyre_stiffness * (zr - zu) + p.tyre_damping * (w - vu)
        ft: Any
        if isinstance(ft_lin, np.ndarray):
            # A batch of configurations: state (5, batch), one matrix product per step.
            contact = ft_lin > 0.0
            xb = np.array(self.x)
            xb[4] = zr
            u_b = np.array([w * np.ones_like(ft_lin), force * np.ones_like(ft_lin), np.ones_like(ft_lin)])
            xc = self._contact.a @ xb + self._contact.b @ u_b
            if contact.all():
                ft = ft_lin
                self.x = xc
            else:
                ft = np.where(contact, ft_lin, 0.0)
                self.x = np.where(contact, xc, self._lifted.a @ xb + self._lifted.b @ u_b)
        else:
            x = [zs, vs, zu, vu, zr]
            u = [w, force, 1.0]
            if ft_lin > 0.0:
                ft = ft_lin
                self.x, _ = self._contact._step(x, u)
            else:
                ft = 0.0
                self.x, _ = self._lifted._step(x, u)
        acc_s = (-spring + force) / p.sprung_mass
        acc_u = (spring - force + ft - fz0) / p.unsprung_mass
        return QcSample(zs, vs, zu, vu, acc_s, acc_u, ft, vs - vu, zs - zu, force)
