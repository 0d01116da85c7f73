"""``rrsa param get|set|list|describe|dump /NODE [NAME [VALUE]]`` without ros2cli.

Talks to a node over the standard rcl_interfaces parameter services (``/NODE/get_parameters``,
``/NODE/set_parameters``, ``/NODE/list_parameters``, ``/NODE/describe_parameters``), exactly
what ``ros2 param`` uses, so the same nodes answer both. Output mimics ``ros2 param`` (Jazzy):

* ``get``: ``Double value is: 1500.0`` (``--hide-type``: just the value); an undeclared name
  prints ``Parameter not set`` on stderr, exit 1.
* ``set``: ``Set parameter successful`` (stdout, exit 0) or ``Setting parameter failed: <reason>``
  (stderr, **exit 1**; ``ros2 param set`` of Jazzy exits 0 there, scripts need the status).
  Several ``NAME VALUE`` pairs may follow (each line prefixed ``NAME: `` as ros2 does).
* ``list``: two-space indented sorted names (``--param-type``: ``name (type: double)``).
* ``describe``: ``Parameter name:``, ``Type:``, ``Description:``, ``Constraints:`` block.
* ``dump``: the node's parameters as a ``ros__parameters`` YAML file.

Values are parsed like ros2param: YAML scalars, so ``1500.0`` is a double, ``1500`` an
integer, ``true`` a bool, ``[1.0, 2.0]`` a double array, anything else a string.

A node that does not show up in the ROS graph within ``--timeout`` seconds (default 5) gives
``Node not found`` on stderr and exit 1; a service that does not answer within
``--service-timeout`` (default 5) likewise exits 1. The tool's own node is hidden
(``_rrsa_param_<pid>``) and runs on its own rclpy context with no signal handlers, so the
caller's process is not disturbed. Domain and discovery range come from the environment
(``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE``).
"""

from __future__ import annotations

import argparse
import atexit
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

DEFAULT_TIMEOUT = 5.0
DEFAULT_SERVICE_TIMEOUT = 5.0


# ---------------------------------------------------------------------------------------------
# Value parsing / formatting (ros2param semantics)
# ---------------------------------------------------------------------------------------------


def parse_parameter_value(text: str) -> Any:
    """``rcl_interfaces/ParameterValue`` guessed from ``text`` like ``ros2 param set``."""
    import yaml
    from rcl_interfaces.msg import ParameterType, ParameterValue

    value = ParameterValue()
    try:
        y = yaml.safe_load(text)
    except yaml.YAMLError:
        y = text
    if isinstance(y, bool):
        value.type = ParameterType.PARAMETER_BOOL
        value.bool_value = y
    elif isinstance(y, int):
        value.type = ParameterType.PARAMETER_INTEGER
        value.integer_value = y
    elif isinstance(y, float):
        value.type = ParameterType.PARAMETER_DOUBLE
        value.double_value = y
    elif isinstance(y, list) and y:
        if all(isinstance(v, bool) for v in y):
            value.type = ParameterType.PARAMETER_BOOL_ARRAY
            value.bool_array_value = y
        elif all(isinstance(v, int) and not isinstance(v, bool) for v in y):
            value.type = ParameterType.PARAMETER_INTEGER_ARRAY
            value.integer_array_value = y
        elif all(isinstance(v, float) for v in y):
            value.type = ParameterType.PARAMETER_DOUBLE_ARRAY
            value.double_array_value = y
        elif all(isinstance(v, str) for v in y):
            value.type = ParameterType.PARAMETER_STRING_ARRAY
            value.string_array_value = y
        else:
            value.type = ParameterType.PARAMETER_STRING
            value.string_value = text
    else:
        value.type = ParameterType.PARAMETER_STRING
        value.string_value = text
    return value


_TYPE_NAMES = {
    1: 'boolean',
    2: 'integer',
    3: 'double',
    4: 'string',
    5: 'byte array',
    6: 'boolean array',
    7: 'integer array',
    8: 'double array',
    9: 'string array',
    0: 'not set',
}

