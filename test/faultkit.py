"""Helpers of the fault-injection suite (``test/test_faults.py``), and its injector process.

Imported by the tests (no rclpy at import time), or run as a process of its own::

    python test/faultkit.py monitor DIR [PLAN.json]

The monitor is a ROS node ``fault_injector`` (a publisher that is *not* in the contract) that
follows the loop on /clock, records every /diagnostics status it sees into ``DIR/diag.jsonl``
and the clock into ``DIR/clock.jsonl`` (``[monotonic s, step]``), and, once /clock reaches
the plan's ``trigger`` step, publishes the plan's raw messages (NaN, stale or duplicate steps,
wrong frame or joint names, off-grid stamps) on the loop topics, logging what it sent into
``DIR/injected.jsonl``. It runs in a process of its own so that the pytest process never
creates a DDS participant (Fast DDS reads its XML profile once per process, see
:func:`suite_env`). SIGINT or SIGTERM stop it.

Domains are held with the tests' one domain helper, :func:`rrsa_hil.graph.domain.held_domain`.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import graphkit as gk
import numpy as np
from numpy.testing import assert_allclose
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from rrsa_hil.bag.layout import FIELDS
from rrsa_hil.config.scenario import load
from rrsa_hil.graph.domain import domain_env
from rrsa_hil.graph.fastdds import FASTDDS_XML as RUN_FASTDDS_XML
from rrsa_hil.graph.fastdds import PROFILE_VARS
from rrsa_hil.graph.processes import stop_processes
from rrsa_hil.sim.engine import LOOP_SIGNALS_HIL
from rrsa_msgs_py import contract as C
from rrsa_qcm.road import RoadProfile

ROOT, PYTHON, RRSA, RUN_GRAPH = gk.ROOT, gk.PYTHON, gk.RRSA, gk.RUN_GRAPH

#: Domains of the fault suite (one per ROS test group; groups never run at the same time).
DOMAIN_KILL, DOMAIN_RECORDER, DOMAIN_INJECT, DOMAIN_PARAMS, DOMAIN_SIGNALS, DOMAIN_TRIP, DOMAIN_WATCHDOG = gk.FAULT_DOMAINS
#: Seconds a test waits for its domain while another run of the suite (another checkout, a CI
#: job) holds it, instead of joining that run's graph.
DOMAIN_WAIT = 900.0

#: Fast DDS profile of the suite's processes.
#:
#: * Ports: Fast DDS maps domain d to UDP ports 7400 + 250 d + ...: above domain 232 the ports
#:   pass 65535 and the participant is refused ("Calculated port number is too high"). The
#:   suite's domains 248..254 use port base 1525 instead: domain d then sits on the ports of the
#:   default mapping's domain d - 24 shifted by 125, i.e. in the gap between two default
#:   domains, so it can neither reach nor disturb a run on any default domain (0..232).
#: * Writer heartbeat 50 ms instead of Fast DDS's 3 s: when the recorder falls behind (2 cores,
#:   7 processes), samples on their way to it are dropped and re-sent only after a heartbeat;
#:   with 3 s a faulted run's bag regularly misses 100..3000 steps of some topics because the
#:   writers are gone before the repair. That part is the run script's own profile
#:   (rrsa_hil.graph.fastdds.FASTDDS_XML); the suite adds the port block to it.
_PORTS_XML = """      <port>
        <portBase>1525</portBase>
        <domainIDGain>250</domainIDGain>
        <participantIDGain>2</participantIDGain>
      </port>
