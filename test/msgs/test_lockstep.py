"""The node runtime of rrsa_msgs_py: backpressure publisher, parameter sections, run_node's exit codes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

import pytest
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.backpressure import Backpressure, PublishStalled, RCLError
from rrsa_msgs_py.exit_codes import ExitCode
from rrsa_msgs_py.lockstep import WAITING_KEY, LockstepNode, NodeExit
from rrsa_msgs_py.params import ParamSet, param


# ------------------------------------------------------------------------------ backpressure
class FlakySend:
    """A publish that fails ``fails`` times (history full), then takes the sample."""

    def __init__(self, fails: int) -> None:
        self.fails = fails
        self.sent: list[bytes] = []

    def __call__(self, data: bytes) -> None:
        if self.fails > 0:
            self.fails -= 1
            msg = 'history full'
            raise RCLError(msg)
        self.sent.append(data)


def test_a_publish_that_finds_the_history_full_waits_for_it_and_is_counted_once() -> None:
    served: list[float] = []
    bp = Backpressure(1.0, backoff_s=0.0, serve=lambda: served.append(time.monotonic()))
    send = FlakySend(3)
    bp.publish(send, b'x', '/t')
    bp.publish(send, b'y', '/t')
    assert send.sent == [b'x', b'y']
    assert bp.waits == 1  # publishes that waited, not retries
    assert len(served) == 3  # the node is served while it waits


def test_a_history_that_stays_full_ends_the_wait_after_the_bound_naming_the_topic() -> None:
    bp = Backpressure(0.05, backoff_s=0.001)
    t0 = time.monotonic()
    with pytest.raises(PublishStalled) as err:
        bp.publish(FlakySend(10**9), b'x', '/bench/load_cell')
    assert 0.05 < time.monotonic() - t0 < 2.0
    assert err.value.topic == '/bench/load_cell' and err.value.waited_s > 0.05
    assert str(err.value).startswith('/bench/load_cell could not be published for 0.')


def test_a_wait_ends_when_the_context_is_shut_down() -> None:
    bp = Backpressure(60.0, context=rclpy.context.Context())  # never initialised: not ok
    with pytest.raises(ExternalShutdownException):
        bp.publish(FlakySend(10**9), b'x', '/t')


# ------------------------------------------------------------------------- parameter sections
@dataclass(frozen=True)
class Gains(ParamSet):
    prefix = 'test_node'
    kp: float = param(2.0, 'gain', lo=0.0)
    ki: float = param(1.0, 'integral gain (at most kp)', lo=0.0)
    fixed: float = param(5.0, 'structural', read_only=True)
    offset: float = param(0.0, 'no range: only the node refuses a non-finite value')

    def _check(self) -> None:
        if self.ki > self.kp:
            raise self.fail('ki', f'must be <= kp ({self.kp:g}), got {self.ki:g}')


@dataclass(frozen=True)
class Other(ParamSet):
    level: int = param(1, 'a read-only section', lo=0, hi=9)


class SectionNode(LockstepNode):
    def __init__(self) -> None:
        super().__init__('test_node')
        self.gains = self.declare_section('gains', Gains, runtime=True)
        self.other = self.declare_section('other', Other, Other(level=3))


N = TypeVar('N', bound=Node)


def _alive(cls: type[N]) -> Iterator[N]:
    """A node of ``cls`` in a context of its own, destroyed with the context after the test."""
    rclpy.init()
    n = cls()
    try:
        yield n
    finally:
        n.destroy_node()
        rclpy.try_shutdown()


@pytest.fixture
def node(ros_env: dict[str, str]) -> Iterator[SectionNode]:
    yield from _alive(SectionNode)


@pytest.mark.ros
def test_sections_are_declared_typed_with_their_defaults_and_read_only_fields(node: SectionNode) -> None:
    assert isinstance(node.gains, Gains) and node.gains.kp == 2.0
    assert node.other == Other(level=3) and node.get_parameter('level').value == 3
    assert node.section('gains', Gains) is node.gains
    with pytest.raises(TypeError):
        node.section('gains', Other)
    for name in ('fixed', 'level'):  # read-only field of a runtime section, field of a read-only section
        res = node.set_parameters([Parameter(name, value=node.get_parameter(name).value + 1)])[0]
        assert not res.successful and 'read-only' in res.reason, (name, res.reason)
    assert node.take_pending('gains', Gains) is None and node.take_pending('other', Other) is None


@pytest.mark.ros
def test_a_change_is_validated_then_staged_and_applied_when_the_node_takes_it(node: SectionNode) -> None:
    bad = node.set_parameters([Parameter('ki', value=3.0)])[0]  # > kp: the dataclass refuses it
    assert not bad.successful and bad.reason == 'invalid parameter test_node.ki: must be <= kp (2), got 3'
    nan = node.set_parameters([Parameter('offset', value=float('nan'))])[0]
    assert not nan.successful and nan.reason == 'test_node.offset must be finite, got nan'
    assert node.get_parameter('ki').value == 1.0 and node.take_pending('gains', Gains) is None
    ok = node.set_parameters_atomically([Parameter('kp', value=4.0), Parameter('ki', value=3.0)])
    assert ok.successful, ok.reason
    assert node.section('gains', Gains) == Gains()  # accepted, pending: not acting yet
    # A second change builds on the pending one (ki 3 <= kp 4 holds only with it).
    assert node.set_parameters([Parameter('ki', value=3.5)])[0].successful
    new = node.take_pending('gains', Gains)
    assert new == Gains(kp=4.0, ki=3.5)
    assert node.section('gains', Gains) == new and node.take_pending('gains', Gains) is None


# ---------------------------------------------------------------------------------- watchdog
class LoadCellReader(LockstepNode):
    """Waits on the load cell as the quarter car does."""

    def __init__(self) -> None:
        super().__init__(C.NODE_QUARTER_CAR)
        self.loop_subscription(C.TOPIC_LOAD_CELL)


def state_report(node: str, waiting: str = '') -> Any:
    values = {'step': '812', **({WAITING_KEY: waiting} if waiting else {})}
    return C.diagnostic_array(812, [C.diagnostic_status(node, 'running', 0, node, values)])


@pytest.fixture
def reader(ros_env: dict[str, str]) -> Iterator[LoadCellReader]:
    yield from _alive(LoadCellReader)


@pytest.mark.ros
def test_the_others_waiting_reports_are_kept_until_a_report_without_one_and_parameter_changes_do_not_count(
    reader: LoadCellReader,
) -> None:
    reader._on_peer_diagnostics(state_report(C.NODE_BENCH_PLANT, '/kollmorgen/current step 812, /rrsa/reference step 812'))
    change = C.diagnostic_array(812, [C.param_change_status(C.NODE_COMPENSATOR, 'kp', 1.0, 900)])
    reader._on_peer_diagnostics(change)
    assert reader.peers_waiting == {C.NODE_BENCH_PLANT: (C.TOPIC_KOLLMORGEN_CURRENT, C.TOPIC_REFERENCE)}
    reader._on_peer_diagnostics(state_report(C.NODE_BENCH_PLANT))
    assert reader.peers_waiting == {}


@pytest.mark.ros
def test_the_watchdog_names_the_node_that_stopped_not_the_publisher_that_waits_on_it(reader: LoadCellReader) -> None:
    reader._on_peer_diagnostics(state_report(C.NODE_BENCH_PLANT, '/kollmorgen/current step 812'))
    # Stalled at step 812 for 3 s, the watchdog armed (two steps made since the start).
    reader.started, reader.k, reader._k_at_start = True, 812, 0
    reader._progress_k, reader._last_progress = 812, time.monotonic() - 3.0
    with pytest.raises(NodeExit) as stop:
        reader._supervise()
    assert stop.value.code == ExitCode.WATCHDOG and stop.value.node == C.NODE_QUARTER_CAR
    assert stop.value.message.startswith('WATCHDOG: no /bench/load_cell step 812 for 3.0 s (stalled at step 812); ')
    assert stop.value.message.endswith(
        '; the node that stopped: compensator (quarter_car waits on bench_plant, bench_plant waits on compensator, '
        'which waits on no input)'
    )


# ---------------------------------------------------------------------------------- run_node
SCRIPT = textwrap.dedent(
    """
    import sys, time
    from rclpy.node import Node
    from rrsa_msgs_py.exit_codes import ExitCode
    from rrsa_msgs_py.lockstep import run_node
    from rrsa_msgs_py.params import ParameterError

    how = sys.argv[1]

    class N(Node):
        def __init__(self):
            if how == 'usage':
                raise ParameterError('invalid parameter n.x: must be > 0')
            super().__init__('n')

        def destroy_node(self):
            print('destroyed', flush=True)
            super().destroy_node()

    def spin(node):
        if how == 'crash':
            raise RuntimeError('boom')
        if how == 'wait':
            print('spinning', flush=True)
            time.sleep(60)
        return ExitCode.STALLED if how == 'code' else None

    run_node(N, spin=spin, interrupted=ExitCode.INTERRUPTED)
    """
)


def _run_node(how: str, env: dict[str, str], sig: int | None = None) -> subprocess.CompletedProcess[str]:
    proc = subprocess.Popen(
        [sys.executable, '-c', SCRIPT, how], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    if sig is not None:
        assert proc.stdout is not None
        assert proc.stdout.readline() == 'spinning\n'
        os.kill(proc.pid, sig)
    out, err = proc.communicate(timeout=60)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.mark.ros
@pytest.mark.parametrize(
    ('how', 'sig', 'code'),
    [
        ('ok', None, ExitCode.OK),
        ('code', None, ExitCode.STALLED),
        ('crash', None, 1),
        ('wait', signal.SIGINT, ExitCode.INTERRUPTED),
        ('wait', signal.SIGTERM, ExitCode.INTERRUPTED),
    ],
)
def test_run_node_leaves_with_the_spin_code_or_the_interrupted_code_and_always_destroys_the_node(
    how: str, sig: int | None, code: int, ros_env: dict[str, str]
) -> None:
    res = _run_node(how, ros_env, sig)
    assert res.returncode == code, res.stderr
    assert 'destroyed' in res.stdout, res.stderr
    assert ('Traceback' in res.stderr) == (how == 'crash'), res.stderr


@pytest.mark.ros
def test_run_node_refuses_a_bad_parameter_with_one_line_and_exit_code_2(ros_env: dict[str, str]) -> None:
    res = _run_node('usage', ros_env)
    assert res.returncode == ExitCode.USAGE
    assert res.stderr == 'invalid parameter n.x: must be > 0\n'


# ------------------------------------------------------------------------------ stop signals
SAFEPOINT_SCRIPT = textwrap.dedent(
    """
    import os, signal
    from rrsa_msgs_py.lockstep import lifetime, safepoint
    signal.signal(signal.SIGTERM, lifetime._on_stop_signal)
    lifetime._arm()
    safepoint.DEFER[0] = True  # as inside the wait-set loop
    os.kill(os.getpid(), signal.SIGTERM)
    handled = sum(range(1000))  # bytecodes after the signal: its handler has run by now
    print('noted', safepoint.PENDING[0], handled)
    try:
        safepoint.check()
        print('not raised')
    except KeyboardInterrupt:
        print('raised at the safe point', safepoint.PENDING[0])
    """
)


def test_a_stop_signal_inside_the_wait_set_loop_is_noted_and_raised_only_at_its_next_safe_point() -> None:
    # Raised inside the handling of a message, it lost the message taken (a hole in the bag).
    out = subprocess.run([sys.executable, '-c', SAFEPOINT_SCRIPT], capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == ['noted True 499500', 'raised at the safe point False'], out.stdout
