"""`rrsa param` against a real rclpy node in another process (standard parameter services)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
from rcl_interfaces.msg import ParameterType as T

from rrsa_hil.cli.param import close_shared_sessions, parse_parameter_value, run_param

pytestmark = pytest.mark.ros

NODE = '/bench_plant_test'

# A tiny node like bench_plant: a double 'damping' with a 0..20000 range descriptor, a read-only
# structural parameter, and an on-set callback refusing negatives with a reason.
NODE_SRC = r"""
import math, signal, sys
import rclpy
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException

rclpy.init()
node = rclpy.create_node('bench_plant_test')
node.declare_parameter('damping', 1000.0, ParameterDescriptor(
    description='RRSA damping at the suspension [Ns/m]',
    floating_point_range=[FloatingPointRange(from_value=0.0, to_value=20000.0, step=0.0)]))
node.declare_parameter('ms', 416.5, ParameterDescriptor(description='sprung mass [kg]', read_only=True))

def on_set(params):
    for p in params:
        if p.name == 'damping' and isinstance(p.value, float) and not p.value >= 0.0:
            return SetParametersResult(successful=False, reason=f'damping must be >= 0 Ns/m, got {p.value}')
    return SetParametersResult(successful=True)

node.add_on_set_parameters_callback(on_set)
print('READY', flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""


@pytest.fixture
def param_node(ros_domain: int):
    """The test node, on the test's domain (conftest's ros_domain)."""
    proc = subprocess.Popen(
        [sys.executable, '-c', NODE_SRC],
        env=dict(os.environ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline() if proc.stdout else ''
        if 'READY' not in line:
            proc.kill()
            _, err = proc.communicate(timeout=5)
            pytest.fail(f'test node did not start: {line!r} {err}')
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def test_value_parsing_like_ros2_param() -> None:
    cases = {
        '1500.0': (T.PARAMETER_DOUBLE, 'double_value', 1500.0),
        '-5.0': (T.PARAMETER_DOUBLE, 'double_value', -5.0),
        '1500': (T.PARAMETER_INTEGER, 'integer_value', 1500),
        'true': (T.PARAMETER_BOOL, 'bool_value', True),
        'False': (T.PARAMETER_BOOL, 'bool_value', False),
        'skyhook': (T.PARAMETER_STRING, 'string_value', 'skyhook'),
        'nan': (T.PARAMETER_STRING, 'string_value', 'nan'),  # YAML wants .nan, as ros2 param
        '[1.0, 2.5]': (T.PARAMETER_DOUBLE_ARRAY, 'double_array_value', [1.0, 2.5]),
        '[1, 2]': (T.PARAMETER_INTEGER_ARRAY, 'integer_array_value', [1, 2]),
        'a: [': (T.PARAMETER_STRING, 'string_value', 'a: ['),
    }
    for text, (typ, field, value) in cases.items():
        pv = parse_parameter_value(text)
        assert pv.type == typ, text
        got = getattr(pv, field)
        assert (list(got) if isinstance(value, list) else got) == value, text


def param(*argv: str) -> int:
    """run_param with one participant kept across the calls of a test (discovery once)."""
    return run_param(list(argv), reuse_session=True)


@pytest.fixture(autouse=True)
def _close_sessions():
    yield
    close_shared_sessions()


def test_get_set_list_describe(param_node, capsys: pytest.CaptureFixture[str]) -> None:
    # The very call the rrsa CLI makes (own participant, closed at the end).
    assert run_param(['set', NODE, 'damping', '1500.0']) == 0
    out = capsys.readouterr()
    assert out.out.strip() == 'Set parameter successful'

    assert param('get', NODE, 'damping') == 0
    assert capsys.readouterr().out.strip() == 'Double value is: 1500.0'

    # Negative: refused with rclpy's reason (the range descriptor is checked before the
    # on-set callback), exit 1, old value kept.
    assert param('set', NODE, 'damping', '-5.0') == 1
    err = capsys.readouterr().err
    assert err.startswith('Setting parameter failed: '), err
    assert '-5.0' in err
    # NaN (YAML .nan) and a wrong type are refused too.
    assert param('set', NODE, 'damping', '.nan', 'damping', 'abc', 'ms', '3.0') == 1
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3 and all(': Setting parameter failed: ' in e for e in err), err
    assert 'read-only' in err[2]

    assert param('get', NODE, 'damping', '--hide-type') == 0
    assert capsys.readouterr().out.strip() == '1500.0'

    assert param('list', NODE, '--param-type') == 0
    lines = capsys.readouterr().out.splitlines()
    assert '  damping (type: double)' in lines and '  ms (type: double)' in lines
    assert '  use_sim_time (type: boolean)' in lines

    assert param('describe', NODE, 'damping') == 0
    out = capsys.readouterr().out
    assert 'Description: RRSA damping at the suspension [Ns/m]' in out
    assert 'Min value: 0.0' in out and 'Max value: 20000.0' in out

    assert param('get', NODE, 'no_such_param') == 1
    assert 'Parameter not set' in capsys.readouterr().err


def test_unknown_node_fails_within_timeout(ros_domain: int, capsys: pytest.CaptureFixture[str]) -> None:
    t0 = time.monotonic()
    assert run_param(['set', '/no_such_node', 'damping', '1.0', '--timeout', '1.0']) == 1
    elapsed = time.monotonic() - t0
    assert 'Node not found' in capsys.readouterr().err
    assert elapsed < 4.0  # the timeout plus rclpy init/shutdown


def test_usage_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert param('set', NODE, 'damping') == 2  # odd number of name/value tokens: a usage error
    assert 'name/value pairs' in capsys.readouterr().err
    assert param('frobnicate', NODE) == 2  # argparse usage error
