"""The recorder node on the loop's step ring: the same bag as its message-by-message path, completion,
stats, and an overflowed ring ending the recording incomplete with that reason.

Each test builds a real RecorderNode (rclpy, its own ROS domain) in this process. The per-message
path is fed through the node's own subscription callbacks, the ring path by a loop thread writing a
:class:`StepRing` while the node spins (its consumer thread writes the bag, its timer ends it).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy

from rrsa_hil.bag.io import read_messages
from rrsa_hil.bag.repair import repair_bag
from rrsa_hil.nodes.recorder import RecorderNode
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import ExitCode
from rrsa_msgs_py.lockstep import NodeExit
from rrsa_msgs_py.lockstep.ring import RingSpec, StepRing
from rrsa_msgs_py.params import ParameterError

pytestmark = [pytest.mark.ros]

DURATION = 0.5
N = round(DURATION * C.STEP_HZ) + 1
CLOCK_EVERY = 40


@pytest.fixture
def ros(ros_domain: int) -> Iterator[None]:
    yield
    rclpy.try_shutdown()


def _init(out: Path) -> None:
    rclpy.init(
        args=[
            '--ros-args',
            '-p', f'bag:={out / "bag"}',
            '-p', f'duration:={DURATION}',
            '-p', f'stats_file:={out / "stats.json"}',
            '-p', 'mode:=hil',
        ]
    )  # fmt: skip


def _values() -> dict[str, list[list[float]]]:
    rng = np.random.default_rng(26)
    return {t: rng.standard_normal((N, C.CODECS[t].n_values)).tolist() for t in RingSpec.for_mode('hil').topics}


def _spin_until_exit(node: RecorderNode, timeout: float = 60.0) -> int:
    return int(_spin_until_end(node, timeout).code)


def _spin_until_end(node: RecorderNode, timeout: float = 60.0) -> NodeExit:
    """The node's end (its code and its last word, which a composed process prints)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            rclpy.spin_once(node, timeout_sec=0.05)
        except NodeExit as exc:
            return exc
    pytest.fail(f'the recorder did not end within {timeout} s')


def _per_message_run(out: Path, vals: dict[str, list[list[float]]]) -> int:
    _init(out)
    node = RecorderNode()
    cbs = {spec.name: node._callback(spec.name) for spec in C.topics_for_mode('hil')}
    code = -1
    try:
        for k in range(N):
            if k % CLOCK_EVERY == 0:
                cbs[C.TOPIC_CLOCK](C.CODECS[C.TOPIC_CLOCK].encode_values(k))
            for t, rows in vals.items():
                cbs[t](C.CODECS[t].encode_values(k, *rows[k]))
    except NodeExit as exc:  # the last step's message completes the run
        code = int(exc.code)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return code


def _ring_run(out: Path, vals: dict[str, list[list[float]]]) -> tuple[int, StepRing]:
    _init(out)
    ring = StepRing.create(RingSpec.for_mode('hil', capacity=512), on_full='wait')
    node = RecorderNode()  # built as its process builds it, then put on the ring (the composed loop's way)
    node.use_ring(ring)
    assert {sub.topic_name for sub, _cb in node._fast} == {t.name for t in C.topics_for_mode('hil', per_step=False)}
    clock = node._ring_post(C.TOPIC_CLOCK)
    puts = [(ring.putter(ring.topic_id(t)), rows) for t, rows in vals.items()]

    def loop() -> None:
        ring.mark_start(time.monotonic())
        for k in range(N):
            if k % CLOCK_EVERY == 0:
                clock(C.CODECS[C.TOPIC_CLOCK].encode_values(k))
            for put, rows in puts:
                put(k, *rows[k])
            ring.commit(k, time.monotonic())
        ring.close_writer()

    th = threading.Thread(target=loop)
    th.start()
    try:
        code = _spin_until_exit(node)
    finally:
        th.join(30)
        node.destroy_node()
        rclpy.try_shutdown()
    return code, ring


