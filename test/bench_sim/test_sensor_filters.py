"""Encoder and load-cell bandwidth: Butterworth sensor filters of bench_plant."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose

from rrsa_bench_sim.bench import BenchParams, BenchPlant, sensor_filter
from rrsa_bench_sim.errors import BenchSimParameterError

DT = 1.0 / 4000.0


def _drive(params: BenchParams, n: int = 6000) -> dict[str, np.ndarray]:
    plant = BenchPlant(params, DT)
    t = np.arange(n) * DT
    current = 2.0 * np.sin(2 * np.pi * 40.0 * t) + 1.5 * np.sign(np.sin(2 * np.pi * 7.0 * t))
    out: dict[str, list[float]] = {'theta_out': [], 'load_cell': [], 'omega_out': []}
    for i in current:
        s = plant.output()
        for key, val in out.items():
            val.append(getattr(s, key))
        plant.advance(float(i))
    return {k: np.array(v) for k, v in out.items()}


def test_defaults_have_no_filter() -> None:
    p = BenchParams()
    assert p.encoder_filter_order == 0 and p.load_cell_filter_order == 0
    assert sensor_filter(p, 'theta_out', DT) is None and sensor_filter(p, 'load_cell', DT) is None


@pytest.mark.parametrize(('order', 'cutoff'), [(1, 300.0), (2, 150.0), (4, 800.0)])
def test_filtered_readings_are_the_butterworth_of_the_raw_readings(order: int, cutoff: float) -> None:
    noisy = {'position_noise': 1e-4, 'load_cell_noise': 20.0}
    raw = _drive(BenchParams(**noisy))
    filt = _drive(
        BenchParams(
            **noisy,
            encoder_filter_order=order,
            encoder_cutoff=cutoff,
            load_cell_filter_order=order + 1,
            load_cell_cutoff=cutoff * 1.5,
        )
    )
    # The bench itself does not see its sensors: the state, the speed and the noise are the same.
    assert np.array_equal(raw['omega_out'], filt['omega_out'])
    for name, o, fc in (('theta_out', order, cutoff), ('load_cell', order + 1, cutoff * 1.5)):
        sos = scipy.signal.butter(o, fc, fs=1.0 / DT, output='sos')
        ref = scipy.signal.sosfilt(sos, raw[name])
        assert_allclose(filt[name], ref, rtol=0.0, atol=1e-9 * np.max(np.abs(ref)), err_msg=name)


def test_the_filter_has_unit_dc_gain_and_minus_3_db_at_the_cutoff() -> None:
    blk = sensor_filter(BenchParams(encoder_filter_order=2, encoder_cutoff=200.0), 'theta_out', DT)
    assert blk is not None
    assert_allclose(blk.dc_gain(), [[1.0]], rtol=1e-12)
    z = np.exp(2j * np.pi * 200.0 * DT)
    h = (blk.c @ np.linalg.solve(z * np.eye(blk.n_states) - blk.a, blk.b) + blk.d)[0, 0]
    assert abs(h) == pytest.approx(2**-0.5, rel=1e-9)


def test_cutoff_above_nyquist_is_refused() -> None:
    with pytest.raises(BenchSimParameterError, match='Nyquist'):
        BenchPlant(BenchParams(encoder_filter_order=2, encoder_cutoff=1900.0), 1.0 / 2000.0)
    with pytest.raises(BenchSimParameterError):
        BenchParams(load_cell_filter_order=9)
