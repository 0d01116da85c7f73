"""The RRSA electric machine seen from the suspension (docs/modelling.md).

The RRSA is a PMSM (torque constant kT, Nm/A) behind a planetary gearbox (ratio tau_gb,
machine turns per output turn) driven through the suspension linkage (tau_qc, m of
suspension deflection per rad of gearbox output). With ``v_rel = zs' - zu'`` (m/s) and F the
force of the RRSA on the sprung mass (N; passive damping: ``F = -c v_rel``):

- machine speed ``w = v_rel tau_gb / tau_qc`` (rad/s);
- machine torque ``T = F tau_qc / tau_gb`` (Nm), current ``i = F tau_qc / (tau_gb kT)`` (A,
  the study's formula; the torque-producing current, amplitude-invariant q-axis current);
- mechanical power ``P_mech = -F v_rel = -T w`` (W, positive = absorbed from the suspension,
  regenerable); electric power ``P_elec = -P_mech + P_loss`` (W, positive = drawn from the
  battery, so regeneration gives a negative P_elec).

Two models (parameter ``model``):

- ``ideal``: the force command is delivered exactly, no losses (the study's vehicle-mode
  reference table);
- ``loss_map`` (the refined model): the machine torque is limited by the maximum-torque /
  field-weakening curve ``|T| <= min(t_max, p_max / |w|)``; rotor inertia, Coulomb friction
  and viscous drag (all at the machine shaft) act on the suspension through the ratio
  ``tau_gb / tau_qc``; the losses come from a :class:`LossMap` over (T, w), built from the
  analytic loss model below or loaded from a measured CSV (``loss_map_file``).

Analytic loss model (W), the documented default map::

    P_loss(T, w) = 1.5 r_phase (T / kT)^2 + k_hyst |w| + k_eddy w^2 + p_fixed [w != 0]

copper loss of the three phases with the amplitude-invariant current T/kT, iron hysteresis
and eddy losses, and a converter / no-load loss while the machine moves. The default
coefficients are assumptions for a ~1.5 kW servo-class PMSM of this torque constant (about
200 W copper loss at t_max, 7.5 W hysteresis and 5.6 W eddy loss at the 750 rad/s base
speed, 3 W converter loss); replace them, or load a measured map, for a specific machine.
On the map, whose speed grid has a node at w = 0, the p_fixed step becomes a linear ramp
over the first speed cell.

Realistic mechanical values (:meth:`RrsaParams.refined`): inertia 1.14e-5 kg m^2 and viscous
5.12e-4 Nms/rad at the shaft are the study's bench figures meq = 5.58 kg and ceq = 250 Ns/m
at the bench lever (tau_bench = 0.125 m/rad) referred to the shaft (x tau_bench^2 /
tau_gb^2); seen at the suspension they are 6.6 kg and 295 Ns/m. The Coulomb friction torque
0.01 Nm (7.6 N at the suspension) is an assumption.
"""

from __future__ import annotations

import bisect
import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from rrsa_msgs_py.params import ParamSet, param
from rrsa_msgs_py.textfiles import InputFileError, csv_rows

from .errors import BenchSimError, BenchSimParameterError

FloatArray = npt.NDArray[np.float64]

#: Column names of a loss-map CSV (long format, one grid point per row).
CSV_COLUMNS = ('torque_nm', 'speed_rad_s', 'loss_w')

#: Suggested realistic mechanical values of the refined model (see the module docstring).
REFINED_INERTIA = 1.14e-5  # kg m^2 at the machine shaft
REFINED_VISCOUS = 5.12e-4  # Nms/rad at the machine shaft
REFINED_FRICTION_TORQUE = 0.01  # Nm at the machine shaft