"""
# Into the run profile's own participant (a second default participant profile would not be read).
FASTDDS_XML = RUN_FASTDDS_XML.replace('    <rtps>\n', '    <rtps>\n' + _PORTS_XML, 1)
assert _PORTS_XML in FASTDDS_XML

#: Loop topics of a HIL run and the nodes that take each as a lockstep input.
HIL_INPUTS: dict[str, tuple[str, ...]] = {
    '/road/profile': ('quarter_car',),
    '/quarter_car/state': ('road_profile',),
    '/rrsa/reference': ('compensator', 'bench_plant'),
    '/kollmorgen/current': ('bench_plant',),
    '/rrsa/measured': ('compensator', 'power_monitor'),
    '/bench/load_cell': ('quarter_car',),
}
#: The road is published up to this many steps ahead of the loop (road_profile lead_steps).
ROAD_LEAD = 64


# --------------------------------------------------------------------------- environment
def suite_env(domain: int, tmp: Path) -> dict[str, str]:
    """Environment of a ROS process of the suite: ``domain`` (held by the caller with
    ``held_domain([domain], wait=...)``), localhost only, the suite's Fast DDS profile."""
    xml = tmp / 'fastdds_fault_suite.xml'
    xml.write_text(FASTDDS_XML)
    env = domain_env(domain)
    env.update({v: str(xml) for v in PROFILE_VARS})
    env.update({'PYTHONUNBUFFERED': '1', 'MPLBACKEND': 'Agg'})
    env['PATH'] = f'{ROOT / ".venv" / "bin"}:{env.get("PATH", "")}'
    return env


def processes_with(marker: str) -> list[str]:
    """``pid args`` of every live process whose command line contains ``marker``."""
    out = subprocess.run(['ps', '-eww', '-o', 'pid=,stat=,args='], capture_output=True, text=True, check=True).stdout
    me = os.getpid()
    rows = []
    for line in out.splitlines():
        parts = line.split(None, 2)
        if len(parts) == 3 and marker in parts[2] and int(parts[0]) != me and not parts[1].startswith('Z'):
            rows.append(line.strip())
    return rows


def kill_all(marker: str) -> None:
    """SIGKILL every process whose command line contains ``marker`` (a test's own tmp path)."""
    for row in processes_with(marker):
        with contextlib.suppress(ProcessLookupError):
            os.kill(int(row.split()[0]), signal.SIGKILL)


def wait_for(predicate: Any, timeout: float, what: str, period: float = 0.05, seen: Any = None) -> None:
    """:func:`graphkit.wait_until` (``seen()``: what to show when it times out)."""
    gk.wait_until(predicate, what, seen or (lambda: 'not yet'), timeout, period=period)


def log_has(path: Path, text: str) -> bool:
    return path.is_file() and text in path.read_text(errors='replace')


# --------------------------------------------------------------------------- bag checks
def loop_counts(counts: Mapping[str, int], mode: str = 'hil') -> dict[str, int]:
    """Messages of every per-step topic of ``mode`` (0 when absent)."""
    return {t.name: int(counts.get(t.name, 0)) for t in C.topics_for_mode(mode, per_step=True)}


POWER_TOPICS = ('/power/mech', '/power/elec', '/power/loss')


def node_topics(node: str) -> tuple[str, ...]:
    """Per-step topics ``node`` publishes (HIL)."""
    return tuple(t.name for t in C.topics_for_mode('hil', per_step=True) if node in t.publishers)


def check_counts(counts: Mapping[str, int], n_steps: int, spread: int = ROAD_LEAD + 6, killed: str | None = None) -> int:
    """Assert the per-step topics are consistent with one lockstep run and return the steps
    reached (the fewest messages of a loop topic): none beyond the run length, the loop topics
    within ``spread`` steps of each other (the road runs up to 64 steps ahead), the power
    topics (power_monitor is outside the loop: nothing waits for it, it may lag) at one step
    each and no further than /rrsa/measured.

    ``killed``: a node killed by SIGKILL: its messages that had not reached the recorder yet
    are lost, so its topics may stop short of the others (never beyond them).
    """
    lost = node_topics(killed) if killed else ()
    loop = {t: c for t, c in loop_counts(counts).items() if t not in POWER_TOPICS and t not in lost}
    if killed and killed != 'power_monitor':
        short = {t: int(counts.get(t, 0)) for t in lost}
        assert max(short.values()) <= max(loop.values()) + spread, f'{killed} topics {short} beyond the others: {loop}'
    power = [int(counts.get(t, 0)) for t in POWER_TOPICS]
    assert max(power) <= n_steps and max(power) - min(power) <= 1, f'power topics: {power}'
    # (power_monitor may even not have started yet: the loop does not wait for it either)
    if '/rrsa/measured' not in lost:
        assert max(power) <= counts['/rrsa/measured'], f'power topics {power} vs loop: {loop}'
    assert all(c <= n_steps for c in loop.values()), f'more messages than steps ({n_steps}): {loop}'
    assert max(loop.values()) - min(loop.values()) <= spread, f'loop topics too far apart: {loop}'
    assert min(loop.values()) > 0, f'a loop topic recorded nothing: {loop}'
    return min(loop.values())


