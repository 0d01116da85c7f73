"""``rrsa param get|set|list|describe|dump /NODE [NAME [VALUE]]``: ``ros2 param`` without ros2cli.

Built on rclpy's :class:`~rclpy.parameter_client.AsyncParameterClient` (the standard parameter
services ``ros2 param`` calls) and its value helpers (:func:`~rclpy.parameter.get_parameter_value`
parses a value as ``ros2 param set`` does, :func:`~rclpy.parameter.parameter_value_to_python`
reads one back). Output is ``ros2 param``'s (Jazzy): ``Double value is: 1500.0``, ``Set parameter
successful``, ``Setting parameter failed: <reason>`` (stderr), ``  name (type: double)``, the
``describe`` block, a ``ros__parameters`` YAML for ``dump``. Exit codes: 0; 1 for a refused set
(``ros2 param set`` exits 0 there, scripts need the status), a parameter not set, a node not in
the graph within ``--timeout`` s or services that do not answer within ``--service-timeout`` s;
2 for a usage error; 130 on Ctrl-C. The tool's node is hidden (``_rrsa_param_<pid>``) on a
context of its own without signal handlers, so a calling process is not disturbed. The ROS
domain: ``--run DIR`` reads it from a run folder (its ``run.json``); else ``ROS_DOMAIN_ID`` if set;
else the one graph the run script runs on this machine (found through the domain locks; several
running: refused, naming them). The discovery range comes from the environment.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import fcntl
import json
import math
import os
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import rclpy
import yaml
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter as RclpyParameter
from rclpy.parameter import get_parameter_value, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from rrsa_hil.output import OneLineParser
from rrsa_msgs_py.oneline import one_line, shown

DEFAULT_TIMEOUT = 5.0
DEFAULT_SERVICE_TIMEOUT = 5.0
PT = ParameterType


def type_name(t: int) -> str:
    """ros2param's name of a parameter type: 'double', 'boolean array', 'not set', ..."""
    return RclpyParameter.Type(t).name.lower().replace('_', ' ').replace('bool', 'boolean')


def parse_parameter_value(text: str) -> ParameterValue:
    """The ParameterValue ``ros2 param set`` makes of ``text`` (a YAML scalar or list); text that
    YAML cannot read, or reads as a mapping, is the string itself."""
    try:
        value = get_parameter_value(text)
    except yaml.YAMLError:  # rclpy catches the parser's errors, not the scanner's ('"x')
        return ParameterValue(type=PT.PARAMETER_STRING, string_value=text)
    if value.type == PT.PARAMETER_STRING and not isinstance(value.string_value, str):
        value.string_value = text
    return value


class ToolError(Exception):
    """A failure to report on stderr with exit 1."""