def test_the_recorder_on_the_ring_writes_the_bag_of_its_per_message_path_and_ends_complete(ros: None, tmp_path: Path) -> None:
    vals = _values()
    assert _per_message_run(tmp_path / 'split', vals) == ExitCode.OK
    code, ring = _ring_run(tmp_path / 'ring', vals)
    assert code == ExitCode.OK
    a = read_messages(tmp_path / 'split' / 'bag', raw=True)
    b = read_messages(tmp_path / 'ring' / 'bag', raw=True)
    for spec in C.topics_for_mode('hil', per_step=True):
        assert len(b[spec.name]) == N, spec.name
        assert b[spec.name] == a[spec.name], spec.name
    assert b[C.TOPIC_CLOCK] == a[C.TOPIC_CLOCK] and len(b[C.TOPIC_CLOCK]) == len(range(0, N, CLOCK_EVERY))
    # The recorder's closing diagnostics (the last; spun, it also took its own periodic status): its
    # timing and "run complete", at the last step.
    t_last, last = b[C.TOPIC_DIAGNOSTICS][-1]
    assert t_last == (N - 1) * C.STEP_NS and b'run complete' in last
    stats: dict[str, Any] = json.loads((tmp_path / 'ring' / 'stats.json').read_text())
    assert stats['steps'] == N and stats['exit_code'] == 0 and stats['duplicate_steps'] == 0
    assert stats['timing']['steps'] == N  # every step timed from the ring's commit times
    assert stats['ring']['steps_written'] == N and stats['ring']['overflowed'] is False
    assert ring.reader_closed  # the recorder told the loop it takes no more
    ring.close()


def test_an_overflowed_ring_ends_the_recording_failed_with_every_step_before_the_overflow_in_the_bag(
    ros: None, tmp_path: Path
) -> None:
    ring = StepRing.create(RingSpec.for_mode('hil', capacity=64), on_full='overflow')
    vals = _values()
    for k in range(100):  # a paced loop that outran a recorder not reading yet
        for t, rows in vals.items():
            ring.put(ring.topic_id(t), k, *rows[k])
        ring.commit(k, time.monotonic())
    ring.close_writer()
    assert ring.overflow_step == 64 and ring.dropped_steps == 36
    _init(tmp_path)
    node = RecorderNode(ring=ring)
    try:
        end = _spin_until_end(node)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    assert end.code == ExitCode.FAILED
    # The composed process's last line (and so the run script's summary) gives the reason, not only the code.
    assert (
        end.message
        == 'the loop outran the recorder: its ring overflowed at step 64 (36 steps not recorded); the bag ends before that step'
    )
    b = read_messages(tmp_path / 'bag', raw=True)
    for t, rows in vals.items():
        assert b[t] == [(k * C.STEP_NS, C.CODECS[t].encode_values(k, *rows[k])) for k in range(64)], t
    stats = json.loads((tmp_path / 'stats.json').read_text())
    assert stats['exit_code'] == int(ExitCode.FAILED) and stats['steps'] == 64
    assert stats['ring']['overflow_step'] == 64 and stats['ring']['dropped_steps'] == 36
    ring.close()


def test_a_ring_of_another_mode_is_refused_in_one_line(ros: None, tmp_path: Path) -> None:
    ring = StepRing.create(RingSpec.for_mode('vehicle', capacity=8))
    _init(tmp_path)
    with pytest.raises(ParameterError, match='the ring holds .*mode hil records'):
        RecorderNode(ring=ring)
    rclpy.try_shutdown()
    ring.close()