def assert_signals_match(
    engine: Mapping[str, Any],
    bag: Mapping[str, Any],
    steps: int,
    names: Iterable[str] = LOOP_SIGNALS_HIL,
) -> None:
    """The first ``steps`` steps of the bag equal the engine's within 1e-9 (of the signal's scale)."""
    for name in names:
        if name in ('p_mech',) and name not in bag:
            continue  # power_monitor published nothing (it had not started: see check_counts)
        a, g = np.asarray(engine[name])[:steps], np.asarray(bag[name])[:steps]
        assert len(g) == steps and len(a) == steps, (name, len(a), len(g), steps)
        assert_allclose(g, a, rtol=1e-9, atol=1e-9 * float(np.max(np.abs(a)) or 1.0), err_msg=name)


def loop_view(bag: Path, injected: Iterable[tuple[str, bytes]]) -> tuple[dict[str, Any], dict[str, int]]:
    """Signals of ``bag`` without the ``injected`` (topic, raw CDR) messages, and how many of those
    the bag holds per topic. Whatever else is in the bag must be one valid message per step.

    (The bag keeps the injected messages as they were on the wire, in arrival order, so which of
    two messages of a step came first tells nothing; the product's ``read_run`` keeps the last.)
    """
    skip = Counter(injected)
    rows: dict[str, dict[int, tuple[float, ...]]] = {t: {} for t in FIELDS}
    found: dict[str, int] = {t: 0 for t in FIELDS}
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic in FIELDS]
        for conn, _, raw in reader.messages(connections=conns):
            key = (conn.topic, bytes(raw))
            if skip[key]:
                skip[key] -= 1
                found[conn.topic] += 1
                continue
            k, *vals = C.CODECS[conn.topic].decode(raw)
            assert k not in rows[conn.topic], f'{conn.topic}: a second message for step {k}'
            assert all(math.isfinite(v) for v in vals), f'{conn.topic}: non-finite values at step {k}'
            rows[conn.topic][k] = tuple(vals)
    steps = min(len(r) for r in rows.values() if r)
    sig: dict[str, Any] = {}
    for topic, box in rows.items():
        if not box:
            continue
        arr = np.array([box[k] for k in range(steps)], dtype=float)
        for j, name in enumerate(FIELDS[topic]):
            if name is not None:
                sig[name] = arr[:, j]
    return sig, found


