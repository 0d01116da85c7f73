"""The live view's pure part: decimation, joins of the channels, comfort RMS, diagnostics changes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rrsa_hil.nodes.live_view import CHANNELS, LiveSignals, json_schema
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.params import ParameterError


def test_decimation_picks_every_nth_step() -> None:
    s = LiveSignals(20, 90.0)
    assert [k for k in range(100) if s.due(k)] == [0, 20, 40, 60, 80]
    with pytest.raises(ParameterError):
        LiveSignals(0, 90.0)


def test_tracking_goes_out_once_reference_and_measured_of_the_step_are_in() -> None:
    s = LiveSignals(20, 90.0)
    assert s.sample(C.TOPIC_MEASURED, 40, {'theta_out': 0.3, 'omega_out': 0.0, 'torque': 0.0}) == []
    (m,) = s.sample(C.TOPIC_REFERENCE, 40, {'theta_ref': 0.25, 'omega_ref': 0.0, 'zs': 0.0, 'vs': 0.0})
    assert m.channel == '/live/tracking'
    assert m.step == 40
    assert m.log_time == 40 * C.STEP_NS
    assert m.values == {'theta_ref': 0.25, 'theta_out': 0.3, 'error': pytest.approx(0.05)}
    assert m.json()['t'] == 40 / C.STEP_HZ


def test_powers_join_three_topics_and_old_partial_joins_are_dropped() -> None:
    s = LiveSignals(1, 90.0)
    assert s.sample(C.TOPIC_POWER_MECH, 0, {'power': 5.0, 'energy': 0.0}) == []
    assert s.sample(C.TOPIC_POWER_ELEC, 0, {'power': -4.0, 'energy': 0.0}) == []
    (m,) = s.sample(C.TOPIC_POWER_LOSS, 0, {'power': 1.0, 'energy': 0.0})
    assert m.values == {'mech': 5.0, 'elec': -4.0, 'loss': 1.0}
    s.sample(C.TOPIC_POWER_MECH, 1, {'power': 5.0, 'energy': 0.0})
    s.sample(C.TOPIC_POWER_MECH, 1000, {'power': 5.0, 'energy': 0.0})
    assert ('/live/powers', 1) not in s._joins


def test_current_carries_its_limit_and_load_cell_its_force() -> None:
    s = LiveSignals(20, 70.0)
    (m,) = s.sample(C.TOPIC_KOLLMORGEN_CURRENT, 0, {'current': 70.0, 'current_request': 81.0, 'target': 0.0})
    assert m.values == {'current': 70.0, 'current_request': 81.0, 'limit': 70.0}
    (lc,) = s.sample(C.TOPIC_LOAD_CELL, 20, {'load_cell': -12.5})
    assert (lc.channel, lc.values) == ('/live/load_cell', {'force': -12.5})


def test_comfort_is_the_running_rms_of_the_last_second() -> None:
    rng = np.random.default_rng(3)
    acc = rng.normal(0.0, 0.7, 10_000)
    s = LiveSignals(20, 90.0)
    for k in range(len(acc) - 1):
        s.acceleration(k, float(acc[k]))
    s.acceleration(5, 100.0)  # an old step: ignored
    k = len(acc) - 1
    fields = {'acc_s': float(acc[k]), 'acc_u': 1.0, 'zs': 0.0}
    acc_msg, comfort = s.sample(C.TOPIC_QC_STATE, k, fields)
    assert acc_msg.values == {'sprung': float(acc[k]), 'unsprung': 1.0}
    window = acc[k - 3999 : k + 1]
    assert comfort.values['rms'] == pytest.approx(math.sqrt(float(np.mean(window**2))), rel=1e-9)
    assert comfort.values['window_s'] == 1.0


def test_diagnostics_give_a_log_only_when_a_state_changes() -> None:
    s = LiveSignals(20, 90.0)
    first = s.status('bench_plant', 0, 'running', 5)
    assert first is not None and first.level == 0
    assert s.status('bench_plant', 0, 'running', 10) is None
    trip = s.status('bench_plant', 2, 'TRIP: current', 15)
    assert trip is not None and (trip.level, trip.message, trip.stamp_ns) == (2, 'TRIP: current', 15)


def test_every_channel_has_a_json_schema_naming_its_fields() -> None:
    for name, fields in CHANNELS.items():
        schema = json_schema(name)
        assert set(schema['properties']) == {'step', 't', *fields}