@dataclass(frozen=True)
class RrsaParams(ParamSet):
    """Parameters of the RRSA machine model (defaults: docs/modelling.md and the module notes)."""

    error = BenchSimParameterError
    prefix = 'power_monitor'

    kt: float = param(
        0.0493, "RRSA machine torque constant kT (also the bench plant's rrsa_kt)", 'Nm/A', lo=0.0, lo_open=True, hi=10.0
    )
    tau_gb: float = param(
        87.35,
        "RRSA gearbox ratio, machine turns per output turn (also the bench plant's gearbox_ratio)",
        '',
        lo=0.0,
        lo_open=True,
        hi=1e4,
    )
    tau_qc: float = param(
        0.115,
        'linkage ratio: suspension deflection per RRSA rotation; a run takes it from quarter_car.tau_qc',
        'm/rad',
        lo=1e-4,
        lo_open=True,
        hi=10.0,
    )
    model: str = param(
        'ideal',
        'machine model: ideal (force delivered, no losses) or loss_map (torque limit, inertia, friction, loss map)',
        '',
        choices=('ideal', 'loss_map'),
    )
    inertia: float = param(
        0.0, 'rotor + gearbox inertia at the machine shaft (loss_map model; realistic 1.14e-5)', 'kg m^2', lo=0.0, hi=1.0
    )
    friction_torque: float = param(
        0.0, 'Coulomb friction torque at the machine shaft (loss_map model; realistic 0.01)', 'Nm', lo=0.0, hi=100.0
    )
    viscous: float = param(
        0.0, 'viscous drag at the machine shaft (loss_map model; realistic 5.12e-4)', 'Nms/rad', lo=0.0, hi=10.0
    )
    t_max: float = param(2.0, 'maximum machine torque (below base speed)', 'Nm', lo=0.0, lo_open=True, hi=1000.0)
    p_max: float = param(
        1500.0, 'machine power limit: |T| <= p_max/|w| above base speed (field weakening)', 'W', lo=0.0, lo_open=True, hi=1e6
    )
    r_phase: float = param(0.08, 'phase resistance: copper loss 1.5 r_phase (T/kT)^2', 'ohm', lo=0.0, hi=100.0)
    k_hyst: float = param(0.01, 'iron hysteresis loss coefficient: k_hyst |w|', 'W/(rad/s)', lo=0.0, hi=100.0)
    k_eddy: float = param(1.0e-5, 'iron eddy-current loss coefficient: k_eddy w^2', 'W/(rad/s)^2', lo=0.0, hi=1.0)
    p_fixed: float = param(3.0, 'converter / no-load loss while the machine moves', 'W', lo=0.0, hi=1e4)
    map_speed_max: float = param(
        1000.0,
        'speed range +-w_max of the loss map built from the loss model (1000 rad/s = 1.32 m/s relative speed)',
        'rad/s',
        lo=0.0,
        lo_open=True,
        hi=1e5,
    )
    loss_map_file: str = param(
        '', 'measured loss map CSV (torque_nm,speed_rad_s,loss_w); empty: build the map from the loss model', ''
    )

    @classmethod
    def refined(cls, **changes: Any) -> RrsaParams:
        """The ``loss_map`` model with the realistic inertia, viscous drag and friction."""
        base = cls(model='loss_map', inertia=REFINED_INERTIA, viscous=REFINED_VISCOUS, friction_torque=REFINED_FRICTION_TORQUE)
        return base.replace(**changes)

    @property
    def base_speed(self) -> float:
        """Speed above which the power limit caps the torque, p_max / t_max, rad/s."""
        return self.p_max / self.t_max


def model_loss(params: RrsaParams, torque: npt.ArrayLike, speed: npt.ArrayLike) -> FloatArray:
    """Analytic loss power (W) at machine torque ``torque`` (Nm) and speed ``speed`` (rad/s).

    Broadcast shape of the inputs; see the module docstring for the formula.
    """
    t = np.asarray(torque, dtype=float)
    w = np.asarray(speed, dtype=float)
    current = t / params.kt
    loss = (
        1.5 * params.r_phase * current * current + params.k_hyst * np.abs(w) + params.k_eddy * w * w + params.p_fixed * (w != 0.0)
    )
    return np.asarray(loss, dtype=float)


def _scalar_or_array(x: FloatArray) -> FloatArray:
    """A numpy float64 scalar for a 0-d array, else the array (shape-preserving outputs).

    Typed as an array: a float64 scalar supports the same arithmetic and ``shape == ()``.
    """
    return x[()] if x.ndim == 0 else x


