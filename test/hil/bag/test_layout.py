"""The bag's signal table (derived from the contract's named fields) and the one assembly step of both readers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from rrsa_bench_sim.bench import BenchParams
from rrsa_hil.bag.layout import FIELDS, SIGNALS, BagGapError, assemble, params_file, params_of, tau_ratio
from rrsa_msgs_py import contract as C
from rrsa_qcm.quarter_car import QuarterCarParams


def test_fields_follow_the_layouts() -> None:
    # The table the readers used before it was derived: the same signals at the same positions.
    assert FIELDS == {
        C.TOPIC_ROAD: ('zr', 'w', None),
        C.TOPIC_REFERENCE: ('theta_ref', None, 'omega_ref', None, None, None),
        C.TOPIC_QC_STATE: ('zs', 'zu', None, 'vs', 'vu', None, 'acc_s', 'acc_u', None, None, None, 'tyre_force'),
        C.TOPIC_MEASURED: ('theta_out', 'omega_out', 'rrsa_torque'),
        C.TOPIC_LOAD_CELL: ('load_cell', None, None, None, None, None),
        C.TOPIC_DAMPER_FORCE: (None, None, 'force', None, None, None),
        C.TOPIC_KOLLMORGEN_CURRENT: ('koll_current', 'koll_request', 'theta_target'),
        C.TOPIC_RRSA_CURRENT: ('rrsa_current', None, None),
        C.TOPIC_POWER_MECH: ('p_mech', 'e_mech', None),
        C.TOPIC_POWER_ELEC: ('p_elec', 'e_elec', None),
        C.TOPIC_POWER_LOSS: ('p_loss', 'e_loss', None),
    }
    assert len(set(SIGNALS.values())) == len(SIGNALS)
    for (topic, name), signal in SIGNALS.items():
        assert FIELDS[topic][C.CODECS[topic].index(name)] == signal


def test_tau_ratio_defaults_come_from_the_parameter_classes() -> None:
    assert tau_ratio({}) == BenchParams().tau_bench / QuarterCarParams().tau_qc
    assert tau_ratio({C.NODE_BENCH_PLANT: {'tau_bench': 0.2}, C.NODE_QUARTER_CAR: {'tau_qc': 0.1}}) == pytest.approx(2.0)


def _rows(n: int, n_values: int, start: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    return np.arange(n, dtype=np.int64), start + np.arange(n * n_values, dtype=float).reshape(n, n_values)


def test_assemble_picks_signals_and_derives_the_force(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    bag.mkdir()
    params = {
        C.NODE_BENCH_PLANT: {'ros__parameters': {'tau_bench': 0.3}},
        C.NODE_QUARTER_CAR: {'ros__parameters': {'tau_qc': 0.15}},
    }
    (bag / 'rrsa_params.yaml').write_text(yaml.safe_dump(params))
    assert params_file(bag) == bag / 'rrsa_params.yaml' and params_of(bag)[C.NODE_QUARTER_CAR] == {'tau_qc': 0.15}
    rows = {C.TOPIC_LOAD_CELL: _rows(5, 6), C.TOPIC_MEASURED: _rows(4, 3, 100.0)}
    run = assemble(bag, rows, {C.TOPIC_MEASURED: 4, C.TOPIC_LOAD_CELL: 5}, [(3, 2.0, 1.0), (0, 1.0, 1.0)], duplicates=1)
    assert (run.steps, run.mode, run.duplicates, run.refused) == (4, 'hil', 1, 0)
    assert run.damping_events == [(0, 1.0, 1.0), (3, 2.0, 1.0)]
    np.testing.assert_array_equal(run.signals['load_cell'], [0.0, 6.0, 12.0, 18.0])
    np.testing.assert_array_equal(run.signals['rrsa_torque'], [102.0, 105.0, 108.0, 111.0])
    np.testing.assert_allclose(run.signals['force'], -run.signals['load_cell'] * 2.0, rtol=1e-15)
    assert list(run.signals) == ['theta_out', 'omega_out', 'rrsa_torque', 'load_cell', 'force']


def test_assemble_refuses_a_gap(tmp_path: Path) -> None:
    ks, vals = _rows(4, 3)
    rows = {C.TOPIC_MEASURED: (ks, vals), C.TOPIC_RRSA_CURRENT: (np.array([0, 1, 3, 4]), vals)}
    with pytest.raises(BagGapError, match='/rrsa/current has gaps in steps 0..3'):
        assemble(tmp_path, rows, {C.TOPIC_MEASURED: 4}, [])