def bag_diagnostics(bag: Path) -> list[dict[str, Any]]:
    """Every DiagnosticStatus recorded in ``bag``: name, level, message, values, step (rosbags)."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    out = []
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == '/diagnostics']
        for conn, t_ns, raw in reader.messages(connections=conns):
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            for st in msg.status:
                out.append(
                    {
                        'name': st.name,
                        'level': int.from_bytes(bytes(st.level), 'little')
                        if isinstance(st.level, bytes | bytearray)
                        else int(st.level),
                        'message': st.message,
                        'values': {v.key: v.value for v in st.values},
                        'bag_time_ns': int(t_ns),
                    }
                )
    return out


def refused(statuses: Iterable[Mapping[str, Any]], node: str, topic: str) -> dict[str, int]:
    """Highest refused count per reason that ``node`` reported for ``topic``."""
    best: dict[str, int] = {}
    prefix = f'refused {topic} ('
    for st in statuses:
        if st['name'] != node:
            continue
        for key, value in st['values'].items():
            if key.startswith(prefix):
                reason = key[len(prefix) : -1]
                best[reason] = max(best.get(reason, 0), int(value))
    return best


def foreign_reported(statuses: Iterable[Mapping[str, Any]], node: str, topic: str) -> set[str]:
    names: set[str] = set()
    for st in statuses:
        if st['name'] == node:
            value = st['values'].get(f'foreign publishers on {topic}')
            if value:
                names.update(n.strip() for n in value.split(','))
    return names


# --------------------------------------------------------------------------- the monitor process
class Monitor:
    """The ``fault_injector`` process (see the module docstring)."""

    def __init__(self, out: Path, env: Mapping[str, str], plan: Mapping[str, Any] | None = None) -> None:
        self.dir = out
        out.mkdir(parents=True, exist_ok=True)
        args = [PYTHON, str(Path(__file__).resolve()), 'monitor', str(out)]
        if plan is not None:
            (out / 'plan.json').write_text(json.dumps(plan))
            args.append(str(out / 'plan.json'))
        self.log = open(out / 'monitor.log', 'wb')  # noqa: SIM115 - closed in stop()
        self.popen = subprocess.Popen(args, env=dict(env), stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True)

    def _lines(self, name: str) -> list[Any]:
        p = self.dir / name
        if not p.is_file():
            return []
        rows = []
        for line in p.read_text().splitlines():
            with contextlib.suppress(json.JSONDecodeError):  # a line being written
                rows.append(json.loads(line))
        return rows

    def diagnostics(self) -> list[dict[str, Any]]:
        return self._lines('diag.jsonl')

    def injected(self) -> list[dict[str, Any]]:
        return self._lines('injected.jsonl')

    def clock(self) -> list[tuple[float, int]]:
        return [(float(t), int(k)) for t, k in self._lines('clock.jsonl')]

    def step(self) -> int:
        self.ready()  # fails when the monitor died
        c = self.clock()
        return c[-1][1] if c else -1

    def step_at(self, t: float) -> int:
        """Last /clock step the monitor had seen at monotonic time ``t``."""
        best = -1
        for tc, k in self.clock():
            if tc <= t:
                best = k
        return best

    def ready(self) -> bool:
        if self.popen.poll() is not None:
            raise AssertionError(
                f'the monitor exited with {self.popen.returncode}: '
                f'{(self.dir / "monitor.log").read_text(errors="replace")[-2000:]}'
            )
        return (self.dir / 'ready').exists()

    def wait_step(self, k: int, timeout: float = 90.0) -> None:
        """Until the loop's /clock reached step ``k`` (the run is under way)."""
        wait_for(
            lambda: self.step() >= k,
            timeout,
            f'the loop to reach step {k} (monitor in {self.dir})',
            seen=lambda: f'step {self.step()} on /clock',
        )

    def stop(self) -> None:
        """Stopped as the run script stops a node (SIGINT, SIGTERM, SIGKILL)."""
        stop_processes([self.popen])
        self.log.close()


def _patch(buf: bytes, old: bytes, new: bytes) -> bytes:
    assert len(old) == len(new) and buf.count(old) >= 1
    return buf.replace(old, new, 1)


def _build(item: Mapping[str, Any], k: int, road: Any) -> bytes:
    """Raw CDR of one injection at step ``k``."""
    codec = C.CODECS[item['topic']]
    if item.get('values') == 'road':  # the very sample road_profile publishes for step k
        z, w = road.sample(k)
        values: list[float] = [z, w, 0.0]
    else:
        values = [float(v) for v in item['values']]
    buf = codec.encode_values(k, *values)
    if 'replace' in item:
        old, new = item['replace']
        buf = _patch(buf, old.encode(), new.encode())
    if item.get('off_grid'):
        sec, nsec = divmod(k * C.STEP_NS, 1_000_000_000)
        buf = buf[:8] + (nsec + 1).to_bytes(4, 'little') + buf[12:]
    return buf


