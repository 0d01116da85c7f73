"""Graph speed figures for scripts/bench.sh: lockstep steps per second per mode, pacing, the message path."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from rrsa_hil.bag.runfiles import STATS_FILE
from rrsa_hil.config.scenario import load
from rrsa_hil.graph.processes import die_with_parent
from rrsa_hil.graph.run import GraphRun
from rrsa_hil.tools.live_client import LiveClient, LiveClientError
from rrsa_hil.tools.roundtrip import measure_inprocess_us, measure_roundtrip_us
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.envvars import RT_ENV
from rrsa_msgs_py.pacing import STEP_TIMES_FILE
from rrsa_msgs_py.profiling import PROFILE_ENV, PROFILE_TAG


def _log_cpu(logs: Path) -> dict[str, float]:
    """Process name -> CPU seconds (user + system) from the ``[cpu]`` lines the processes leave in their logs."""
    cpu: dict[str, float] = {}
    for log in sorted(logs.glob('*.log')):
        for line in log.read_text(errors='replace').splitlines():
            m = _CPU_LINE.match(line)
            if m:
                cpu[m.group(1)] = float(m.group(2))
    return cpu


def _log_profiles(logs: Path) -> dict[str, dict[str, Any]]:
    """Log name -> the ``[profile]`` JSON its process printed at its end."""
    found: dict[str, dict[str, Any]] = {}
    for log in sorted(logs.glob('*.log')):
        for line in log.read_text(errors='replace').splitlines():
            if line.startswith(PROFILE_TAG):
                found[log.stem] = json.loads(line[len(PROFILE_TAG) :])
    return found


#: Columns of the profile table: kind -> heading.
KINDS = {
    'take': 'take',
    'decode': 'decode',
    'physics': 'physics + node logic',
    'encode': 'encode',
    'publish': 'publish',
    'record': 'recording',
    'loop': 'wait set, timers, loop',
    'dds': 'DDS threads',
}


def profile_rows(profiles: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per node (us per step by kind of :data:`KINDS`), plus per process its loop overhead and
    DDS threads (attributed to the process, first node's row ``process``)."""
    rows: list[dict[str, Any]] = []
    for proc, prof in profiles.items():
        steps = max(int(prof['steps']), 1)
        # Composed: the loop thread steps the nodes ('physics': each node's step, its whole cost there).
        loop_ns = int(prof.get('loop_thread_ns', 0))
        main = loop_ns or prof['main_thread_ns']
        accounted = 0
        for node, ns in prof['nodes'].items():
            row = {'process': proc, 'node': node}
            callback = ns.get('callback', 0)
            inside = ns.get('decode', 0) + ns.get('encode', 0) + ns.get('publish', 0)
            row['take'] = ns.get('take', 0) / steps / 1e3
            row['decode'] = ns.get('decode', 0) / steps / 1e3
            row['encode'] = ns.get('encode', 0) / steps / 1e3
            row['publish'] = ns.get('publish', 0) / steps / 1e3
            row['physics'] = (max(callback - inside, 0) + ns.get('physics', 0)) / steps / 1e3
            row['record'] = ns.get('record', 0) / steps / 1e3
            # Outside the loop callback (publishes at start and from timers, e.g. the road's step driver).
            accounted += ns.get('take', 0) + max(callback, inside) + ns.get('record', 0) + ns.get('physics', 0)
            rows.append(row)
        rest = {
            'process': proc,
            'node': f'({proc}: rest)',
            'loop': max(main - accounted, 0) / steps / 1e3,
            'dds': max(prof['process_ns'] - main, 0) / steps / 1e3,
        }
        if loop_ns:
            # The loop thread's rest (ring, outboxes, pacing); the other threads (main: parameters, timers;
            # recorder; publisher; DDS) under 'DDS threads'.
            rest['node'] = f'({proc}: loop thread rest; other threads)'

        rows.append(rest)
    for row in rows:
        row['total'] = sum(float(row.get(k, 0.0)) for k in KINDS)
    return rows


def profile_markdown(rows: list[dict[str, Any]]) -> str:
    """The README's profile table (us of CPU per step)."""
    head = ['process', 'node', *KINDS.values(), 'total']
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for r in rows:
        cells = [r['process'], r['node'], *(f'{float(r.get(k, 0.0)):.0f}' if r.get(k) else '' for k in KINDS)]
        lines.append('| ' + ' | '.join([*cells, f'{r["total"]:.0f}']) + ' |')
    return '\n'.join(lines)


