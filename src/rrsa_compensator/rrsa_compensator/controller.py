"""The Kollmorgen controller: discrete PID with the bench compensator in front of it.

Units: rotations in rad at the interface; the PID works on the error in degrees (the lab's
reading, see rrsa_bench_sim.bench) and commands the Kollmorgen current in A.

PID (parallel form ``P + I/s + D N s/(s + N)``), discretised with backward Euler for the
integral and for the derivative filter::

    ui[k] = ui[k-1] + I Ts e[k]
    ud[k] = (ud[k-1] + D N (e[k] - e[k-1])) / (1 + N Ts)
    u[k]  = P e[k] + ui[k] + ud[k],   i[k] = clip(u[k], -i_max, i_max)

Anti-windup by clamping: while the output is saturated and the error drives it further
into saturation, the integral keeps its previous value.

Compensators (docs/modelling.md), designed in continuous time from the nominal bench model at
``design_damping`` and discretised with Tustin at the loop rate:

- ``inverse``: ``theta_cmd = T(s)^-1 (1/(tau s + 1))^4 theta_ref``, T the closed-loop
  bench (PID + plant), ``tau = 1/(2 pi f_cut)``; the PID tracks theta_cmd.
- ``model_following``: ``theta_des = G_des(s) theta_ref`` with G_des the 4th-order Bessel
  at ``bessel_frequency`` (phase-normalised as MATLAB's ``besself``, scipy ``norm='phase'``),
  feed-forward ``i_ff = G_des(s)/G_p(s) theta_ref`` (G_p: current -> theta_out of the
  plant), and the PID on ``theta_des - theta_out``; ``i = clip(i_ff + u_pid)``.
- ``none``: the PID tracks theta_ref directly.
- ``scheduled``: the ``base_design`` (inverse or model following) redesigned for the bench's
  damping each time it changes (:meth:`KollmorgenController.observe_damping`; the graph's
  compensator takes it from /bench/damping, value and the step it acts from). The switch is
  bumpless: the new design's filters take the state they would have if they had run all along,
  by replaying the last ``schedule_replay`` s of theta_ref from their steady state at its first
  sample (0: the new filters start from rest, for comparison).
- ``adaptive``: the ``base_design`` at ``design_damping``, fed through an adaptive time series
  (:mod:`.ats`): u = a0 theta_ref + a1 theta_ref' + a2 theta_ref'', the coefficients identified
  online from u and theta_out so that theta_out follows theta_ref; needs no damping message.
  The fixed design removes the bench's modelled dynamics (a 5 Hz closed-loop pair and a 127 Hz
  resonance, beyond what three coefficients can invert); ATS removes what is left: the
  damping mismatch and the design's own closure lag (2.5 ms for the inverse at 250 Hz).

``design_model``: the bench calibration the designs are made on: empty for the study's nominal bench,
else a parameter file (the ``bench_plant`` section of ``rrsa identify``'s bench_params.yaml, the
format ``--params`` takes).

Transport delay (``delay_steps`` = k, read-only, default 0): a bench on another host. The
controller then works on the theta_out it received k steps ago and its current reaches the
bench k steps after it was computed (delay lines of k samples, at rest before the run: 0 rad,
0 A), a round trip of 2k steps. theta_ref (computed with the compensator) and the load cell
(read by the quarter car) are not delayed. With k = 0 no delay line exists and every number is
the undelayed loop's.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rrsa_bench_sim.bench import OUTPUTS, BenchParams, linear_model
from rrsa_msgs_py.lti import DiscreteLti, series, sos_lti
from rrsa_msgs_py.params import ParamSet, param
from rrsa_msgs_py.textfiles import InputFileError, load_yaml
from rrsa_msgs_py.timebase import DT

from .ats import AtsCoefficients, AtsCompensator, AtsSettings, command_lti, fit_inverse
from .errors import CompensatorError, CompensatorParameterError

DEG = 180.0 / math.pi
#: compensator.kind values: fixed designs, then those that follow the bench.
KINDS = ('none', 'inverse', 'model_following', 'scheduled', 'adaptive')


@dataclass(frozen=True)
class ControllerParams(ParamSet):
    """Parameters of the ``compensator`` node: Kollmorgen PID and compensator."""

    error = CompensatorParameterError
    prefix = 'compensator'

    kp: float = param(3.0, 'PID proportional gain P', 'A/deg', lo=0.0, hi=1000.0)
    ki: float = param(0.1, 'PID integral gain I', 'A/(deg s)', lo=0.0, hi=1000.0)
    kd: float = param(0.03, 'PID derivative gain D', 'A s/deg', lo=0.0, hi=100.0)
    derivative_filter: float = param(600.0, 'derivative filter N', '1/s', lo=1.0, hi=1e5)
    current_limit: float = param(90.0, 'Kollmorgen current saturation (lab UI: 70 A)', 'A', lo=0.1, hi=1000.0)
    error_unit: str = param('deg', 'unit of the PID error', choices=('deg', 'rad'), read_only=True)
    kind: str = param('inverse', 'compensator kind', choices=KINDS)
    f_cut: float = param(250.0, 'inverse compensator closure-pole frequency', 'Hz', lo=1.0, hi=1900.0)
    design_damping: float = param(0.0, 'bench damping the compensator is designed for', 'Ns/m', lo=0.0, hi=20000.0)
    bessel_frequency: float = param(500.0, 'model-following Bessel frequency', 'Hz', lo=1.0, hi=1900.0)
    base_design: str = param(
        'inverse',
        'design the scheduled compensator recomputes for the bench damping, and the adaptive one corrects',
        choices=('inverse', 'model_following'),
    )
    schedule_replay: float = param(
        1.0, 'theta_ref history replayed into a new scheduled design (0: start at rest)', 's', lo=0.0, hi=60.0
    )
    design_model: str = param(
        '', 'bench calibration the designs use: empty = the nominal bench, else a parameter file (bench_plant section)'
    )
    ats_window: float = param(1.0, 'adaptive: least-squares window', 's', lo=0.005, hi=10.0)
    ats_update: float = param(0.01, 'adaptive: time between coefficient updates', 's', lo=0.00025, hi=1.0)
    ats_filter: float = param(50.0, 'adaptive: low-pass of the differences (command and fit)', 'Hz', lo=1.0, hi=1900.0)
    ats_band: float = param(20.0, 'adaptive: band of the initial fit to the design model inverse', 'Hz', lo=0.5, hi=500.0)
    ats_min_ratio: float = param(0.2, 'adaptive: lower bound of each coefficient, times its initial value', lo=0.0, hi=1.0)
    ats_max_ratio: float = param(10.0, 'adaptive: upper bound of each coefficient, times its initial value', lo=1.0, hi=100.0)
    ats_rate: float = param(5.0, 'adaptive: fastest coefficient change, initial values per second', '1/s', lo=0.0, hi=1e4)
    ats_min_motion: float = param(
        1e-4, 'adaptive: least theta_out standard deviation in the window to update', 'rad', lo=0.0, hi=1.0
    )
    ats_ridge: float = param(1e-3, 'adaptive: ridge weight pulling each fit toward the current coefficients', lo=0.0, hi=1e3)
    delay_steps: int = param(
        0,
        'transport delay between compensator and bench, each direction (current out, theta_out in)',
        'steps',
        lo=0,
        hi=4000,
        read_only=True,
    )

    @property
    def error_gain(self) -> float:
        """PID error per rad of rotation error."""
        return DEG if self.error_unit == 'deg' else 1.0

    @property
    def ats(self) -> AtsSettings:
        return AtsSettings(
            self.ats_window,
            self.ats_update,
            self.ats_filter,
            self.ats_min_ratio,
            self.ats_max_ratio,
            self.ats_rate,
            self.ats_min_motion,
            self.ats_ridge,
        )

    def _check(self) -> None:
        if self.design_model:
            try:
                design_bench(self.design_model)
            except CompensatorError as exc:
                raise self.fail('design_model', str(exc)) from None


def design_bench(path: str) -> BenchParams:
    """The bench model designs are made on: the study's nominal bench for ``''``, else the ``bench_plant``
    section of the parameter file ``path`` (``bench_plant: {ros__parameters: {...}}`` or
    ``bench_plant: {...}``; other sections are ignored)."""
    if not path:
        return BenchParams()
    p = Path(path).absolute()
    if str(p) in _LOADED:
        return _LOADED[str(p)]
    if not p.is_file():
        msg = f'design model file {path} not found'
        raise CompensatorError(msg)
    bench = _bench_from_file(str(p))
    _LOADED[str(p)] = bench
    return bench


#: Design models read so far, by absolute path: a file is read once per process, so that a
#: redesign mid-run (every scheduled switch re-validates the parameters) never touches the disk.
_LOADED: dict[str, BenchParams] = {}


def _bench_from_file(path: str) -> BenchParams:
    try:
        data = load_yaml(path, 'design model file')
    except InputFileError as exc:
        raise CompensatorError(str(exc)) from None
    body = data.get('bench_plant') if isinstance(data, dict) else None
    if isinstance(body, dict) and 'ros__parameters' in body:
        body = body['ros__parameters']
    if not isinstance(body, dict):
        msg = f'design model file {path}: no bench_plant section mapping parameters to values'
        raise CompensatorError(msg)
    try:
        return BenchParams().replace(**{str(k): v for k, v in body.items()})
    except ValueError as exc:
        msg = f'design model file {path}: {exc}'
        raise CompensatorError(msg) from None


def pid_lti(p: ControllerParams, dt: float) -> DiscreteLti:
    """The discrete PID as a state space from error (PID units) to current; x = [ui, ud, e_prev]."""
    a1 = 1.0 / (1.0 + p.derivative_filter * dt)
    g = p.kd * p.derivative_filter * a1
    a = [[1.0, 0.0, 0.0], [0.0, a1, -g], [0.0, 0.0, 0.0]]
    b = [[p.ki * dt], [g], [1.0]]
    c = [[1.0, a1, -g]]
    d = [[p.kp + p.ki * dt + g]]
    return DiscreteLti(a, b, c, d, dt)


def pid_tf(p: ControllerParams) -> tuple[np.ndarray, np.ndarray]:
    """Continuous PID (num, den) in s, from rad of error to A (error unit gain included)."""
    n = p.derivative_filter
    num = np.array([p.kp + p.kd * n, p.kp * n + p.ki, p.ki * n]) * p.error_gain
    den = np.array([1.0, n, 0.0])
    return num, den


def plant_zpk(bench: BenchParams) -> tuple[np.ndarray, np.ndarray, float]:
    """Zeros, poles, gain of the plant current -> theta_out (rad/A)."""
    # Not at module level: the CLI and a starting node import this module without designing a filter;
    # lazy: scipy.signal takes 1-2 s to import
    import scipy.signal as sig

    a, b, c, d = linear_model(bench)
    row = OUTPUTS.index('theta_out')
    c1 = c[row : row + 1]
    n = a.shape[0]
    # The plant is a chain (current -> speed -> pressure -> piston speed -> position): relative
    # degree n and no zeros; its gain is the Markov parameter C A^(n-1) B. ss2zpk on these badly
    # scaled matrices invents zeros near 1e8 rad/s, hence the structural route.
    markov = [float((c1 @ np.linalg.matrix_power(a, j) @ b)[0, 0]) for j in range(n)]
    if any(abs(m) > 0.0 for m in markov[:-1]) or d[row, 0] != 0.0:
        z, pl, k = sig.ss2zpk(a, b, c1, d[row : row + 1])
        return np.asarray(z), np.asarray(pl), float(k)
    return np.zeros(0), np.linalg.eigvals(a), markov[-1]


def closed_loop_bench_zpk(p: ControllerParams, bench: BenchParams) -> tuple[np.ndarray, np.ndarray, float]:
    """T(s) = theta_out / theta_cmd of PID + plant, continuous (zeros, poles, gain)."""
    zp, pp, kp = plant_zpk(bench)
    num_c, den_c = pid_tf(p)
    num_l = kp * np.polymul(num_c, np.poly(zp))
    den_l = np.polymul(den_c, np.poly(pp))
    den_t = np.polyadd(den_l, num_l)
    return (
        np.roots(num_l),
        np.roots(den_t),
        float(num_l[0] / den_t[0]) if len(den_t) == len(num_l) else float(np.trim_zeros(num_l, 'f')[0] / den_t[0]),
    )


def _tustin(z: np.ndarray, pl: np.ndarray, k: float, dt: float) -> DiscreteLti:
    """Tustin discretisation realised as a cascade of second-order sections.

    Why not ``zpk2ss``: its companion form puts the compensator's slow pole (the PID zero
    near -0.03 rad/s, z = 1 - 8e-6) next to poles at 250 Hz in one polynomial; the states grow
    to ~1e7 per rad and the DC gain is off by 6e-4. Biquads keep each state near unit scale.
    """
    # Not at module level: the CLI and a starting node import this module without designing a filter;
    # lazy: scipy.signal takes 1-2 s to import
    import scipy.signal as sig

    zd, pd, kd = sig.bilinear_zpk(z, pl, k, 1.0 / dt)
    return sos_lti(sig.zpk2sos(zd, pd, kd), dt)


@dataclass(frozen=True)
class Design:
    """A compensator design: discrete blocks from theta_ref (rad).

    ``reference`` gives the PID's target (theta_cmd or theta_des); ``feedforward`` the
    feed-forward current (A), or None. ``continuous`` holds the continuous designs as
    (zeros, poles, gain) by name, for Bode plots. ``base`` (adaptive only): the fixed design behind
    the ATS, whose blocks the controller steps (``reference``/``feedforward`` hold the ATS at its
    initial coefficients in front of them, for the linear analyses).
    """

    kind: str
    reference: DiscreteLti | None
    feedforward: DiscreteLti | None
    continuous: dict[str, tuple[np.ndarray, np.ndarray, float]]
    base: Design | None = None


def design(p: ControllerParams, bench: BenchParams, dt: float, damping: float | None = None) -> Design:
    """Design the compensator of ``p.kind`` for ``bench`` at ``p.design_damping``.

    ``scheduled``: the ``base_design`` at ``damping`` (the bench's, when known). ``adaptive``:
    the ATS block with its initial coefficients in series with the ``base_design`` at
    ``design_damping``, for the linear analyses (the controller steps :class:`AtsCompensator`
    and the base blocks instead).
    """
    # Not at module level: the CLI and a starting node import this module without designing a filter;
    # lazy: scipy.signal takes 1-2 s to import
    import scipy.signal as sig

    at = p.design_damping if damping is None else damping
    if p.kind == 'scheduled':
        d = design(p.replace(kind=p.base_design, design_damping=at), bench, dt)
        return Design('scheduled', d.reference, d.feedforward, d.continuous)
    if p.kind == 'adaptive':
        base = design(p.replace(kind=p.base_design), bench, dt)
        front = command_lti(ats_initial(p, bench, at), p.ats_filter, dt)
        ref = series(front, base.reference) if base.reference is not None else None
        ff = series(front, base.feedforward) if base.feedforward is not None else None
        return Design('adaptive', ref, ff, base.continuous, base)
    model = bench.replace(damping=p.design_damping)
    if p.kind == 'none':
        return Design('none', None, None, {})
    if p.kind == 'inverse':
        zt, pt, kt = closed_loop_bench_zpk(p, model)
        if np.any(zt.real >= 0.0):
            msg = f'closed-loop bench is not minimum phase (zeros {zt}); inverse compensation impossible'
            raise CompensatorError(msg)
        wc = 2.0 * math.pi * p.f_cut
        zc, pc = pt, np.concatenate([zt, np.full(4, -wc)])
        # Gain so that C(s) -> 1/T(s) at low frequency and the closure is unity at DC.
        kc = wc**4 / kt
        return Design('inverse', _tustin(zc, pc, kc, dt), None, {'compensator': (zc, pc, kc), 'closed_loop_bench': (zt, pt, kt)})
    wb = 2.0 * math.pi * p.bessel_frequency
    zb, pb, kb = sig.bessel(4, wb, analog=True, norm='phase', output='zpk')
    zp, pp, kp = plant_zpk(model)
    zf, pf, kf = np.concatenate([zb, pp]), np.concatenate([pb, zp]), kb / kp
    return Design(
        'model_following',
        _tustin(zb, pb, kb, dt),
        _tustin(zf, pf, kf, dt),
        {'desired': (zb, pb, kb), 'feedforward': (zf, pf, kf)},
    )


def ats_initial(p: ControllerParams, bench: BenchParams, damping: float) -> AtsCoefficients:
    """Initial ATS coefficients: the inverse of theta_ref -> theta_out that the base design gives on
    its own model (inverse: the closure filter (1/(tau s + 1))^4; model following: the Bessel),
    fitted over ``(0, ats_band]`` Hz. ``damping`` is unused: on the model the design is made for,
    the loop is the designed one at any damping."""
    # Not at module level: the CLI and a starting node import this module without designing a filter;
    # lazy: scipy.signal takes 1-2 s to import
    import scipy.signal as sig

    del bench, damping
    if p.base_design == 'inverse':
        wc = 2.0 * math.pi * p.f_cut
        return fit_inverse(np.zeros(0), np.full(4, -wc), wc**4, p.ats_band)
    wb = 2.0 * math.pi * p.bessel_frequency
    zb, pb, kb = sig.bessel(4, wb, analog=True, norm='phase', output='zpk')
    return fit_inverse(np.asarray(zb), np.asarray(pb), float(kb), p.ats_band)


@dataclass(frozen=True)
class ControllerSample:
    """Controller signals at one step: current (A, saturated), current_request (A, before
    saturation), saturated (bool), target (rad, what the PID tracks), feedforward (A)."""

    current: float
    current_request: float
    saturated: bool
    target: float
    feedforward: float


class KollmorgenController:
    """PID + compensator stepped at ``dt``; ``step(theta_ref, theta_out)`` gives the current of this step."""

    def __init__(self, params: ControllerParams, bench: BenchParams | None = None, dt: float = DT) -> None:
        """``bench``: the model the compensator is designed from (default: ``params.design_model``,
        the nominal bench of docs/modelling.md unless it names a file, so perturbing the simulated bench tests
        the design's robustness)."""
        self.dt = dt
        self.bench = bench if bench is not None else design_bench(params.design_model)
        self.params = params
        self.pid = pid_lti(params, dt)
        #: The bench's damping as last observed (Ns/m), None before the first observation.
        self.damping: float | None = None
        #: Scheduled designs made (one per damping switched to); ATS updates are in :attr:`ats`.
        self.switches = 0
        self.design = design(params, self.bench, dt)
        #: The fixed blocks stepped (for adaptive: the base design's, behind the ATS).
        self._blocks = self._stepped_blocks()
        self.ats: AtsCompensator | None = None
        self._history: deque[float] = deque(maxlen=1)
        self._meas_line: deque[float] = deque()
        self._cmd_line: deque[tuple[float, float, bool]] = deque()
        self._init_kind()
        self._fill_delay_lines()

    def _stepped_blocks(self) -> tuple[DiscreteLti | None, DiscreteLti | None]:
        d = self.design.base if self.design.base is not None else self.design
        return d.reference, d.feedforward

    def _init_kind(self) -> None:
        p = self.params
        self.ats = None
        if p.kind == 'adaptive':
            self.ats = AtsCompensator(ats_initial(p, self.bench, p.design_damping), p.ats, self.dt)
        self._history = deque(maxlen=max(1, round(p.schedule_replay / self.dt)) if p.kind == 'scheduled' else 1)

    def _fill_delay_lines(self) -> None:
        """The k samples in flight, at rest (the run starts from rest on both sides)."""
        k = self.params.delay_steps
        self._meas_line = deque([0.0] * k)
        self._cmd_line = deque([(0.0, 0.0, False)] * k)

    def set_params(self, params: ControllerParams) -> None:
        """New gains or a new design from the next step; the PID state is kept, a new
        compensator starts from rest (a scheduled one at the damping last observed). A change of an
        ``ats_*`` parameter restarts the adaptive compensator from its initial coefficients (its
        window would mix two settings). ``delay_steps`` is read-only (the samples in flight would
        have no defined value)."""
        if params.delay_steps != self.params.delay_steps:
            msg = 'compensator.delay_steps is read-only: it cannot change while running'
            raise CompensatorParameterError(msg)
        x = self.pid.x
        self.pid = pid_lti(params, self.dt)
        self.pid.x = x
        redesign = ('kind', 'f_cut', 'design_damping', 'bessel_frequency', 'base_design', 'design_model', 'ats_band')
        changed = any(getattr(params, f) != getattr(self.params, f) for f in redesign)
        retune = params.kind == 'adaptive' and params.ats != self.params.ats
        resize = params.schedule_replay != self.params.schedule_replay
        if params.design_model != self.params.design_model:
            self.bench = design_bench(params.design_model)
        self.params = params
        if changed or retune:
            self.design = design(params, self.bench, self.dt, self.damping if params.kind == 'scheduled' else None)
            self._blocks = self._stepped_blocks()
            self._init_kind()
        elif resize and params.kind == 'scheduled':
            self._history = deque(self._history, maxlen=max(1, round(params.schedule_replay / self.dt)))

    def observe_damping(self, damping: float) -> None:
        """The bench's damping (Ns/m) from this step on. A scheduled compensator switches to the
        design for it, bumplessly (see the module docstring); the others only note it."""
        if damping == self.damping:
            return
        self.damping = damping
        if self.params.kind != 'scheduled':
            return
        new = design(self.params, self.bench, self.dt, damping)
        hist = list(self._history) if self.params.schedule_replay > 0.0 else []
        for blk in (new.reference, new.feedforward):
            if blk is None or not hist:
                continue
            eye = np.eye(blk.n_states)
            try:
                x0 = np.linalg.solve(eye - blk.a, blk.b[:, 0] * hist[0])
            except np.linalg.LinAlgError:
                x0 = np.zeros(blk.n_states)
            blk.reset([float(v) for v in x0])
            for u in hist:
                blk.step([u])
        self.design = new
        self._blocks = self._stepped_blocks()
        self.switches += 1

    def reset(self) -> None:
        self.pid.reset()
        for blk in self._blocks:
            if blk is not None:
                blk.reset()
        if self.ats is not None:
            self.ats.reset()
        self._history.clear()
        self._fill_delay_lines()

    def step(self, theta_ref: float, theta_out: float) -> ControllerSample:
        """The current of this step for theta_ref and the bench's theta_out of this step (rad).

        With ``delay_steps`` = k > 0, at step n the controller uses the theta_out of step n - k,
        and the sample's current, current_request and saturated are those it computed at step
        n - k (what reaches the bench now); target and feedforward are step n's.
        """
        p = self.params
        if p.delay_steps:
            self._meas_line.append(theta_out)
            theta_out = self._meas_line.popleft()
        ats = self.ats
        u_ref = theta_ref if ats is None else ats.command(theta_ref)
        ref, ff = self._blocks
        target = ref.step([u_ref])[0] if ref is not None else u_ref
        i_ff = ff.step([u_ref])[0] if ff is not None else 0.0
        self._history.append(theta_ref)
        e = (target - theta_out) * p.error_gain
        x_prev = self.pid.x
        u = self.pid.step([e])[0] + i_ff
        lim = p.current_limit
        sat = u > lim or u < -lim
        if sat:
            if (u > 0.0) == (e > 0.0):
                self.pid.x = [x_prev[0]] + self.pid.x[1:]
            i = lim if u > 0.0 else -lim
        else:
            i = u
        if ats is not None:
            ats.observe(u_ref, theta_out, sat)
        if p.delay_steps:
            self._cmd_line.append((i, u, sat))
            i, u, sat = self._cmd_line.popleft()
        return ControllerSample(i, u, sat, target, i_ff)


def frequency_response(z: np.ndarray, pl: np.ndarray, k: float, f_hz: Any) -> np.ndarray:
    """Continuous zpk response at f_hz (complex)."""
    # Not at module level: the CLI and a starting node import this module without designing a filter;
    # lazy: scipy.signal takes 1-2 s to import
    import scipy.signal as sig

    _, h = sig.freqs_zpk(z, pl, k, 2.0 * math.pi * np.asarray(f_hz))
    return np.asarray(h)