def monitor_main(out: Path, plan_file: Path | None) -> int:
    # lazy: only the monitor process needs rclpy; the tests import faultkit without it
    import rclpy
    from rclpy.executors import SingleThreadedExecutor  # lazy: see above
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # lazy: see above

    plan: dict[str, Any] = json.loads(plan_file.read_text()) if plan_file else {}
    injections: list[dict[str, Any]] = list(plan.get('injections', []))
    trigger = int(plan.get('trigger', 1 << 62))
    road = None
    if any(i.get('values') == 'road' for i in injections):
        cfg = load(plan['scenario'], plan.get('overrides', {}))
        road = RoadProfile(cfg.road, cfg.n_steps, float(C.STEP_HZ))

    stop = {'now': False}

    def on_signal(*_: object) -> None:
        stop['now'] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    rclpy.init(args=[], signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node('fault_injector')
    diag_fh = open(out / 'diag.jsonl', 'a')  # noqa: SIM115
    clock_fh = open(out / 'clock.jsonl', 'a')  # noqa: SIM115
    inj_fh = open(out / 'injected.jsonl', 'a')  # noqa: SIM115
    pubs = {}
    for topic in sorted({i['topic'] for i in injections}):
        spec = C.topic(topic)
        pubs[topic] = node.create_publisher(spec.msg_class, topic, C.qos_profile(spec.qos_spec))
    state = {'k': -1, 'last_t': 0.0, 'fired': False}
    dec = C.CODECS[C.TOPIC_CLOCK].decode

    def inject(k_now: int) -> None:
        for item in injections:
            pub = pubs[item['topic']]
            k = k_now + int(item['offset'])
            buf = _build(item, k, road)
            pub.publish(buf)
            inj_fh.write(
                json.dumps(
                    {
                        'topic': item['topic'],
                        'step': k,
                        'clock': k_now,
                        'kind': item.get('kind', ''),
                        'subscribers': pub.get_subscription_count(),
                        't': time.monotonic(),
                        'raw': buf.hex(),
                    }
                )
                + '\n'
            )
        inj_fh.flush()

    def on_clock(buf: bytes) -> None:
        k = dec(buf)[0]
        state['k'] = k
        now = time.monotonic()
        if now - state['last_t'] > 0.02:
            state['last_t'] = now
            clock_fh.write(json.dumps([now, k]) + '\n')
            clock_fh.flush()
        # Once the loop is at the trigger step and every receiver (and the recorder) has matched
        # our publishers: a volatile sample sent before the match would never reach it.
        if (
            not state['fired']
            and k >= trigger
            and all(pubs[i['topic']].get_subscription_count() >= int(i.get('subscribers', 1)) for i in injections)
        ):
            state['fired'] = True
            inject(k)

    def on_diag(msg: Any) -> None:
        for st in msg.status:
            level = st.level if isinstance(st.level, int) else int.from_bytes(st.level, 'little')
            diag_fh.write(
                json.dumps(
                    {
                        'name': st.name,
                        'level': level,
                        'message': st.message,
                        'values': {v.key: v.value for v in st.values},
                        't': time.monotonic(),
                    }
                )
                + '\n'
            )
        diag_fh.flush()

    best_effort = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
    node.create_subscription(C.msg_class(C.T_CLOCK), C.TOPIC_CLOCK, on_clock, best_effort, raw=True)
    dspec = C.topic(C.TOPIC_DIAGNOSTICS)
    node.create_subscription(dspec.msg_class, C.TOPIC_DIAGNOSTICS, on_diag, C.qos_profile(dspec.qos_spec))
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    (out / 'ready').write_text('')
    try:
        while not stop['now']:
            ex.spin_once(timeout_sec=0.05)
    finally:
        for fh in (diag_fh, clock_fh, inj_fh):
            fh.close()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def nan() -> float:
    return math.nan


if __name__ == '__main__':
    if len(sys.argv) >= 3 and sys.argv[1] == 'monitor':
        sys.exit(monitor_main(Path(sys.argv[2]), Path(sys.argv[3]) if len(sys.argv) > 3 else None))
    sys.stderr.write('usage: faultkit.py monitor DIR [PLAN.json]\n')
    sys.exit(2)