class LossMap:
    """Loss power (W) on a rectangular grid over machine torque T (Nm) and speed w (rad/s).

    ``torque`` (n_t,) and ``speed`` (n_w,) are strictly increasing signed axes, ``loss``
    (n_t, n_w) the loss at each node (finite, >= 0). Between nodes the loss is bilinear
    (:class:`scipy.interpolate.RegularGridInterpolator`); outside the grid the point is
    clipped to the nearest edge. ``t_max`` (Nm, default the largest abs(T) of the grid) and
    ``p_max`` (W, default unlimited) give the maximum-torque curve :meth:`max_torque`.
    """

    def __init__(
        self,
        torque: npt.ArrayLike,
        speed: npt.ArrayLike,
        loss: npt.ArrayLike,
        t_max: float | None = None,
        p_max: float = math.inf,
        source: str = 'loss map',
    ) -> None:
        t = np.array(torque, dtype=float)
        w = np.array(speed, dtype=float)
        p = np.array(loss, dtype=float)
        for name, axis in (('torque', t), ('speed', w)):
            if axis.ndim != 1 or axis.size < 2:
                msg = f'{source}: {name} axis needs at least 2 values, got shape {axis.shape}'
                raise BenchSimError(msg)
            if not np.all(np.isfinite(axis)):
                msg = f'{source}: {name} axis has non-finite values'
                raise BenchSimError(msg)
            if not np.all(np.diff(axis) > 0.0):
                msg = f'{source}: {name} axis must be strictly increasing'
                raise BenchSimError(msg)
        if p.shape != (t.size, w.size):
            msg = f'{source}: loss must have shape (n_torque, n_speed) = ({t.size}, {w.size}), got {p.shape}'
            raise BenchSimError(msg)
        if not np.all(np.isfinite(p)):
            msg = f'{source}: loss has non-finite values'
            raise BenchSimError(msg)
        if np.any(p < 0.0):
            msg = f'{source}: negative loss (minimum {float(np.min(p)):g} W)'
            raise BenchSimError(msg)
        t_lim = float(np.max(np.abs(t))) if t_max is None else float(t_max)
        if not (math.isfinite(t_lim) and t_lim > 0.0):
            msg = f'{source}: t_max must be finite and > 0 Nm, got {t_max!r}'
            raise BenchSimError(msg)
        if not (float(p_max) > 0.0):
            msg = f'{source}: p_max must be > 0 W, got {p_max!r}'
            raise BenchSimError(msg)
        for a in (t, w, p):
            a.setflags(write=False)
        self.torque: FloatArray = t
        self.speed: FloatArray = w
        self.values: FloatArray = p
        self.t_max = t_lim
        self.p_max = float(p_max)
        self.source = source
        self._interp: Any = None  # RegularGridInterpolator, built on the first array lookup (:meth:`loss`)
        self._t_list: list[float] = t.tolist()
        self._w_list: list[float] = w.tolist()
        self._v_list: list[list[float]] = p.tolist()

    @classmethod
    def from_model(cls, params: RrsaParams, n_t: int = 41, n_w: int = 41, w_max: float | None = None) -> LossMap:
        """Map of :func:`model_loss` on an n_t x n_w grid over [-t_max, t_max] x [-w_max, w_max].

        ``w_max`` (rad/s) defaults to ``params.map_speed_max``; odd n_t, n_w put nodes at
        T = 0 and w = 0.
        """
        if n_t < 2 or n_w < 2:
            msg = f'loss map grid needs at least 2 x 2 nodes, got {n_t} x {n_w}'
            raise BenchSimError(msg)
        w_lim = params.map_speed_max if w_max is None else float(w_max)
        if not (math.isfinite(w_lim) and w_lim > 0.0):
            msg = f'loss map w_max must be finite and > 0 rad/s, got {w_max!r}'
            raise BenchSimError(msg)
        t = np.linspace(-params.t_max, params.t_max, n_t)
        w = np.linspace(-w_lim, w_lim, n_w)
        loss = model_loss(params, t[:, None], w[None, :])
        return cls(t, w, loss, t_max=params.t_max, p_max=params.p_max, source='loss model')

    @classmethod
    def from_csv(cls, path: str | Path, t_max: float | None = None, p_max: float = math.inf) -> LossMap:
        """Load a measured map: CSV in long format with header ``torque_nm,speed_rad_s,loss_w``.

        The rows (any order, one per grid point; other columns ignored) must form a full
        rectangular grid: every torque with every speed exactly once, at least 2 x 2. Raises
        BenchSimError naming the file and the problem.
        """
        name = str(path)
        try:  # the one bounded reader of CSV input (size, lines, line length)
            rows = [row for _, row in csv_rows(path, 'loss map')]
        except InputFileError as exc:
            raise BenchSimError(str(exc)) from None
        rows = [r for r in rows if any(c.strip() for c in r)]
        if not rows:
            msg = f'loss map {name}: empty file (expected header {",".join(CSV_COLUMNS)})'
            raise BenchSimError(msg)
        header = [c.strip() for c in rows[0]]
        missing = [c for c in CSV_COLUMNS if c not in header]
        if missing:
            msg = (
                f'loss map {name}: missing column {", ".join(missing)} '
                f'(header must contain {",".join(CSV_COLUMNS)}, got {",".join(header)})'
            )
            raise BenchSimError(msg)
        cols = [header.index(c) for c in CSV_COLUMNS]
        points: dict[tuple[float, float], float] = {}
        for lineno, row in enumerate(rows[1:], start=2):
            vals: list[float] = []
            for col, idx in zip(CSV_COLUMNS, cols):
                if idx >= len(row):
                    msg = f'loss map {name}: line {lineno}: missing value for {col}'
                    raise BenchSimError(msg)
                text = row[idx].strip()
                try:
                    v = float(text)
                except ValueError:
                    msg = f'loss map {name}: line {lineno}: {col} is not a number: {text!r}'
                    raise BenchSimError(msg) from None
                if not math.isfinite(v):
                    msg = f'loss map {name}: line {lineno}: {col} is not finite: {text!r}'
                    raise BenchSimError(msg)
                vals.append(v)
            key = (vals[0], vals[1])
            if key in points:
                msg = f'loss map {name}: line {lineno}: duplicate point torque {key[0]:g} Nm, speed {key[1]:g} rad/s'
                raise BenchSimError(msg)
            points[key] = vals[2]
        t = np.array(sorted({k[0] for k in points}))
        w = np.array(sorted({k[1] for k in points}))
        if t.size < 2 or w.size < 2:
            msg = f'loss map {name}: needs at least 2 torques x 2 speeds, got {t.size} x {w.size}'
            raise BenchSimError(msg)
        if len(points) != t.size * w.size:
            msg = (
                f'loss map {name}: not a full rectangular grid: {len(points)} points for '
                f'{t.size} torques x {w.size} speeds ({t.size * w.size - len(points)} missing)'
            )
            raise BenchSimError(msg)
        loss = np.array([[points[(ti, wi)] for wi in w] for ti in t])
        return cls(t, w, loss, t_max=t_max, p_max=p_max, source=f'loss map {name}')

    def to_csv(self, path: str | Path) -> None:
        """Write the map as a long-format CSV readable by :meth:`from_csv` (exact round trip)."""
        try:
            with open(path, 'w', newline='', encoding='utf-8') as fh:
                writer = csv.writer(fh)
                writer.writerow(CSV_COLUMNS)
                for i, ti in enumerate(self.torque):
                    for j, wj in enumerate(self.speed):
                        writer.writerow((repr(float(ti)), repr(float(wj)), repr(float(self.values[i, j]))))
        except OSError as exc:
            msg = f'loss map {path}: cannot write: {exc}'
            raise BenchSimError(msg) from exc

    def loss(self, torque: npt.ArrayLike, speed: npt.ArrayLike) -> FloatArray:
        """Loss power (W) at torque (Nm) and speed (rad/s); broadcast shape of the inputs.

        Points outside the grid are clipped to its edges. A scalar input gives a numpy
        float64 scalar (computed by a fast path for per-sample use, same bilinear value).
        """
        t, w = np.broadcast_arrays(np.asarray(torque, dtype=float), np.asarray(speed, dtype=float))
        if t.ndim == 0:
            return np.float64(self._loss_scalar(float(t), float(w)))  # type: ignore[return-value]
        pts = np.empty(t.shape + (2,))
        pts[..., 0] = np.clip(t, self.torque[0], self.torque[-1])
        pts[..., 1] = np.clip(w, self.speed[0], self.speed[-1])
        if self._interp is None:
            # Not at module level: the power monitor's per-sample path (_loss_scalar) never needs it;
            # lazy: scipy.interpolate takes ~1 s to import (scipy.optimize, scipy.special)
            from scipy.interpolate import RegularGridInterpolator

            self._interp = RegularGridInterpolator((self.torque, self.speed), self.values, method='linear')
        out = np.asarray(self._interp(pts.reshape(-1, 2)), dtype=float).reshape(t.shape)
        return _scalar_or_array(out)

    def _loss_scalar(self, t: float, w: float) -> float:
        """Bilinear interpolation of one point (the same as the interpolator, ~30x faster)."""
        tt, ww, p = self._t_list, self._w_list, self._v_list
        t = min(max(t, tt[0]), tt[-1])
        w = min(max(w, ww[0]), ww[-1])
        i = min(max(bisect.bisect_right(tt, t) - 1, 0), len(tt) - 2)
        j = min(max(bisect.bisect_right(ww, w) - 1, 0), len(ww) - 2)
        ft = (t - tt[i]) / (tt[i + 1] - tt[i])
        fw = (w - ww[j]) / (ww[j + 1] - ww[j])
        lo = p[i][j] + fw * (p[i][j + 1] - p[i][j])
        hi = p[i + 1][j] + fw * (p[i + 1][j + 1] - p[i + 1][j])
        return lo + ft * (hi - lo)

    def max_torque(self, speed: npt.ArrayLike) -> FloatArray:
        """Maximum machine torque (Nm, >= 0) at speed (rad/s): ``min(t_max, p_max / |w|)``."""
        w = np.abs(np.asarray(speed, dtype=float))
        with np.errstate(divide='ignore'):
            limit = np.where(w > 0.0, self.p_max / np.where(w > 0.0, w, 1.0), math.inf)
        return _scalar_or_array(np.minimum(self.t_max, limit))