def profile_figures(duration: float = 5.0) -> dict[str, Any]:
    """The profile table of each mode: ``{mode: {'steps_per_second', 'rows', 'markdown'}}``."""
    out: dict[str, Any] = {}
    for mode, compose in (('processes', None), ('composed', 'all'), ('composed_loop', 'loop')):
        r = graph_run(duration, compose=compose, profile=True)
        rows = profile_rows(r['profiles'])
        out[mode] = {'steps_per_second': round(r['steps_per_second'], 1), 'rows': rows, 'markdown': profile_markdown(rows)}
    return out


_CPU_LINE = re.compile(r'\[cpu\] (\S+) ([0-9.]+) s')


def graph_run(
    duration: float = 10.0,
    compose: str | None = None,
    executor: str | None = None,
    rate: float | None = None,
    profile: bool = False,
) -> dict[str, Any]:
    """One HIL run of iso_b_70 in the given mode: the recorder's stats (steps/s, timing) and CPU per step
    of each process (us), ``ok`` False when it did not complete; with ``profile`` also the step profile
    of every process (``profiles``: process -> the ``[profile]`` JSON of rrsa_msgs_py.profiling)."""
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if profile:
        env[PROFILE_ENV] = '1'
    with tempfile.TemporaryDirectory() as tmp:
        cfg = load('iso_b_70', {'duration': duration})
        out = Path(tmp) / 'run'
        with GraphRun(cfg, out, env=env, quiet=True, compose=compose, executor=executor, rate=rate) as run:
            code, message = run.wait(timeout=max(600.0, duration * 400.0))
        stats = json.loads((out / STATS_FILE).read_text())
        cpu = _log_cpu(out / 'logs')
        profiles = _log_profiles(out / 'logs')
    steps = max(int(stats.get('steps', 0)), 1)
    return {
        'profiles': profiles,
        'ok': code == 0,
        'message': message,
        'steps_per_second': float(stats.get('steps_per_second', 0.0)),
        'realtime_factor': float(stats.get('realtime_factor', 0.0)),
        'timing': stats.get('timing', {}),
        'cpu_us_per_step': {k: round(v / steps * 1e6, 1) for k, v in cpu.items()},
    }


def graph_figures(duration: float = 10.0, paced_duration: float = 30.0) -> dict[str, Any]:
    """The graph's speed keys of scripts/bench.sh (issue 10; README "Speed").

    graph_realtime_factor: a process per node, recorder included (the lab's way);
    graph_composed_realtime_factor: everything in one process (``--compose all``, recorder included);
    graph_composed_loop_realtime_factor: the loop nodes in one process, the recorder in its own;
    graph_events_*: the same runs with ``--executor events``;
    paced_late_fraction, paced_step_p99_us: ``--rate 1.0`` over ``paced_duration`` s in the fastest mode
    (steps complete after their deadline, the release of the next step; wall time per step, p99);
    rclpy_roundtrip_us / rclpy_inprocess_roundtrip_us: the message path's floor between processes and in one.
    """
    out: dict[str, Any] = {}
    runs = {
        'graph': graph_run(duration),
        'graph_composed': graph_run(duration, compose='all'),
        'graph_composed_loop': graph_run(duration, compose='loop'),
        'graph_events': graph_run(duration, executor='events'),
        'graph_composed_events': graph_run(duration, compose='all', executor='events'),
    }
    for key, r in runs.items():
        out[f'{key}_steps_per_second'] = round(r['steps_per_second'], 1)
        out[f'{key}_realtime_factor'] = round(r['realtime_factor'], 3)
        out[f'{key}_run_ok'] = r['ok']
        out[f'{key}_cpu_us_per_step'] = r['cpu_us_per_step']
    out['graph_run_ok'] = runs['graph']['ok']
    if paced_duration > 0:
        # The old paced figures (the paced run of record is paced_figures'): 0 skips them.
        fastest = max(('graph_composed', 'graph_composed_events'), key=lambda k: runs[k]['steps_per_second'])
        executor = 'events' if fastest.endswith('events') else 'waitset'
        paced = graph_run(paced_duration, compose='all', executor=executor, rate=1.0)
        timing = paced['timing']
        out['paced_mode'] = f'--compose all --executor {executor} --rate 1.0'
        out['paced_step_p50_us'] = timing.get('wall_per_step_p50_us')
        out['paced_step_p99_us'] = timing.get('wall_per_step_p99_us')
    out.update(live_overhead(duration, runs['graph']['steps_per_second']))
    rt = measure_roundtrip_us()
    out['rclpy_roundtrip_us'] = rt['median_us']
    out['rclpy_roundtrip_detail'] = rt
    inproc = measure_inprocess_us()
    out['rclpy_inprocess_roundtrip_us'] = inproc['median_us']
    out['rclpy_inprocess_roundtrip_detail'] = inproc
    return out