def test_a_recorder_process_on_a_shared_ring_records_every_step_and_exits_0(ros_env: dict[str, str], tmp_path: Path) -> None:
    # --compose loop: the loop's process owns the ring in shared memory, the recorder (its own process,
    # started as the run starts it) attaches by name and writes the bag.
    vals = _values()
    ring = StepRing.create(RingSpec.for_mode('hil', capacity=256), shared=True, on_full='wait', wait_timeout_s=60.0)
    exe = Path(sys.executable).parent / 'recorder'
    cmd = [str(exe) if exe.exists() else sys.executable, *([] if exe.exists() else ['-m', 'rrsa_hil.nodes.recorder'])]
    proc = subprocess.Popen(
        [
            *cmd,
            '--ros-args',
            '-p',
            f'bag:={tmp_path / "bag"}',
            '-p',
            f'duration:={DURATION}',
            '-p',
            f'stats_file:={tmp_path / "stats.json"}',
            '-p',
            f'ring:={ring.name}',
        ],  # fmt: skip
        env=ros_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        ring.mark_start(time.monotonic())
        for k in range(N):  # waits on the full ring until the recorder process has attached and taken
            for t, rows in vals.items():
                ring.put(ring.topic_id(t), k, *rows[k])
            ring.commit(k, time.monotonic())
        ring.close_writer()
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    assert ring.reader_closed and ring.released == N
    b = read_messages(tmp_path / 'bag', raw=True)
    for t, rows in vals.items():
        assert b[t] == [(k * C.STEP_NS, C.CODECS[t].encode_values(k, *rows[k])) for k in range(N)], t
    stats = json.loads((tmp_path / 'stats.json').read_text())
    assert stats['exit_code'] == 0 and stats['steps'] == N and stats['ring']['waits'] > 0
    name = ring.name
    ring.close()
    assert name is not None and not Path('/dev/shm', name).exists()


def test_a_recorder_stopped_mid_run_writes_every_committed_step_and_closes_the_bag(ros: None, tmp_path: Path) -> None:
    # Ctrl-C / a trip of the loop: the loop stops committing, the recorder is destroyed as run_nodes
    # destroys it: every step the loop committed is in the bag, which is closed (metadata.yaml, summary).
    vals = _values()
    ring = StepRing.create(RingSpec.for_mode('hil', capacity=4096), on_full='wait')
    _init(tmp_path)
    node = RecorderNode()
    node.use_ring(ring)
    for k in range(1234):
        for t, rows in vals.items():
            ring.put(ring.topic_id(t), k, *rows[k])
        ring.commit(k, time.monotonic())
    node.destroy_node()
    rclpy.try_shutdown()
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file()
    b = read_messages(tmp_path / 'bag', raw=True)
    for t, rows in vals.items():
        assert b[t] == [(k * C.STEP_NS, C.CODECS[t].encode_values(k, *rows[k])) for k in range(1234)], t
    assert ring.reader_closed and ring.released == 1234
    ring.close()


def test_a_full_disk_under_the_ring_consumer_ends_the_recorder_disk_full_with_a_repairable_bag(
    ros: None, tmpfs: Path, tmp_path: Path
) -> None:
    n = 200_001  # 50 s of steps: ~16 MB of zstd chunks, more than the 20 MB tmpfs holds with the filler
    (tmpfs / 'filler').write_bytes(bytes(12 * 1024 * 1024))
    ring = StepRing.create(RingSpec.for_mode('hil', capacity=8192), on_full='wait', wait_timeout_s=5.0)
    rclpy.init(args=['--ros-args', '-p', f'bag:={tmpfs / "bag"}', '-p', f'duration:={(n - 1) / C.STEP_HZ}'])
    node = RecorderNode()
    node.use_ring(ring)
    rng = np.random.default_rng(4)  # noise: zstd cannot shrink it much
    block = {t: rng.standard_normal((4096, C.CODECS[t].n_values)).tolist() for t in ring.topics}
    stop = threading.Event()

    def loop() -> None:
        try:
            for k in range(n):
                if stop.is_set():
                    return
                for t, rows in block.items():
                    ring.put(ring.topic_id(t), k, *rows[k % 4096])
                ring.commit(k, time.monotonic())
        except Exception:  # noqa: BLE001, S110 - RingClosed once the recorder has gone: the loop stops
            pass

    th = threading.Thread(target=loop)
    th.start()
    try:
        code = _spin_until_exit(node, timeout=120)
    finally:
        stop.set()
        th.join(30)
        node.destroy_node()
        rclpy.try_shutdown()
    assert code == ExitCode.DISK_FULL
    assert not (tmpfs / 'bag' / 'metadata.yaml').exists()  # abandoned at its last checkpoint
    (tmpfs / 'filler').unlink()
    rep = repair_bag(tmpfs / 'bag')
    b = read_messages(tmpfs / 'bag', raw=True)
    kept = len(b[C.TOPIC_ROAD])
    assert 1000 < kept < n, rep
    for t, rows in block.items():
        assert b[t][:kept] == [(k * C.STEP_NS, C.CODECS[t].encode_values(k, *rows[k % 4096])) for k in range(kept)], t
    ring.close()


def test_a_message_recorded_from_another_thread_on_the_ring_lands_at_its_log_time(ros: None, tmp_path: Path) -> None:
    # The loop's /parameter_events of a change, logged at the step the change took effect, from the
    # main thread while the consumer thread writes: queued, never written past the consumer.
    vals = _values()
    ring = StepRing.create(RingSpec.for_mode('hil', capacity=512), on_full='wait')
    _init(tmp_path)
    node = RecorderNode()
    node.use_ring(ring)
    event = b'\x00\x01\x00\x00' + bytes(range(60))  # bytes as the bag keeps them, whatever they say

    def loop() -> None:
        for k in range(N):
            for t, rows in vals.items():
                ring.put(ring.topic_id(t), k, *rows[k])
            ring.commit(k, time.monotonic())
            if k == 1000:
                node.record(C.TOPIC_PARAMETER_EVENTS, 700 * C.STEP_NS, event)
        ring.close_writer()

    th = threading.Thread(target=loop)
    th.start()
    try:
        code = _spin_until_exit(node)
    finally:
        th.join(30)
        node.destroy_node()
        rclpy.try_shutdown()
    assert code == ExitCode.OK
    b = read_messages(tmp_path / 'bag', raw=True)
    assert b[C.TOPIC_PARAMETER_EVENTS] == [(700 * C.STEP_NS, event)]
    assert all(len(b[t]) == N for t in vals)
    ring.close()
