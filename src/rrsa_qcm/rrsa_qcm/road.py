"""Road profiles that drive the quarter car: ISO 8608 random roads, bumps, a sine, a file.

Pure numpy / standard library (no rclpy). Every profile is sampled at the loop rate ``fs``
(4 kHz on the bench) as a :class:`RoadSignal`: sample times ``t`` (s), road heights ``z`` (m)
and road velocities ``zdot`` (m/s), all of shape ``(n,)``. The road between two samples is a
straight line, so ``zdot[k]`` is the velocity held over ``[t[k], t[k+1])`` and
``z[k+1] == z[k] + zdot[k] / fs`` holds to rounding. Heights are measured from the road
under the wheel at ``t = 0`` (the quarter car starts at its loaded equilibrium): ``z[0] = 0``.

ISO 8608 (docs/modelling.md): the displacement PSD over the spatial frequency n (cycle/m) is
``Gd(n) = Gd(n0) * (n / n0)**-2`` with ``n0 = 0.1`` cycle/m. At a speed V (m/s) the time
frequency is ``f = n * V`` and the one-sided PSDs become

* displacement: ``Gz(f) = Gd(n0) * n0**2 * V / f**2``  (m^2/Hz),
* velocity:     ``Gv = (2*pi*f)**2 * Gz(f) = 4*pi**2 * Gd(n0) * n0**2 * V``  ((m/s)^2/Hz),

i.e. the road velocity is white. ISO-C at 35 km/h (4x Gd, V/2) therefore has twice the velocity
PSD of ISO-B at 70 km/h. The random road is synthesised as white velocity noise up to the
Nyquist frequency and integrated (a random walk in height): no low-frequency cut-off is applied,
so over long runs the road height drifts like the ISO spectrum says it should.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from rrsa_msgs_py.oneline import shown
from rrsa_msgs_py.params import ParamSet, param
from rrsa_msgs_py.textfiles import InputFileError, csv_rows
from rrsa_msgs_py.timebase import STEP_HZ
from rrsa_qcm.errors import QcmError, QcmParameterError

__all__ = [
    'ISO_CLASSES',
    'N0',
    'RoadParams',
    'RoadProfile',
    'RoadSignal',
    'generate_road',
    'iso_displacement_psd',
    'iso_velocity_psd',
    'check_road_file',
    'load_road_file',
]

FloatArray = npt.NDArray[np.float64]

#: Reference spatial frequency of ISO 8608, cycle/m.
N0: float = 0.1

#: ISO 8608 class -> geometric mean of the displacement PSD at N0, Gd(n0) in m^3.
ISO_CLASSES: dict[str, float] = {
    'A': 16e-6,
    'B': 64e-6,
    'C': 256e-6,
    'D': 1024e-6,
    'E': 4096e-6,
    'F': 16384e-6,
    'G': 65536e-6,
    'H': 262144e-6,
}

#: Names of the columns a road file must have (header line).
FILE_COLUMNS: tuple[str, str] = ('time_s', 'z_m')

#: Samples (data lines) a road file has at least: the road is the line through them.
MIN_FILE_ROWS = 2

#: Seconds a road file may end before the run's end (rounding of the file's time column).
TIME_TOL = 1e-9

#: Folder searched for a relative road file that is not found from the working directory.
DATA_DIR: Path = Path(__file__).resolve().parent / 'data'


@dataclass(frozen=True)
class RoadParams(ParamSet):
    """Parameters of the road profile node (``road_profile.*``).

    Only the fields of the selected ``kind`` matter; ``speed_kmh`` is used by 'iso' and 'bump'.
    """

    error: ClassVar[type[QcmParameterError]] = QcmParameterError
    prefix: ClassVar[str] = 'road_profile'

    kind: str = param('iso', 'road profile kind', choices=('iso', 'bump', 'sine', 'file'))
    iso_class: str = param('B', 'ISO 8608 class', choices=tuple('ABCDEFGH'))
    speed_kmh: float = param(70.0, 'vehicle speed', 'km/h', lo=0.0, lo_open=True, hi=300.0)
    seed: int = param(0, 'random seed of the ISO road', lo=0, hi=2**31 - 1)
    bump_height: float = param(0.03, 'height of each bump (negative: a pothole)', 'm', lo=-0.3, hi=0.3)
    bump_length: float = param(0.5, 'length of each (1-cos)/2 bump along the road', 'm', lo=0.05, hi=50.0)
    bump_count: int = param(3, 'number of bumps', lo=0, hi=1000)
    bump_spacing: float = param(20.0, 'distance between the starts of two bumps', 'm', lo=0.0, lo_open=True, hi=10000.0)
    bump_start: float = param(0.5, 'time before the first bump starts', 's', lo=0.0, hi=3600.0)
    sine_amplitude: float = param(0.01, 'amplitude of the sine road', 'm', lo=0.0, hi=0.3)
    sine_frequency: float = param(1.0, 'frequency of the sine road', 'Hz', lo=0.0, lo_open=True, hi=500.0)
    file: str = param('', 'CSV road file with header time_s,z_m (kind file)')
    clock_rate: float = param(
        100.0,
        'rate of /clock in sim time (every round(4000 / clock_rate) steps, from step 0)',
        'Hz',
        lo=0.0,
        lo_open=True,
        hi=4000.0,
    )

    def _check(self) -> None:
        if self.kind == 'file' and not self.file.strip():
            raise self.fail('file', "a CSV path is required when kind is 'file'")
        if self.kind == 'bump' and self.bump_count > 1 and self.bump_spacing < self.bump_length:
            raise self.fail(
                'bump_spacing',
                f'must be >= bump_length ({self.bump_length:g} m) so bumps do not overlap, got {self.bump_spacing:g} m',
            )


@dataclass(frozen=True)
class RoadSignal:
    """Road input sampled at fs. t, z, zdot: shape (n,), read-only float64 arrays.

    ``t`` in s (``t[k] = k / fs``), ``z`` in m (road height at ``t[k]``, ``z[0] = 0``),
    ``zdot`` in m/s (the road velocity held over ``[t[k], t[k+1])``, so that
    ``z[k+1] = z[k] + zdot[k] / fs``: a piecewise-linear road), ``fs`` in Hz.
    """

    t: FloatArray
    z: FloatArray
    zdot: FloatArray
    fs: float

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.shape[0])


def _speed_ms(speed_kmh: float) -> float:
    """Vehicle speed km/h -> m/s, checked positive and finite."""
    v = float(speed_kmh)
    if not (math.isfinite(v) and v > 0.0):
        msg = f'vehicle speed must be a finite number > 0 km/h, got {speed_kmh!r}'
        raise QcmError(msg)
    return v / 3.6


def _gd0(iso_class: str) -> float:
    """Gd(n0) of an ISO 8608 class, m^3."""
    try:
        return ISO_CLASSES[iso_class]
    except (KeyError, TypeError):
        msg = f'unknown ISO 8608 class {iso_class!r}: expected one of {", ".join(ISO_CLASSES)}'
        raise QcmError(msg) from None


def iso_velocity_psd(iso_class: str, speed_kmh: float) -> float:
    """One-sided PSD of the road vertical velocity, (m/s)^2/Hz: 4*pi^2*Gd(n0)*n0^2*V (white).

    ``iso_class`` 'A'..'H'; ``speed_kmh`` in km/h (V = speed_kmh / 3.6 m/s).
    """
    return 4.0 * math.pi**2 * _gd0(iso_class) * N0**2 * _speed_ms(speed_kmh)


def iso_displacement_psd(iso_class: str, speed_kmh: float, f: npt.ArrayLike) -> FloatArray:
    """One-sided PSD of the road height over the time frequency, m^2/Hz.

    ``Gz(f) = Gd(n0) * n0**2 * V / f**2`` with V in m/s; ``f`` in Hz, any shape (the result
    has the same shape); ``f = 0`` gives ``inf``.
    """
    fa = np.abs(np.asarray(f, dtype=np.float64))
    scale = _gd0(iso_class) * N0**2 * _speed_ms(speed_kmh)
    with np.errstate(divide='ignore'):
        out: FloatArray = scale / fa**2
    return out


def _check_sampling(n_steps: int, fs: float) -> tuple[int, float]:
    """Validate the number of samples and the rate (Hz)."""
    try:
        if isinstance(n_steps, bool):
            raise TypeError
        n = operator.index(n_steps)
    except TypeError:
        msg = f'n_steps must be an integer, got {type(n_steps).__name__} {n_steps!r}'
        raise QcmError(msg) from None
    if n < 1:
        msg = f'n_steps must be >= 1, got {n}'
        raise QcmError(msg)
    rate = float(fs)
    if not (math.isfinite(rate) and rate > 0.0):
        msg = f'sampling rate fs must be a finite number > 0 Hz, got {fs!r}'
        raise QcmError(msg)
    return n, rate


def _differences(z: FloatArray, fs: float) -> FloatArray:
    """Piecewise-linear velocity of the samples z (m) at fs (Hz): m/s, last one 0."""
    zdot = np.zeros_like(z)
    zdot[:-1] = np.diff(z) * fs
    return zdot


def _iso_road(params: RoadParams, n: int, fs: float) -> tuple[FloatArray, FloatArray]:
    """White road velocity (m/s) integrated into a height (m); shape (n,) each."""
    psd_v = iso_velocity_psd(params.iso_class, params.speed_kmh)
    sigma = math.sqrt(psd_v * fs / 2.0)
    rng = np.random.default_rng(params.seed)
    zdot: FloatArray = sigma * rng.standard_normal(n)
    z = np.zeros(n)
    # Sequential cumulative sum: z[k+1] = z[k] + zdot[k]/fs exactly in floating point.
    np.cumsum(zdot[:-1] / fs, out=z[1:])
    return z, zdot


def _bump_road(params: RoadParams, t: FloatArray) -> FloatArray:
    """Heights (m) of ``bump_count`` (1-cos)/2 bumps passed at ``speed_kmh``; shape of t."""
    v = _speed_ms(params.speed_kmh)
    x = v * t  # distance travelled, m
    z = np.zeros_like(t)
    length = params.bump_length
    x0 = v * params.bump_start
    for i in range(params.bump_count):
        start = x0 + i * params.bump_spacing
        lo, hi = np.searchsorted(x, [start, start + length])
        if lo >= x.shape[0]:
            break
        phase = (x[lo:hi] - start) / length
        z[lo:hi] += 0.5 * params.bump_height * (1.0 - np.cos(2.0 * np.pi * phase))
    return z


def _sine_road(params: RoadParams, t: FloatArray, fs: float) -> FloatArray:
    """Sine road heights (m); shape of t. The frequency must be below Nyquist."""
    if not params.sine_frequency < fs / 2.0:
        msg = f'sine_frequency {params.sine_frequency:g} Hz must be below the Nyquist frequency {fs / 2.0:g} Hz of fs = {fs:g} Hz'
        raise QcmError(msg)
    z: FloatArray = params.sine_amplitude * np.sin(2.0 * np.pi * params.sine_frequency * t)
    return z


def _resolve(path: str) -> Path:
    """Road file path: as given (from the working directory), else in the package data."""
    try:
        p = Path(path).expanduser()
        if p.is_file():
            return p
        alt = DATA_DIR / p
        if not p.is_absolute() and alt.is_file():
            return alt
    except (OSError, ValueError, RuntimeError) as exc:  # too long, a NUL, an unknown ~user
        msg = f'road file {shown(path)}: cannot be looked up ({shown(getattr(exc, "strerror", None) or str(exc))})'
        raise QcmError(msg) from None
    if not p.is_absolute():
        msg = f'road file {path!r}: not found (also looked in {DATA_DIR})'
    else:
        msg = f'road file {path!r}: not found'
    raise QcmError(msg)


def load_road_file(path: str, duration: float | None = None) -> tuple[FloatArray, FloatArray]:
    """Read a road CSV: header line naming ``time_s`` and ``z_m``, then one sample a line.

    Returns ``(time_s, z_m)``, shape (m,) each, s and m. Blank lines and lines starting with
    ``#`` are skipped; extra columns are ignored. Time must be strictly increasing, every value
    finite, and there must be at least :data:`MIN_FILE_ROWS` samples (one height is no road); with
    ``duration`` (s) the file must reach it (its last time >= ``duration``, to :data:`TIME_TOL`).
    The file is read through :func:`rrsa_msgs_py.textfiles.csv_rows` (bounded size, lines and line
    length). Raises :class:`QcmError` naming the file and the line on any problem, in one line.
    """
    p = _resolve(path)
    name = str(p)
    rows: list[tuple[int, list[str]]] = []
    try:
        for lineno, row in csv_rows(p, 'road file'):
            if row and any(c.strip() for c in row) and not row[0].lstrip().startswith('#'):
                rows.append((lineno, row))
    except InputFileError as exc:
        raise QcmError(str(exc)) from None
    if not rows:
        msg = f'road file {name!r}: empty, expected a header line {",".join(FILE_COLUMNS)}'
        raise QcmError(msg)
    header_line, header = rows[0]
    names = [c.strip().lower() for c in header]
    missing = [c for c in FILE_COLUMNS if c not in names]
    if missing:
        msg = (
            f'road file {name!r}: bad header at line {header_line} {shown(header)}: expected the '
            f'columns {",".join(FILE_COLUMNS)} (missing {", ".join(missing)})'
        )
        raise QcmError(msg)
    it, iz = names.index(FILE_COLUMNS[0]), names.index(FILE_COLUMNS[1])
    need = max(it, iz) + 1
    times: list[float] = []
    heights: list[float] = []
    last_line = header_line
    for lineno, row in rows[1:]:
        if len(row) < need:
            msg = f'road file {name!r}: line {lineno} has {len(row)} fields, expected {need}'
            raise QcmError(msg)
        try:
            ti, zi = float(row[it]), float(row[iz])
        except ValueError:
            msg = f'road file {name!r}: line {lineno} is not numeric: {shown(",".join(row))}'
            raise QcmError(msg) from None
        if not (math.isfinite(ti) and math.isfinite(zi)):
            msg = f'road file {name!r}: NaN or infinite value at line {lineno}'
            raise QcmError(msg)
        if times and not ti > times[-1]:
            msg = f'road file {name!r}: time not strictly increasing at line {lineno} ({ti:g} s after {times[-1]:g} s)'
            raise QcmError(msg)
        times.append(ti)
        heights.append(zi)
        last_line = lineno
    if not times:
        msg = f'road file {name!r}: no data lines after the header'
        raise QcmError(msg)
    if len(times) < MIN_FILE_ROWS:
        msg = (
            f'road file {name!r}: only one sample (line {last_line}): a road needs at least {MIN_FILE_ROWS} '
            f'(time_s, z_m) lines, one height is no road'
        )
        raise QcmError(msg)
    if duration is not None and times[-1] < duration - TIME_TOL:
        msg = (
            f'road file {name!r}: ends at t = {times[-1]:g} s (line {last_line}), before the end of the '
            f'run at {duration:g} s (--duration): extend the file or shorten the run'
        )
        raise QcmError(msg)
    return np.asarray(times, dtype=np.float64), np.asarray(heights, dtype=np.float64)


def check_road_file(params: RoadParams, duration: float) -> str:
    """Validate a ``kind: file`` road completely before a run of ``duration`` s starts
    (:func:`load_road_file` with the duration); returns the file's path as found (absolute: the nodes
    may start in another folder). :class:`QcmError` naming the file and the line."""
    p = _resolve(params.file)
    load_road_file(str(p), duration)
    return str(p.resolve())


def _file_road(params: RoadParams, t: FloatArray) -> FloatArray:
    """File heights linearly interpolated at t (m), relative to the height at t = 0.

    Before the file's first time the first value is held, after its last the last value.
    """
    tf, zf = load_road_file(params.file)
    z: FloatArray = np.interp(t, tf, zf)
    return z - z[0]


def _frozen(a: FloatArray) -> FloatArray:
    out = np.ascontiguousarray(a, dtype=np.float64)
    out.setflags(write=False)
    return out


def generate_road(params: RoadParams, n_steps: int, fs: float = float(STEP_HZ)) -> RoadSignal:
    """Sample the road of ``params`` at ``fs`` (Hz) for ``n_steps`` samples.

    ``t = arange(n_steps) / fs`` (s) and ``z[0] = 0``. 'iso': white velocity
    ``zdot[k] = sigma * N(0, 1)`` with ``sigma = sqrt(iso_velocity_psd * fs / 2)`` from
    ``np.random.default_rng(seed)`` (deterministic; a longer run starts with the same road),
    integrated as ``z[k+1] = z[k] + zdot[k] / fs``. 'bump', 'sine', 'file': heights at the
    sample times, then ``zdot[k] = (z[k+1] - z[k]) * fs`` and ``zdot[-1] = 0``.
    """
    if not isinstance(params, RoadParams):
        msg = f'params must be RoadParams, got {type(params).__name__}'
        raise QcmError(msg)
    n, rate = _check_sampling(n_steps, fs)
    t = np.arange(n, dtype=np.float64) / rate
    if params.kind == 'iso':
        z, zdot = _iso_road(params, n, rate)
    else:
        if params.kind == 'bump':
            z = _bump_road(params, t)
        elif params.kind == 'sine':
            z = _sine_road(params, t, rate)
        elif params.kind == 'file':
            z = _file_road(params, t)
        else:  # pragma: no cover - RoadParams validates the choices
            msg = f'unknown road kind {params.kind!r}'
            raise QcmError(msg)
        zdot = _differences(z, rate)
    return RoadSignal(t=_frozen(t), z=_frozen(z), zdot=_frozen(zdot), fs=rate)


class RoadProfile:
    """Sample-by-sample source built on generate_road for the node and the engine.

    The whole record (``n_steps`` samples at ``fs`` Hz) is generated once at construction;
    :meth:`sample` then reads it step by step.
    """

    def __init__(self, params: RoadParams, n_steps: int, fs: float = float(STEP_HZ)) -> None:
        self.params: RoadParams = params
        self.signal: RoadSignal = generate_road(params, n_steps, fs)

    @property
    def fs(self) -> float:
        """Sampling rate, Hz."""
        return self.signal.fs

    @property
    def n_steps(self) -> int:
        """Number of generated samples."""
        return self.signal.n

    def __len__(self) -> int:
        return self.signal.n

    def sample(self, k: int) -> tuple[float, float]:
        """Road ``(z, zdot)`` (m, m/s) at step ``k >= 0``.

        Beyond the end the road stays flat at the last height: ``(z[-1], 0.0)``.
        """
        if k < 0:
            msg = f'road step must be >= 0, got {k}'
            raise QcmError(msg)
        sig = self.signal
        if k >= sig.n:
            return float(sig.z[-1]), 0.0
        return float(sig.z[k]), float(sig.zdot[k])
