"""``rrsa lifecycle get|set|list /NODE [TRANSITION]``: ``ros2 lifecycle`` without ros2cli.

The standard lifecycle services of a managed node (``/NODE/get_state``, ``/NODE/change_state``,
``/NODE/get_available_transitions``, lifecycle_msgs), as ``ros2lifecycle`` calls them. Output is
ros2lifecycle's: ``inactive [2]``, ``Transitioning successful`` / ``Transitioning failed`` (stderr).
Exit codes: 0; 1 for a failed transition or a node that does not answer within ``--timeout`` s;
2 for a usage error. The tool's node is hidden, on a context of its own without signal handlers.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from typing import Any

import rclpy
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from rrsa_hil.output import OneLineParser

#: Transition labels ``set`` accepts (ros2lifecycle's), and their ids.
TRANSITIONS = {
    'configure': Transition.TRANSITION_CONFIGURE,
    'cleanup': Transition.TRANSITION_CLEANUP,
    'activate': Transition.TRANSITION_ACTIVATE,
    'deactivate': Transition.TRANSITION_DEACTIVATE,
    'shutdown': Transition.TRANSITION_UNCONFIGURED_SHUTDOWN,
}
#: ``shutdown`` is one label for three transitions, by the state it leaves.
SHUTDOWN_BY_STATE = {
    'unconfigured': Transition.TRANSITION_UNCONFIGURED_SHUTDOWN,
    'inactive': Transition.TRANSITION_INACTIVE_SHUTDOWN,
    'active': Transition.TRANSITION_ACTIVE_SHUTDOWN,
}


class LifecycleToolError(Exception):
    """A failure to report on stderr with exit 1."""


def _parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog='rrsa lifecycle', description='get or change the state of a managed node (like ros2 lifecycle)')
    ap.add_argument('verb', choices=('get', 'set', 'list'))
    ap.add_argument('node', help='node name, e.g. /bench_io')
    ap.add_argument('transition', nargs='?', choices=sorted(TRANSITIONS), help='for set')
    ap.add_argument('--timeout', type=float, default=10.0, help='wait this long for the node and its answer [s]')
    return ap


def _call(ex: SingleThreadedExecutor, client: Any, request: Any, timeout: float) -> Any:
    if not client.wait_for_service(timeout_sec=timeout):
        msg = f'no service {client.srv_name} within {timeout:g} s (is the node running, on this ROS domain?)'
        raise LifecycleToolError(msg)
    fut = client.call_async(request)
    ex.spin_until_future_complete(fut, timeout_sec=timeout)
    if not fut.done():
        msg = f'{client.srv_name} did not answer within {timeout:g} s'
        raise LifecycleToolError(msg)
    return fut.result()


def _parsed(argv: Sequence[str]) -> tuple[int, argparse.Namespace | None]:
    """(exit code, None) when ``argv`` is refused or only asks for help (the line printed), else (0, args)."""
    try:
        args = _parser().parse_args(list(argv))
    except SystemExit as e:  # argparse: --help (0) or usage error (2)
        return int(e.code or 0), None
    if args.verb == 'set' and args.transition is None:
        sys.stderr.write('rrsa lifecycle: error: set needs a transition (' + ', '.join(TRANSITIONS) + ')\n')
        return 2, None
    return 0, args


def check_lifecycle(argv: Sequence[str]) -> int:
    """The parse and validate stage of ``rrsa lifecycle`` only (no ROS participant): its exit code."""
    return _parsed(argv)[0]


def run_lifecycle(argv: Sequence[str]) -> int:
    code, args = _parsed(argv)
    if args is None:
        return code
    node_name = args.node if args.node.startswith('/') else '/' + args.node
    ctx = Context()
    rclpy.init(args=[], context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node(
            f'_rrsa_lifecycle_{os.getpid()}', context=ctx, start_parameter_services=False, enable_rosout=False
        )
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        get = node.create_client(GetState, f'{node_name}/get_state')
        state = _call(ex, get, GetState.Request(), args.timeout).current_state
        if args.verb == 'get':
            print(f'{state.label} [{state.id}]')
            return 0
        if args.verb == 'list':
            cl = node.create_client(GetAvailableTransitions, f'{node_name}/get_available_transitions')
            for t in _call(ex, cl, GetAvailableTransitions.Request(), args.timeout).available_transitions:
                print(f'- {t.transition.label} [{t.transition.id}]\n\tStart: {t.start_state.label}\n\tGoal: {t.goal_state.label}')
            return 0
        tid = (
            SHUTDOWN_BY_STATE.get(state.label, TRANSITIONS['shutdown'])
            if args.transition == 'shutdown'
            else TRANSITIONS[args.transition]
        )
        req = ChangeState.Request()
        req.transition = Transition(id=tid)
        ok = bool(_call(ex, node.create_client(ChangeState, f'{node_name}/change_state'), req, args.timeout).success)
        if ok:
            print('Transitioning successful')
            return 0
        sys.stderr.write(f'Transitioning failed ({args.transition} from {state.label})\n')
        return 1
    except LifecycleToolError as exc:
        sys.stderr.write(f'rrsa lifecycle: {exc}\n')
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        ctx.try_shutdown()