_GET_LABELS = {
    1: ('Boolean value is:', 'bool_value'),
    2: ('Integer value is:', 'integer_value'),
    3: ('Double value is:', 'double_value'),
    4: ('String value is:', 'string_value'),
    5: ('Byte values are:', 'byte_array_value'),
    6: ('Boolean values are:', 'bool_array_value'),
    7: ('Integer values are:', 'integer_array_value'),
    8: ('Double values are:', 'double_array_value'),
    9: ('String values are:', 'string_array_value'),
}


def parameter_type_string(t: int) -> str:
    return _TYPE_NAMES.get(int(t), f'unknown ({t})')


def plain_value(pv: Any) -> Any:
    """Python value of a ParameterValue (lists for arrays, None when not set)."""
    entry = _GET_LABELS.get(int(pv.type))
    if entry is None:
        return None
    v = getattr(pv, entry[1])
    return list(v) if int(pv.type) >= 5 else v


def absolute_node_name(name: str) -> str:
    return name if name.startswith('/') else '/' + name


# ---------------------------------------------------------------------------------------------
# The ROS side
# ---------------------------------------------------------------------------------------------


class ToolError(Exception):
    """A failure to report on stderr with exit 1."""


class _Session:
    """Own rclpy context + hidden node + executor; closed on exit."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(args=[], context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        try:
            self.node = rclpy.create_node(
                f'_rrsa_param_{os.getpid()}',
                context=self.context,
                start_parameter_services=False,
                enable_rosout=False,
            )
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
        except BaseException:
            self.context.try_shutdown()
            raise

    def close(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=0.5)
            self.node.destroy_node()
        finally:
            self.context.try_shutdown()

    def __enter__(self) -> _Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def node_names(self) -> set[str]:
        out = set()
        for name, ns in self.node.get_node_names_and_namespaces():
            ns = ns if ns.endswith('/') else ns + '/'
            out.add(ns + name)
        return out

    def wait_for_node(self, node_name: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while True:
            if node_name in self.node_names():
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)

    def call(self, srv_type: Any, service: str, request: Any, timeout: float) -> Any:
        client = self.node.create_client(srv_type, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise ToolError(f"Wait for service timed out: '{service}'")
            future = client.call_async(request)
            self.executor.spin_until_future_complete(future, timeout_sec=timeout)
            if not future.done():
                future.cancel()
                raise ToolError(f"Service '{service}' did not answer within {timeout:g} s")
            response = future.result()
            if response is None:
                raise ToolError(f"Exception while calling service '{service}': {future.exception()}")
            return response
        finally:
            self.node.destroy_client(client)


def _get(session: _Session, node: str, names: list[str], timeout: float) -> list[Any]:
    from rcl_interfaces.srv import GetParameters

    req = GetParameters.Request()
    req.names = names
    return list(session.call(GetParameters, f'{node}/get_parameters', req, timeout).values)


def _list(session: _Session, node: str, prefixes: list[str], timeout: float) -> list[str]:
    from rcl_interfaces.srv import ListParameters

    req = ListParameters.Request()
    req.prefixes = list(prefixes)
    return sorted(session.call(ListParameters, f'{node}/list_parameters', req, timeout).result.names)


def _describe(session: _Session, node: str, names: list[str], timeout: float) -> list[Any]:
    from rcl_interfaces.srv import DescribeParameters

    req = DescribeParameters.Request()
    req.names = names
    return list(session.call(DescribeParameters, f'{node}/describe_parameters', req, timeout).descriptors)


# ---------------------------------------------------------------------------------------------
# Verbs
# ---------------------------------------------------------------------------------------------


def _verb_get(s: _Session, a: argparse.Namespace) -> int:
    values = _get(s, a.node, [a.name], a.service_timeout)
    if not values:
        print('Parameter not set', file=sys.stderr)
        return 1
    pv = values[0]
    t = int(pv.type)
    if t == 0:
        print('Parameter not set.')
        return 0
    entry = _GET_LABELS.get(t)
    if entry is None:
        print(f"Unknown parameter type '{t}'", file=sys.stderr)
        return 1
    value = getattr(pv, entry[1])
    if a.hide_type:
        print(value)
    else:
        print(entry[0], value)
    return 0


def _verb_set(s: _Session, a: argparse.Namespace) -> int:
    from rcl_interfaces.msg import Parameter
    from rcl_interfaces.srv import SetParameters

    pairs = list(zip(a.params_and_values[::2], a.params_and_values[1::2]))
    req = SetParameters.Request()
    for name, text in pairs:
        p = Parameter()
        p.name = name
        p.value = parse_parameter_value(text)
        req.parameters.append(p)
    results = s.call(SetParameters, f'{a.node}/set_parameters', req, a.service_timeout).results
    if len(results) != len(pairs):
        print(f'Setting parameter failed: {len(results)} results for {len(pairs)} parameters', file=sys.stderr)
        return 1
    multi = len(pairs) > 1
    rc = 0
    for (name, _), r in zip(pairs, results):
        prefix = f'{name}: ' if multi else ''
        if r.successful:
            msg = 'Set parameter successful' + (f': {r.reason}' if r.reason else '')
            print(prefix + msg)
        else:
            msg = 'Setting parameter failed' + (f': {r.reason}' if r.reason else '')
            print(prefix + msg, file=sys.stderr)
            rc = 1
    return rc


def _verb_list(s: _Session, a: argparse.Namespace) -> int:
    names = _list(s, a.node, a.param_prefixes, a.service_timeout)
    types: dict[str, str] = {}
    if a.param_type and names:
        for d in _describe(s, a.node, names, a.service_timeout):
            types[d.name] = parameter_type_string(d.type)
    for n in names:
        print(f'  {n} (type: {types.get(n, "?")})' if a.param_type else f'  {n}')
    return 0


def _verb_describe(s: _Session, a: argparse.Namespace) -> int:
    descriptors = _describe(s, a.node, list(a.names), a.service_timeout)
    if not descriptors:
        print('Parameter not set', file=sys.stderr)
        return 1
    for d in descriptors:
        print('Parameter name:', d.name)
        print('  Type:', parameter_type_string(d.type))
        if d.description:
            print('  Description:', d.description)
        print('  Constraints:')
        if d.read_only:
            print('    Read only: true')
        ranges = list(d.floating_point_range) + list(d.integer_range)
        if ranges:
            r = ranges[0]
            print('    Min value:', r.from_value)
            print('    Max value:', r.to_value)
            if r.step:
                print('    Step:', r.step)
        if d.additional_constraints:
            print('    Additional constraints:', d.additional_constraints)
    return 0


def _verb_dump(s: _Session, a: argparse.Namespace) -> int:
    import yaml

    names = _list(s, a.node, [], a.service_timeout)
    values = _get(s, a.node, names, a.service_timeout) if names else []
    params: dict[str, Any] = {}
    for n, pv in zip(names, values):
        cur = params
        parts = n.split('.')
        for part in parts[:-1]:
            cur = cur.setdefault(part, {})
        cur[parts[-1]] = plain_value(pv)
    print(yaml.safe_dump({a.node: {'ros__parameters': params}}, default_flow_style=False, sort_keys=True), end='')
    return 0


_VERBS = {
    'get': _verb_get,
    'set': _verb_set,
    'list': _verb_list,
    'describe': _verb_describe,
    'dump': _verb_dump,
}


def build_parser(prog: str = 'rrsa param') -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        '--timeout',
        type=float,
        default=DEFAULT_TIMEOUT,
        metavar='S',
        help='seconds to wait for the node to appear in the graph (default %(default)s)',
    )
    common.add_argument(
        '--service-timeout',
        type=float,
        default=DEFAULT_SERVICE_TIMEOUT,
        metavar='S',
        help='seconds to wait for the parameter service and its answer (default %(default)s)',
    )
    p = argparse.ArgumentParser(
        prog=prog,
        description='Get, set, list, describe or dump parameters of a running node '
        '(over the standard parameter services, like ros2 param).',
    )
    sub = p.add_subparsers(dest='verb', required=True, metavar='{get,set,list,describe,dump}')
    g = sub.add_parser('get', parents=[common], help='print a parameter value')
    g.add_argument('node', help='node name, e.g. /bench_plant')
    g.add_argument('name', help='parameter name')
    g.add_argument('--hide-type', action='store_true', help='print only the value')
    st = sub.add_parser('set', parents=[common], help='set parameter(s): NAME VALUE [NAME VALUE ...]')
    st.add_argument('node', help='node name')
    st.add_argument('params_and_values', nargs='+', metavar='NAME VALUE', help='name/value pair(s)')
    ls = sub.add_parser('list', parents=[common], help='list parameter names')
    ls.add_argument('node', help='node name')
    ls.add_argument('--param-type', action='store_true', help='print types too')
    ls.add_argument('--param-prefixes', nargs='+', default=[], help='only names with these prefixes')
    d = sub.add_parser('describe', parents=[common], help='print parameter descriptors')
    d.add_argument('node', help='node name')
    d.add_argument('names', nargs='+', help='parameter names')
    dp = sub.add_parser('dump', parents=[common], help='print all parameters as a ros__parameters YAML')
    dp.add_argument('node', help='node name')
    return p


_shared: dict[tuple[str, str], _Session] = {}


def _session(reuse: bool) -> tuple[_Session, bool]:
    """A session for the current environment; reused across calls when ``reuse`` (like the
    ros2cli daemon: a participant that stays discovered makes the next call instant)."""
    if not reuse:
        return _Session(), True
    key = (os.environ.get('ROS_DOMAIN_ID', ''), os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', ''))
    s = _shared.get(key)
    if s is None or not s.context.ok():
        s = _shared[key] = _Session()
        if len(_shared) == 1:
            atexit.register(close_shared_sessions)
    return s, False


def close_shared_sessions() -> None:
    """Close the sessions kept by ``run_param(..., reuse_session=True)``."""
    while _shared:
        _, s = _shared.popitem()
        try:
            s.close()
        except Exception:  # pragma: no cover - best effort at exit
            pass


def run_param(argv: Sequence[str], *, reuse_session: bool = False) -> int:
    """Run ``rrsa param ...`` with ``argv`` (without the leading 'param'); returns the exit code.

    Each call starts its own DDS participant and waits for discovery (Fast DDS on localhost:
    0-2.5 s). A process that calls it repeatedly (tests, scripts) may pass
    ``reuse_session=True`` to keep one participant per (ROS_DOMAIN_ID, discovery range) until
    exit (:func:`close_shared_sessions`).
    """
    parser = build_parser()
    try:
        args = parser.parse_args(list(argv))
    except SystemExit as e:  # argparse: --help (0) or usage error (2)
        return int(e.code or 0)
    if args.verb == 'set' and len(args.params_and_values) % 2:
        print(
            'Parameters must be provided as name/value pairs: name value [name value ...]. '
            f'Got {len(args.params_and_values)} argument(s).',
            file=sys.stderr,
        )
        return 1
    args.node = absolute_node_name(args.node)
    try:
        session, own = _session(reuse_session)
        try:
            if not session.wait_for_node(args.node, args.timeout):
                print(
                    f'Node not found: {args.node} (waited {args.timeout:g} s on ROS_DOMAIN_ID='
                    f'{os.environ.get("ROS_DOMAIN_ID", "0")})',
                    file=sys.stderr,
                )
                return 1
            return _VERBS[args.verb](session, args)
        finally:
            if own:
                session.close()
    except ToolError as e:
        print(str(e), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: ``main(['get', '/bench_plant', 'damping'])``; argv defaults to sys.argv[1:]."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ['param']:
        argv = argv[1:]
    return run_param(argv)


if __name__ == '__main__':
    sys.exit(main())