class _Session:
    """Own rclpy context, hidden node, executor and one parameter client per remote node."""

    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(args=[], context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        try:
            name = f'_rrsa_param_{os.getpid()}'
            self.node = rclpy.create_node(name, context=self.context, start_parameter_services=False, enable_rosout=False)
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
        except BaseException:
            self.context.try_shutdown()
            raise
        self._clients: dict[str, AsyncParameterClient] = {}

    def close(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=0.5)
            self.node.destroy_node()
        finally:
            self.context.try_shutdown()

    def client(self, node_name: str, timeout: float) -> AsyncParameterClient:
        """The parameter client of ``node_name``, its services ready (kept for the next call)."""
        client = self._clients.get(node_name)
        if client is None:
            client = self._clients[node_name] = AsyncParameterClient(self.node, node_name)
        if not client.wait_for_services(timeout_sec=timeout):
            msg = f"Wait for service timed out: '{node_name}' parameter services"
            raise ToolError(msg)
        return client

    def result(self, future: Future, timeout: float) -> Any:
        """The response ``future`` brings within ``timeout`` s."""
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done():
            future.cancel()
            msg = f'Parameter service did not answer within {timeout:g} s'
            raise ToolError(msg)
        response = future.result()
        if response is None:
            msg = f'Exception while calling a parameter service: {future.exception()}'
            raise ToolError(msg)
        return response


def _verb_get(s: _Session, c: AsyncParameterClient, a: argparse.Namespace) -> int:
    values = s.result(c.get_parameters([a.name]), a.service_timeout).values
    if not values:
        print('Parameter not set', file=sys.stderr)
        return 1
    pv = values[0]
    if pv.type == PT.PARAMETER_NOT_SET:
        print('Parameter not set.')
        return 0
    if not PT.PARAMETER_BOOL <= pv.type <= PT.PARAMETER_STRING_ARRAY:
        print(f"Unknown parameter type '{pv.type}'", file=sys.stderr)
        return 1
    # ros2's label ('Double value is:', 'Byte values are:') and the field as it prints it
    # (array('d', [...]) for a double array): both follow from the type's name.
    kind = RclpyParameter.Type(pv.type).name.lower()
    label = type_name(pv.type).split()[0].capitalize() + (' values are:' if kind.endswith('array') else ' value is:')
    value = getattr(pv, f'{kind}_value')
    print(value if a.hide_type else f'{label} {value}')
    return 0


def _verb_set(s: _Session, c: AsyncParameterClient, a: argparse.Namespace) -> int:
    pairs = list(zip(a.params_and_values[::2], a.params_and_values[1::2]))
    params = [Parameter(name=name, value=parse_parameter_value(text)) for name, text in pairs]
    results = s.result(c.set_parameters(params), a.service_timeout).results
    if len(results) != len(pairs):
        print(f'Setting parameter failed: {len(results)} results for {len(pairs)} parameters', file=sys.stderr)
        return 1
    rc = 0
    for (name, _), r in zip(pairs, results):
        prefix = f'{name}: ' if len(pairs) > 1 else ''
        reason = f': {r.reason}' if r.reason else ''
        if r.successful:
            print(f'{prefix}Set parameter successful{reason}')
        else:
            print(f'{prefix}Setting parameter failed{reason}', file=sys.stderr)
            rc = 1
    return rc


def _names(s: _Session, c: AsyncParameterClient, a: argparse.Namespace, prefixes: list[str]) -> list[str]:
    return sorted(s.result(c.list_parameters(prefixes or None), a.service_timeout).result.names)


def _verb_list(s: _Session, c: AsyncParameterClient, a: argparse.Namespace) -> int:
    names = _names(s, c, a, a.param_prefixes)
    types: dict[str, str] = {}
    if a.param_type and names:
        for d in s.result(c.describe_parameters(names), a.service_timeout).descriptors:
            types[d.name] = type_name(d.type)
    for n in names:
        print(f'  {n} (type: {types.get(n, "?")})' if a.param_type else f'  {n}')
    return 0


def _verb_describe(s: _Session, c: AsyncParameterClient, a: argparse.Namespace) -> int:
    descriptors = s.result(c.describe_parameters(list(a.names)), a.service_timeout).descriptors
    if not descriptors:
        print('Parameter not set', file=sys.stderr)
        return 1
    for d in descriptors:
        print('Parameter name:', d.name)
        print('  Type:', type_name(d.type))
        if d.description:
            print('  Description:', d.description)
        print('  Constraints:')
        if d.read_only:
            print('    Read only: true')
        ranges = list(d.floating_point_range) + list(d.integer_range)
        if ranges:
            print('    Min value:', ranges[0].from_value)
            print('    Max value:', ranges[0].to_value)
            if ranges[0].step:
                print('    Step:', ranges[0].step)
        if d.additional_constraints:
            print('    Additional constraints:', d.additional_constraints)
    return 0


def _verb_dump(s: _Session, c: AsyncParameterClient, a: argparse.Namespace) -> int:
    names = _names(s, c, a, [])
    values = s.result(c.get_parameters(names), a.service_timeout).values if names else []
    params: dict[str, Any] = {}
    for n, pv in zip(names, values):
        *path, leaf = n.split('.')
        cur = params
        for part in path:
            cur = cur.setdefault(part, {})
        cur[leaf] = parameter_value_to_python(pv)
    print(yaml.safe_dump({a.node: {'ros__parameters': params}}, default_flow_style=False, sort_keys=True), end='')
    return 0


_VERBS: dict[str, Callable[[_Session, AsyncParameterClient, argparse.Namespace], int]] = {
    'get': _verb_get,
    'set': _verb_set,
    'list': _verb_list,
    'describe': _verb_describe,
    'dump': _verb_dump,
}


def build_parser(prog: str = 'rrsa param') -> argparse.ArgumentParser:
    common = OneLineParser(add_help=False)
    common.add_argument(
        '--timeout', type=float, default=DEFAULT_TIMEOUT, metavar='S', help='s to wait for the node (default %(default)g s)'
    )
    common.add_argument(
        '--service-timeout',
        type=float,
        default=DEFAULT_SERVICE_TIMEOUT,
        metavar='S',
        help='s to wait for its services (default %(default)g s)',
    )
    common.add_argument(
        '--run',
        metavar='DIR',
        help='the run folder of the graph (its --out): its ROS domain is read from there. Default: ROS_DOMAIN_ID '
        'if set, else the one graph running on this machine',
    )
    p = OneLineParser(prog=prog, description='Parameters of a running node, like ros2 param.')
    sub = p.add_subparsers(dest='verb', required=True, metavar='{get,set,list,describe,dump}')
    verbs = {
        'get': 'print a parameter value',
        'set': 'set parameter(s): NAME VALUE [NAME VALUE ...]',
        'list': 'list parameter names',
        'describe': 'print parameter descriptors',
        'dump': 'print all parameters as a ros__parameters YAML',
    }
    v = {verb: sub.add_parser(verb, parents=[common], help=text) for verb, text in verbs.items()}
    for sp in v.values():
        sp.add_argument('node', help='node name, e.g. /bench_plant')
    v['get'].add_argument('name', help='parameter name')
    v['get'].add_argument('--hide-type', action='store_true', help='print only the value (default: the value and its type)')
    v['set'].add_argument('params_and_values', nargs='+', metavar='NAME VALUE', help='name/value pair(s)')
    v['list'].add_argument('--param-type', action='store_true', help='print types too (default: names only)')
    v['list'].add_argument('--param-prefixes', nargs='+', default=[], help='only names with these prefixes (default: every name)')
    v['describe'].add_argument('names', nargs='+', help='parameter names')
    return p


#: A fully qualified ROS node name: '/'-separated tokens of letters, digits and '_', none starting with a digit.
_NODE_NAME = re.compile(r'(/[A-Za-z_][A-Za-z0-9_]*)+')


def usage_problem(args: argparse.Namespace) -> str | None:
    """What is wrong with the parsed options (one line), before any ROS participant starts; None if nothing."""
    for opt, val in (('--timeout', args.timeout), ('--service-timeout', args.service_timeout)):
        if not (math.isfinite(val) and val >= 0.0):
            return f'{opt} must be a number of seconds >= 0, got {val:g}'
    if not _NODE_NAME.fullmatch(args.node):
        return f'node {shown(args.node)}: not a ROS node name (letters, digits and _ between /, no token starting with a digit)'
    return None


class RunNotFound(Exception):
    """No running graph to talk to, or more than one (the message says which and what to do)."""


def _alive(pid: object) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def run_domain(run: str) -> int:
    """The ROS domain of the running graph whose run folder is ``run`` (its ``run.json``)."""
    # lazy: the launcher's run-folder module, only when a run folder is named or looked for.
    from rrsa_hil.graph.outdir import RUN_MARKER, read_marker

    marker = read_marker(Path(run))
    if marker is None:
        msg = f'--run {run}: not a run folder (no {RUN_MARKER} of a run in it)'
        raise RunNotFound(msg)
    dom = marker.get('ros_domain')
    if not isinstance(dom, int):
        msg = f'--run {run}: its {RUN_MARKER} names no ROS domain (the run has not picked one yet, or it is older)'
        raise RunNotFound(msg)
    if not _alive(marker.get('pid')):
        msg = f'--run {run}: that run is not running (its launcher, pid {marker.get("pid")}, has ended)'
        raise RunNotFound(msg)
    return dom


def running_graphs() -> list[tuple[str, int]]:
    """(run folder, ROS domain) of every graph the run script runs on this machine now: the domain
    locks that are held, and the run folders their holders wrote into them."""
    # lazy: as above.
    from rrsa_hil.graph.outdir import read_marker

    found = []
    for lock in sorted(Path('/tmp').glob('rrsa-domain-*.lock')):  # noqa: S108 - the machine-wide locks of graph.domain
        try:
            with open(lock) as fh:
                try:
                    fcntl.flock(fh, fcntl.LOCK_SH | fcntl.LOCK_NB)
                except OSError:
                    text = fh.read()
                else:
                    continue  # nobody holds it: no run on that domain
        except OSError:
            continue
        try:
            holder = json.loads(text)
        except ValueError:
            continue  # a test's lock, or a lock of a launcher that wrote nothing into it
        out = holder.get('out') if isinstance(holder, dict) else None
        if not isinstance(out, str):
            continue
        marker = read_marker(Path(out))
        if marker is not None and isinstance(marker.get('ros_domain'), int) and _alive(marker.get('pid')):
            found.append((out, int(marker['ros_domain'])))
    return found


def choose_domain(run: str | None) -> str | None:
    """Set ``ROS_DOMAIN_ID`` for this call: from ``--run``, else as given, else the one running graph.
    Returns the note for stderr (which run was found), or None."""
    if run is not None:
        dom = run_domain(run)
        os.environ['ROS_DOMAIN_ID'] = str(dom)
        return None
    if os.environ.get('ROS_DOMAIN_ID'):
        return None
    graphs = running_graphs()
    if not graphs:
        msg = 'no running graph found on this machine: start one (scripts/run_graph.sh), or give --run DIR or ROS_DOMAIN_ID'
        raise RunNotFound(msg)
    if len(graphs) > 1:
        which = ', '.join(f'{out} (ROS_DOMAIN_ID={dom})' for out, dom in graphs)
        msg = f'{len(graphs)} graphs are running: {which}; say which with --run DIR'
        raise RunNotFound(msg)
    out, dom = graphs[0]
    os.environ['ROS_DOMAIN_ID'] = str(dom)
    return f'rrsa param: the graph of {out} (ROS_DOMAIN_ID={dom})'


_shared: dict[tuple[str, str], _Session] = {}


def _session(reuse: bool) -> tuple[_Session, bool]:
    """A session for the current environment and whether the caller owns it; with ``reuse``, one
    kept per (domain, discovery range), like the ros2cli daemon: a participant that stays
    discovered makes the next call instant."""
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
        with contextlib.suppress(Exception):  # best effort at exit
            s.close()


def _parsed(argv: Sequence[str]) -> tuple[int, argparse.Namespace | None]:
    """(exit code, None) when ``argv`` is refused or only asks for help (the line printed), else (0, args)."""
    try:
        args = build_parser().parse_args(list(argv))
    except SystemExit as e:  # argparse: --help (0) or usage error (2)
        return int(e.code or 0), None
    if args.verb == 'set' and len(args.params_and_values) % 2:
        n = len(args.params_and_values)
        # Exit 2, a usage error as every other one here (ros2 param says the same words, with exit 1).
        print(
            f'rrsa param set: error: parameters must be provided as name/value pairs: name value [name value ...]. '
            f'Got {n} argument(s).',
            file=sys.stderr,
        )
        return 2, None
    args.node = args.node if args.node.startswith('/') else '/' + args.node
    problem = usage_problem(args)
    if problem is not None:
        print(f'rrsa param {args.verb}: error: {one_line(problem)}', file=sys.stderr)
        return 2, None
    return 0, args


def check_param(argv: Sequence[str]) -> int:
    """The parse and validate stage of ``rrsa param`` only (no ROS participant): its exit code."""
    return _parsed(argv)[0]


def run_param(argv: Sequence[str], *, reuse_session: bool = False) -> int:
    """Run ``rrsa param ...`` with ``argv`` (without the leading 'param'); returns the exit code.

    Each call starts its own DDS participant and waits for discovery (Fast DDS on localhost:
    0-2.5 s); ``reuse_session=True`` keeps one until :func:`close_shared_sessions` (or exit).
    """
    code, args = _parsed(argv)
    if args is None:
        return code
    try:
        note = choose_domain(args.run)
    except RunNotFound as e:
        print(f'rrsa param {args.verb}: error: {e}', file=sys.stderr)
        return 2
    if note is not None:
        print(note, file=sys.stderr)
    try:
        session, own = _session(reuse_session)
        try:
            if not session.node.wait_for_node(args.node, args.timeout):
                domain = os.environ.get('ROS_DOMAIN_ID', '0')
                print(f'Node not found: {args.node} (waited {args.timeout:g} s on ROS_DOMAIN_ID={domain})', file=sys.stderr)
                return 1
            return _VERBS[args.verb](session, session.client(args.node, args.service_timeout), args)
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
    args = list(sys.argv[1:] if argv is None else argv)
    return run_param(args[1:] if args[:1] == ['param'] else args)


if __name__ == '__main__':
    sys.exit(main())