#: The outside subscriber of the paced run: counts /rrsa/measured messages until killed (SIGTERM),
#: then prints the count.
_SUBSCRIBER = r"""
import signal, rclpy
from rclpy.executors import ExternalShutdownException
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.envvars import RT_ENV
rclpy.init()
node = rclpy.create_node('bench_outside_reader')
spec = C.topic(C.TOPIC_MEASURED)
got = [0]
def on_msg(b):
    got[0] += 1
node.create_subscription(spec.msg_class, spec.name, on_msg, C.qos_profile(spec.qos_spec), raw=True)
try:
    rclpy.spin(node)  # the executor's loop: spin_once per message is too slow for 4 kHz (it backs the loop up)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
print(got[0], flush=True)
"""


def floor_lateness(duration: float, period_s: float = 250e-6) -> np.ndarray:
    """A bare Python loop that sleeps to each release (``period_s``) and does nothing else: the
    lateness (s) of each wake-up past its release, the machine's floor for a paced loop."""
    n = int(duration / period_s)
    late = np.empty(n)
    t0 = time.monotonic() + 0.01
    for k in range(n):
        release = t0 + k * period_s
        left = release - time.monotonic()
        if left > 0:
            time.sleep(left)
        late[k] = time.monotonic() - release
    return late


def lateness_histogram(late_us: np.ndarray, edges: tuple[float, ...] = (0, 50, 100, 250, 500, 1000, 5000, 1e12)) -> str:
    """Text histogram of per-step lateness (us), one line a bin."""
    counts, _ = np.histogram(late_us, bins=np.asarray(edges))
    total = max(int(late_us.size), 1)
    lines = []
    for lo, hi, c in zip(edges[:-1], edges[1:], counts, strict=True):
        label = f'{lo:>6.0f}..{hi:<6.0f} us' if hi < 1e11 else f'{lo:>6.0f}..       us'
        lines.append(f'{label} {c:>8d} {100 * c / total:6.2f} % ' + '#' * int(50 * c / total))
    return '\n'.join(lines)


