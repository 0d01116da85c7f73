"""The hydraulic bench: Kollmorgen motor, gerotor pump, oil, piston + RRSA body, sensors.

Units: A, rad, rad/s, Pa, m, m/s, N. State ``[w, p, x, v]``: motor speed (rad/s), oil
pressure (Pa), piston position (m) and speed (m/s), all from rest. Input: the Kollmorgen
current (A), held over the step. Continuous equations::

    Jm w' = Kt i - cg w - Dg p                      (motor + pump)
    p'    = (beta / V) (Dg w - Ap v)                (oil compliance)
    (mp + meq) v' = Ap p - (cp + ceq) v - F_rrsa    (piston and RRSA body, one mass)
    F_rrsa = c (tau_qc / tau_bench)^2 v             (MPPM damping law, c at the suspension)
    F_lc = meq v' + ceq v + F_rrsa                  (load cell between piston and lever)
    theta_out = x / tau_bench

Reading of the study's garbled units (docs/modelling.md, the one place this is decided):
``Jm = 4e-4 kg m^2`` (the table's "40 kg m^2"), ``Ap = 9.2e-4 m^2`` (the table's "0.92 m^2"),
oil ``beta = 1.4 GPa`` in ``V = 1e-4 m^3``, and the PID error in degrees (see
rrsa_compensator.pid). With these the bench alone is stable with a -3 dB bandwidth near
7 Hz, and the uncompensated HIL loop is unstable at mu = 40 kg, stable at 320 kg. All of
them are parameters of ``bench_plant``.

The plant is integrated exactly (zero-order-hold discretisation of the linear model at the
loop rate: the current really is held over the step by the 4 kHz controller). For the
continuous-vs-discrete study, ``integration='tustin'`` (trapezoidal, a typical discrete plant
model) and ``'euler'`` (forward Euler: unstable at 4 kHz, the ~128 Hz oil mode grows by
1.2 % per step) are available.

Sensor bandwidth: the encoder (theta_out) and the load cell each have an optional low-pass
Butterworth filter of ``*_filter_order`` (0 = none, the default: the reading is the model
value) at ``*_cutoff`` Hz, discretised at the loop rate by the bilinear transform with the
cut-off pre-warped (``scipy.signal.butter(..., fs=)``) and realised as second-order sections.
The filter acts on the reading with its noise; omega_out, rrsa_force and rrsa_current are not
filtered. The interlocks see the filtered readings, as the lab's would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rrsa_msgs_py.lti import DiscreteLti, sos_lti, zoh
from rrsa_msgs_py.params import ParamSet, param
from rrsa_msgs_py.timebase import DT

from .errors import BenchSimParameterError

#: Output rows of the linear model.
OUTPUTS = ('theta_out', 'omega_out', 'load_cell', 'rrsa_force', 'rrsa_current')


@dataclass(frozen=True)
class BenchParams(ParamSet):
    """Bench plant parameters (docs/modelling.md). ``damping`` may change while running."""

    error = BenchSimParameterError
    prefix = 'bench_plant'

    damping: float = param(1000.0, 'RRSA damping imposed by the MPPM, at the suspension', 'Ns/m', lo=0.0, hi=20000.0)
    kollmorgen_kt: float = param(0.92, 'Kollmorgen torque constant Kt', 'Nm/A', lo=0.0, lo_open=True, hi=100.0, read_only=True)
    motor_viscous: float = param(0.01, 'motor viscous loss cg', 'Nms/rad', lo=0.0, hi=10.0, read_only=True)
    motor_inertia: float = param(
        4e-4, 'motor + pump inertia Jm (study table: "40")', 'kg m^2', lo=0.0, lo_open=True, hi=100.0, read_only=True
    )
    pump_displacement: float = param(
        3.3617e-7, 'gerotor pump displacement Dg', 'm^3/rad', lo=0.0, lo_open=True, hi=1e-3, read_only=True
    )
    piston_area: float = param(
        9.2e-4, 'piston area Ap (study table: "0.92")', 'm^2', lo=0.0, lo_open=True, hi=1.0, read_only=True
    )
    bulk_modulus: float = param(1.4e9, 'oil bulk modulus beta', 'Pa', lo=1e6, hi=1e11, read_only=True)
    oil_volume: float = param(1e-4, 'compressed oil volume V', 'm^3', lo=1e-7, hi=1.0, read_only=True)
    piston_mass: float = param(12.76, 'piston mass mp', 'kg', lo=0.0, lo_open=True, hi=1000.0, read_only=True)
    piston_viscous: float = param(1000.0, 'piston viscous coefficient cp', 'Ns/m', lo=0.0, hi=1e6, read_only=True)
    rrsa_mass: float = param(5.58, 'RRSA equivalent mass meq', 'kg', lo=0.0, hi=1000.0, read_only=True)
    rrsa_viscous: float = param(250.0, 'RRSA viscous coefficient ceq', 'Ns/m', lo=0.0, hi=1e6, read_only=True)
    tau_bench: float = param(0.125, 'bench lever ratio', 'm/rad', lo=1e-4, hi=10.0, read_only=True)
    # Copies of facts whose home is another node's (a run takes them from there, rrsa_hil.config.run.SHARED);
    # the ranges are the homes'.
    tau_qc: float = param(
        0.115,
        'quarter-car linkage ratio (damping law); a run takes it from quarter_car.tau_qc',
        'm/rad',
        lo=1e-4,
        lo_open=True,
        hi=10.0,
        read_only=True,
    )
    rrsa_kt: float = param(
        0.0493,
        'RRSA torque constant kT; a run takes it from power_monitor.kt',
        'Nm/A',
        lo=0.0,
        lo_open=True,
        hi=10.0,
        read_only=True,
    )
    gearbox_ratio: float = param(
        87.35,
        'RRSA gearbox ratio tau_gb; a run takes it from power_monitor.tau_gb',
        '',
        lo=0.0,
        lo_open=True,
        hi=1e4,
        read_only=True,
    )
    load_cell_full_scale: float = param(5000.0, 'load-cell full scale', 'N', lo=1.0, hi=1e6, read_only=True)
    load_cell_noise: float = param(0.0, 'load-cell noise, uniform +-', 'N', lo=0.0, hi=1e4)
    position_noise: float = param(0.0, 'piston-position sensor noise, uniform +-', 'm', lo=0.0, hi=0.1)
    noise_seed: int = param(1, 'seed of the sensor noise', lo=0, read_only=True)
    interlocks: bool = param(True, 'bench interlocks armed (saturation, load cell, tracking, non-finite input)')
    saturation_trip_time: float = param(
        0.05, 'trip when the Kollmorgen current stays saturated this long', 's', lo=0.0, lo_open=True, hi=10.0
    )
    tracking_limit: float = param(
        0.35, 'trip when |theta_ref - theta_out| exceeds this (0.35 rad = 20 deg)', 'rad', lo=0.0, lo_open=True, hi=100.0
    )
    warn_fraction: float = param(
        0.8, 'warn at this fraction of the load-cell full scale and tracking limit', '', lo=0.0, lo_open=True, hi=1.0
    )
    encoder_filter_order: int = param(
        0, 'encoder (theta_out) Butterworth low-pass order, 0 = no filter', '', lo=0, hi=8, read_only=True
    )
    encoder_cutoff: float = param(
        1000.0, 'encoder low-pass cut-off (-3 dB)', 'Hz', lo=0.0, lo_open=True, hi=1900.0, read_only=True
    )
    load_cell_filter_order: int = param(0, 'load-cell Butterworth low-pass order, 0 = no filter', '', lo=0, hi=8, read_only=True)
    load_cell_cutoff: float = param(
        1000.0, 'load-cell low-pass cut-off (-3 dB)', 'Hz', lo=0.0, lo_open=True, hi=1900.0, read_only=True
    )
    integration: str = param(
        'exact',
        'plant integration at the loop rate: exact ZOH, trapezoidal (tustin) '
        'or forward Euler (unstable at 4 kHz: the oil mode needs exact integration)',
        choices=('exact', 'tustin', 'euler'),
        read_only=True,
    )

    @property
    def moving_mass(self) -> float:
        """mp + meq, kg."""
        return self.piston_mass + self.rrsa_mass

    @property
    def damping_gain(self) -> float:
        """F_rrsa / v_piston = c (tau_qc / tau_bench)^2, Ns/m."""
        return self.damping * (self.tau_qc / self.tau_bench) ** 2

    @property
    def current_gain(self) -> float:
        """i_rrsa / v_piston = c tau_qc^2 / (kT tau_bench tau_gb), A s/m (the study's MPPM law)."""
        return self.damping * self.tau_qc**2 / (self.rrsa_kt * self.tau_bench * self.gearbox_ratio)


def linear_model(p: BenchParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Continuous (A, B, C, D): input current (A), outputs :data:`OUTPUTS`."""
    jm, kt, cg, dg = p.motor_inertia, p.kollmorgen_kt, p.motor_viscous, p.pump_displacement
    ap, k_oil = p.piston_area, p.bulk_modulus / p.oil_volume
    m, c_body, c_r = p.moving_mass, p.piston_viscous + p.rrsa_viscous, p.damping_gain
    a = np.array(
        [
            [-cg / jm, -dg / jm, 0.0, 0.0],
            [k_oil * dg, 0.0, 0.0, -k_oil * ap],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, ap / m, 0.0, -(c_body + c_r) / m],
        ]
    )
    b = np.array([[kt / jm], [0.0], [0.0], [0.0]])
    acc = a[3]
    c = np.array(
        [
            [0.0, 0.0, 1.0 / p.tau_bench, 0.0],
            [0.0, 0.0, 0.0, 1.0 / p.tau_bench],
            p.rrsa_mass * acc + np.array([0.0, 0.0, 0.0, p.rrsa_viscous + c_r]),
            [0.0, 0.0, 0.0, c_r],
            [0.0, 0.0, 0.0, p.current_gain],
        ]
    )
    d = np.zeros((5, 1))
    return a, b, c, d


def discrete_model(p: BenchParams, dt: float) -> DiscreteLti:
    """The plant at the loop rate, by the chosen integration."""
    a, b, c, d = linear_model(p)
    if p.integration == 'exact':
        ad, bd = zoh(a, b, dt)
    elif p.integration == 'tustin':
        # Trapezoidal state update, outputs still from the state (no feedthrough).
        left = np.eye(4) - a * (dt / 2.0)
        ad = np.linalg.solve(left, np.eye(4) + a * (dt / 2.0))
        bd = np.linalg.solve(left, b * dt)
    else:
        ad, bd = np.eye(4) + a * dt, b * dt
    return DiscreteLti(ad, bd, c, d, dt)


#: Filtered sensor -> (order parameter, cut-off parameter) of :class:`BenchParams`.
SENSOR_FILTERS: dict[str, tuple[str, str]] = {
    'theta_out': ('encoder_filter_order', 'encoder_cutoff'),
    'load_cell': ('load_cell_filter_order', 'load_cell_cutoff'),
}


def sensor_filter(p: BenchParams, sensor: str, dt: float) -> DiscreteLti | None:
    """The discrete low-pass of ``sensor`` ('theta_out' or 'load_cell'), reading in, filtered reading
    out (unit DC gain), or None when its order is 0."""
    order_name, cutoff_name = SENSOR_FILTERS[sensor]
    order, cutoff = getattr(p, order_name), getattr(p, cutoff_name)
    if order == 0:
        return None
    if not cutoff < 0.5 / dt:
        msg = f'invalid parameter bench_plant.{cutoff_name}: must be below the Nyquist frequency {0.5 / dt:g} Hz, got {cutoff:g}'
        raise BenchSimParameterError(msg)
    # lazy: scipy.signal takes seconds to import and the bench_plant node needs it only with a sensor filter
    import scipy.signal as sig

    return sos_lti(sig.butter(order, cutoff, btype='low', fs=1.0 / dt, output='sos'), dt)


@dataclass(frozen=True)
class BenchSample:
    """Bench signals at one step. theta_out (rad, measured, with position noise),
    omega_out (rad/s), load_cell (N, measured, with noise), rrsa_force (N at the piston),
    rrsa_torque (Nm at the RRSA shaft), rrsa_current (A), piston (m), piston_speed (m/s)."""

    theta_out: float
    omega_out: float
    load_cell: float
    rrsa_force: float
    rrsa_torque: float
    rrsa_current: float
    piston: float
    piston_speed: float


class BenchPlant:
    """The bench stepped at ``dt``.

    Schedule: ``output()`` gives the sensor readings of the current step (from the state,
    no feedthrough; noise drawn once per step), ``advance(i)`` applies the Kollmorgen current
    of this step and moves to the next.
    """

    def __init__(self, params: BenchParams, dt: float = DT) -> None:
        self.dt = dt
        self.params = params
        self._lti = discrete_model(params, dt)
        self._filters = {name: sensor_filter(params, name, dt) for name in SENSOR_FILTERS}
        self._filters_on = any(f is not None for f in self._filters.values())
        #: Next states of the sensor filters, computed with this step's readings by output().
        self._filter_next: dict[str, list[Any]] = {}
        self._rng = np.random.default_rng(params.noise_seed)
        self.k = 0
        self._cache: tuple[int, BenchSample] | None = None

    def set_params(self, params: BenchParams) -> None:
        """Swap parameters (e.g. a new damping) from the next ``advance`` on; the state is kept."""
        x = self._lti.x
        old = self.params
        self.params = params
        self._lti = discrete_model(params, self.dt)
        self._lti.x = x
        if any(getattr(params, f) != getattr(old, f) for pair in SENSOR_FILTERS.values() for f in pair):
            self._filters = {name: sensor_filter(params, name, self.dt) for name in SENSOR_FILTERS}
            self._filters_on = any(f is not None for f in self._filters.values())
            self._filter_next = {}
        self._cache = None

    def reset(self) -> None:
        self._lti.reset()
        for f in self._filters.values():
            if f is not None:
                f.reset()
        self._rng = np.random.default_rng(self.params.noise_seed)
        self.k = 0
        self._cache = None

    @property
    def state(self) -> list[float]:
        return list(self._lti.x)

    def output(self) -> BenchSample:
        """Sensor readings of the current step."""
        if self._cache is not None and self._cache[0] == self.k:
            return self._cache[1]
        p = self.params
        _, y = self._lti.peek([0.0])
        theta, omega, f_lc, f_r, i_r = y
        if p.position_noise > 0.0:
            theta += self._rng.uniform(-p.position_noise, p.position_noise) / p.tau_bench
        if p.load_cell_noise > 0.0:
            f_lc += self._rng.uniform(-p.load_cell_noise, p.load_cell_noise)
        flt = self._filters
        if flt['theta_out'] is not None:
            self._filter_next['theta_out'], (theta,) = flt['theta_out'].peek([theta])
        if flt['load_cell'] is not None:
            self._filter_next['load_cell'], (f_lc,) = flt['load_cell'].peek([f_lc])
        x = self._lti.x
        s = BenchSample(theta, omega, f_lc, f_r, f_r * p.tau_bench, i_r, x[2], x[3])
        self._cache = (self.k, s)
        return s

    def bring_to_rest(self) -> None:
        """Safety stop: motor, oil and piston at rest where the piston is (the state keeps x)."""
        x = list(self._lti.x)
        self._lti.x = [0.0, 0.0, x[2], 0.0]
        self._cache = None

    def advance(self, current: float) -> None:
        """Apply the Kollmorgen current of this step and move to the next step."""
        if self._filters_on:
            if self._cache is None or self._cache[0] != self.k:
                self.output()  # the sensor filters take this step's readings
            for name, xn in self._filter_next.items():
                blk = self._filters[name]
                if blk is not None:
                    blk.x = xn
            self._filter_next = {}
        self._lti.step([current])
        self.k += 1


def frequency_response(p: BenchParams, f_hz: np.ndarray, output: str = 'theta_out') -> np.ndarray:
    """Continuous plant response output / current at f_hz (complex), e.g. rad/A."""
    # lazy: scipy.signal takes seconds to import and the bench_plant node, which imports this module, never needs it
    import scipy.signal as sig

    a, b, c, d = linear_model(p)
    row = OUTPUTS.index(output)
    _, h = sig.freqresp(sig.StateSpace(a, b, c[row : row + 1], d[row : row + 1]), 2 * math.pi * np.asarray(f_hz))
    return np.asarray(h)