@dataclass(frozen=True)
class RrsaPower:
    """Power flows of the RRSA (arrays of the input shape, or numpy scalars).

    p_mech: -F v_rel, W, absorbed from the suspension (positive = regenerable); p_loss: machine
    and converter losses, W (0 for the ideal model); p_elec: -p_mech + p_loss, W, drawn from
    the battery (negative when regenerating); current: torque-producing current, A; torque:
    machine torque, Nm; speed: machine speed, rad/s.
    """

    p_mech: FloatArray
    p_loss: FloatArray
    p_elec: FloatArray
    current: FloatArray
    torque: FloatArray
    speed: FloatArray


class RrsaMachine:
    """The RRSA machine between the sprung and unsprung masses.

    All methods are pure and vectorised: arguments are floats or arrays of matching
    (broadcastable) shapes, results have the broadcast shape (a numpy float64 scalar for
    scalar arguments). Forces are the force of the RRSA on the sprung mass (N), speeds and
    accelerations relative, ``zs - zu`` derivatives (m/s, m/s^2).
    """

    def __init__(self, params: RrsaParams | None = None, loss_map: LossMap | None = None) -> None:
        """``loss_map`` overrides the map of the ``loss_map`` model (else: the CSV file named by
        ``params.loss_map_file``, or the analytic loss model)."""
        self.params = RrsaParams() if params is None else params
        p = self.params
        self.ideal = p.model == 'ideal'
        self.loss_map: LossMap | None = None
        if not self.ideal:
            if loss_map is not None:
                self.loss_map = loss_map
            elif p.loss_map_file:
                self.loss_map = LossMap.from_csv(p.loss_map_file, t_max=p.t_max, p_max=p.p_max)
            else:
                self.loss_map = LossMap.from_model(p)
        #: Force on the suspension per machine torque, tau_gb / tau_qc, N/Nm.
        self.ratio = p.tau_gb / p.tau_qc
        #: Rotor inertia seen at the suspension, J (tau_gb / tau_qc)^2, kg.
        self.reflected_mass = p.inertia * self.ratio**2
        #: Coulomb friction force at the suspension, N.
        self.friction_force = p.friction_torque * self.ratio
        #: Viscous drag at the suspension, Ns/m.
        self.viscous_damping = p.viscous * self.ratio**2

    def current_for_force(self, force: npt.ArrayLike) -> FloatArray:
        """Current (A) for a force F (N): ``F tau_qc / (tau_gb kT)`` (docs/modelling.md)."""
        p = self.params
        f = np.asarray(force, dtype=float)
        return _scalar_or_array(f * p.tau_qc / (p.tau_gb * p.kt))

    def machine_speed(self, v_rel: npt.ArrayLike) -> FloatArray:
        """Machine speed (rad/s) for a relative speed (m/s): ``v_rel tau_gb / tau_qc``."""
        v = np.asarray(v_rel, dtype=float)
        return _scalar_or_array(v * self.ratio)

    def machine_torque(self, force: npt.ArrayLike) -> FloatArray:
        """Machine torque (Nm) for a force on the sprung mass (N): ``F tau_qc / tau_gb``."""
        f = np.asarray(force, dtype=float)
        return _scalar_or_array(f / self.ratio)

    def max_force(self, v_rel: npt.ArrayLike) -> FloatArray:
        """Largest abs(force) (N) the machine torque can give at a relative speed (m/s).

        ``min(t_max, p_max / |w|) tau_gb / tau_qc`` for the loss_map model, inf for ideal.
        """
        v = np.asarray(v_rel, dtype=float)
        if self.loss_map is None:
            return _scalar_or_array(np.full(v.shape, math.inf))
        t_lim = np.asarray(self.loss_map.max_torque(v * self.ratio), dtype=float)
        return _scalar_or_array(t_lim * self.ratio)

    def saturated_force(self, force_cmd: npt.ArrayLike, v_rel: npt.ArrayLike) -> FloatArray:
        """Electromagnetic force on the sprung mass (N): the command clipped by the
        maximum-torque / field-weakening curve (unchanged for the ideal model)."""
        f = np.asarray(force_cmd, dtype=float)
        v = np.asarray(v_rel, dtype=float)
        if self.ideal:
            return _scalar_or_array(np.broadcast_arrays(f, v)[0].copy())
        lim = np.asarray(self.max_force(v), dtype=float)
        return _scalar_or_array(np.clip(f, -lim, lim))

    def delivered_force(self, force_cmd: npt.ArrayLike, v_rel: npt.ArrayLike, a_rel: npt.ArrayLike = 0.0) -> FloatArray:
        """Force on the sprung mass (N) for a command ``force_cmd`` (N, on the sprung mass).

        Ideal model: the command. Loss_map model: the saturated electromagnetic force minus
        the rotor inertia ``m_r a_rel``, the Coulomb friction ``F_c sign(v_rel)`` and the
        viscous drag ``c_v v_rel`` (all referred to the suspension, opposing the relative
        motion; no stiction: at v_rel = 0 the friction term is 0). ``a_rel`` in m/s^2.
        """
        if self.ideal:
            f, _, _ = np.broadcast_arrays(
                np.asarray(force_cmd, dtype=float), np.asarray(v_rel, dtype=float), np.asarray(a_rel, dtype=float)
            )
            return _scalar_or_array(f.copy())
        v = np.asarray(v_rel, dtype=float)
        a = np.asarray(a_rel, dtype=float)
        f_em = np.asarray(self.saturated_force(force_cmd, v), dtype=float)
        out = f_em - self.reflected_mass * a - self.friction_force * np.sign(v) - self.viscous_damping * v
        return _scalar_or_array(np.asarray(out, dtype=float))

    def power(self, force: npt.ArrayLike, v_rel: npt.ArrayLike) -> RrsaPower:
        """Power flows for the machine force ``force`` on the sprung mass (N) at ``v_rel`` (m/s).

        Pass the electromagnetic force (:meth:`saturated_force`; for the ideal model the
        command): the friction, drag and inertia of the refined model are mechanical and do
        not reach the battery. The power absorbed from the suspension by the whole RRSA is
        ``-delivered_force * v_rel``.
        """
        if self.loss_map is None and type(force) is float and type(v_rel) is float:
            # One step of a node (the power monitor, 4 kHz): the same IEEE operations in floats,
            # without the ~20 us of array construction per call.
            pm = -force * v_rel
            pp = self.params
            return RrsaPower(
                p_mech=np.float64(pm),
                p_loss=np.float64(0.0),
                p_elec=np.float64(-pm + 0.0),
                current=np.float64(force * pp.tau_qc / (pp.tau_gb * pp.kt)),
                torque=np.float64(force / self.ratio),
                speed=np.float64(v_rel * self.ratio),
            )
        f, v = np.broadcast_arrays(np.asarray(force, dtype=float), np.asarray(v_rel, dtype=float))
        p_mech = -f * v
        torque = f / self.ratio
        speed = v * self.ratio
        p_loss = np.zeros(f.shape) if self.loss_map is None else np.asarray(self.loss_map.loss(torque, speed), dtype=float)
        p_elec = -p_mech + p_loss
        current = np.asarray(self.current_for_force(f), dtype=float)
        return RrsaPower(
            p_mech=_scalar_or_array(p_mech),
            p_loss=_scalar_or_array(p_loss),
            p_elec=_scalar_or_array(p_elec),
            current=_scalar_or_array(current),
            torque=_scalar_or_array(torque),
            speed=_scalar_or_array(speed),
        )