def paced_figures(duration: float = 60.0, out_dir: Path | None = None, rt: bool = True, prefix: str = 'paced') -> dict[str, Any]:
    """``--rate 1.0 --compose all`` over ``duration`` s of HIL iso_b_70, recorder on with zstd, one
    subscriber in another process on /rrsa/measured for the whole run; and the floor loop after it.

    paced_late_fraction: steps completed after the next step's release; paced_lateness_p99_us: the
    99th percentile of the completion's lateness past its release (us, 0 when early);
    paced_tool_messages: what the outside subscriber received; paced_tool_dropped: the steps of
    /rrsa/measured the loop's publisher thread dropped for it (the two add up to the steps after it
    matched, paced_tool_steps); paced_floor_late_fraction: the bare loop's wake-ups later than one
    period past their release. A text histogram (and a PNG in ``out_dir``) of the per-step lateness.
    ``rt``: with ``--rt`` (SCHED_FIFO, one core, locked memory); the keys start with ``prefix``."""
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if rt:
        env[RT_ENV] = '1'
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        cfg = load('iso_b_70', {'duration': duration})
        run_dir = Path(tmp) / 'run'
        with GraphRun(cfg, run_dir, env=env, quiet=True, compose='all', rate=1.0, compression='zstd') as run:
            # Ends with the bench however the bench ends (a reader of a killed bench once spun for 40 min).
            reader = subprocess.Popen(
                [sys.executable, '-c', _SUBSCRIBER], env=run.env, stdout=subprocess.PIPE, text=True, preexec_fn=die_with_parent()
            )
            code, message = run.wait(timeout=max(600.0, duration * 40.0))
            reader.send_signal(signal.SIGINT)
            got, _ = reader.communicate(timeout=30)
        stats = json.loads((run_dir / STATS_FILE).read_text())
        done = np.load((run_dir / STATS_FILE).with_name(STEP_TIMES_FILE))
    timing = stats.get('timing', {})
    k = np.arange(done.size)
    # Completion past the step's own release (k * DT), us; the step is late past the next release.
    lateness_us = (done - k * C.DT) * 1e6
    lateness_us = lateness_us[np.isfinite(lateness_us)]
    loop = stats.get('loop', {})
    tool = loop.get('topics', {}).get(C.TOPIC_MEASURED, {})
    matched = tool.get('matched_at_step')
    out['paced_rt'] = rt
    out['paced_run_ok'] = code == 0
    out['paced_message'] = message
    out['paced_duration_s'] = duration
    out['paced_late_fraction'] = timing.get('late_fraction')
    out['paced_late_over_period_fraction'] = timing.get('late_over_period_fraction')
    out['paced_lateness_p99_us'] = round(float(np.percentile(np.maximum(lateness_us - C.DT * 1e6, 0.0), 99)), 1)
    out['paced_lateness_max_us'] = timing.get('lateness_max_us')
    out['paced_tool_messages'] = int(got.split()[-1]) if got.split() else -1
    out['paced_tool_dropped'] = tool.get('dropped', -1)
    out['paced_tool_steps'] = int(loop.get('steps', 0)) - matched if matched is not None else 0
    out['paced_loop'] = {k: v for k, v in loop.items() if k != 'topics'}
    out['paced_steps'] = cfg.n_steps
    out['paced_lateness_histogram'] = lateness_histogram(lateness_us)
    floor = floor_lateness(min(duration, 10.0)) * 1e6
    out['paced_floor_late_fraction'] = float(np.mean(floor > C.DT * 1e6))
    out['paced_floor_lateness_p99_us'] = round(float(np.percentile(floor, 99)), 1)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        import matplotlib  # lazy: only the bench's PNG needs it

        matplotlib.use('Agg')
        import matplotlib.pyplot as plt  # lazy: as above

        fig, ax = plt.subplots(figsize=(7, 4))
        bins = [float(b) for b in np.logspace(0, 7, 71)]
        ax.hist(np.clip(lateness_us, 1, None), bins=bins, label='graph step completion')
        ax.hist(np.clip(floor, 1, None), bins=bins, alpha=0.6, label='bare sleep loop (floor)')
        ax.axvline(C.DT * 1e6, color='k', lw=0.8, ls='--', label='next release')
        ax.set_xscale('log')
        ax.set_yscale('log')
        ax.set_xlabel("completion after the step's release [us]")
        ax.set_ylabel('steps')
        ax.legend()
        fig.tight_layout()
        png = out_dir / f'{prefix}_lateness.png'
        fig.savefig(png, dpi=100)
        plt.close(fig)
        out['paced_lateness_png'] = str(png)
    return {prefix + key[len('paced') :]: v for key, v in out.items()}


def _watch(port: int, stop: threading.Event, got: dict[str, int]) -> None:
    """A Foxglove client subscribed to every channel of the live view, reading until ``stop``."""
    try:
        client = LiveClient(f'ws://127.0.0.1:{port}', timeout=60.0)
        client.wait_channels(['/live/tracking'], timeout=60.0)
        client.subscribe(sorted(client.got.channels))
        while not stop.is_set() and client.poll(0.2):
            pass
        got['messages'] = sum(len(m) for m in client.got.messages.values())
        client.close()
    except LiveClientError:
        got['messages'] = -1


def live_overhead(duration: float, base_steps_per_second: float) -> dict[str, Any]:
    """graph_live_overhead: 1 - (steps/s with --live and one client connected) / (steps/s without)."""
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        port = int(sock.getsockname()[1])
    stop = threading.Event()
    got: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as tmp:
        cfg = load('iso_b_70', {'duration': duration})
        watcher = threading.Thread(target=_watch, args=(port, stop, got), daemon=True)
        with GraphRun(cfg, Path(tmp) / 'run', env=env, quiet=True, live_port=port) as run:
            watcher.start()
            code, _ = run.wait(timeout=max(600.0, duration * 400.0))
            stop.set()
            watcher.join(timeout=5.0)
        stats = json.loads((Path(tmp) / 'run' / STATS_FILE).read_text())
    live = float(stats['steps_per_second'])
    return {
        'graph_live_steps_per_second': live,
        'graph_live_overhead': 1.0 - live / base_steps_per_second,
        'graph_live_client_messages': got.get('messages', 0),
        'graph_live_run_ok': code == 0,
    }
