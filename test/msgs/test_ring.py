"""The step ring: one writer, one reader, every step delivered once; a full ring waits or overflows, never silently."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.lockstep.ring import (
    RingClosed,
    RingError,
    RingSpec,
    RingStopped,
    RingTimeout,
    StepRing,
    ring_topics,
)

SPEC = RingSpec(('/a', '/road', '/c'), (3, 2, 1), capacity=64)
ROAD = 1
AHEAD = 5


def value(k: int, tid: int, j: int) -> float:
    """What the writer puts: a function of (step, topic, field) the reader can check."""
    return k * 1000.0 + tid * 10.0 + j + 0.25


def absent(k: int, tid: int) -> bool:
    """Topics missing at some steps (a node that ended early), deterministically."""
    return tid == 2 and k % 7 == 3


def write_steps(ring: StepRing, n: int) -> None:
    """The loop: the road sample AHEAD steps ahead of its step, the others at the step, then commit."""
    nf = ring.spec.nfields
    for k in range(min(AHEAD, n)):
        ring.put(ROAD, k, *(value(k, ROAD, j) for j in range(nf[ROAD])))
    for k in range(n):
        if k + AHEAD < n:
            ring.put(ROAD, k + AHEAD, *(value(k + AHEAD, ROAD, j) for j in range(nf[ROAD])))
        for tid in (0, 2):
            if not absent(k, tid):
                ring.put(tid, k, *(value(k, tid, j) for j in range(nf[tid])))
        ring.commit(k, float(k))
    ring.close_writer()


def read_steps(ring: StepRing, seen: list[int], rng: np.random.Generator, deadline_s: float = 60.0) -> None:
    """The recorder: batches of random sizes, every value checked, each step recorded once."""
    t0 = time.monotonic()
    while not ring.drained and time.monotonic() - t0 < deadline_s:
        b = ring.take(int(rng.integers(1, 40)))
        if b is None:
            time.sleep(0.0005)
            continue
        for i, k in enumerate(b.ks.tolist()):
            for tid, nf in enumerate(ring.spec.nfields):
                want = not absent(k, tid)
                assert bool(b.present[i, tid]) == want, (k, tid)
                if want:
                    assert b.values[tid][i].tolist() == [value(k, tid, j) for j in range(nf)], (k, tid)
            assert b.wall[i] == float(k)
            seen.append(k)
        ring.release(b.n)


def test_a_writer_and_a_reader_thread_deliver_every_step_exactly_once_with_its_values() -> None:
    n = 40 * SPEC.capacity  # many wraps of a small ring: the writer waits for the reader often
    ring = StepRing.create(SPEC, on_full='wait')
    seen: list[int] = []
    errors: list[BaseException] = []

    def reader() -> None:
        try:
            read_steps(ring, seen, np.random.default_rng(3))
        except BaseException as exc:  # noqa: BLE001 - reported by the main thread
            errors.append(exc)

    th = threading.Thread(target=reader)
    th.start()
    write_steps(ring, n)
    th.join(60)
    assert not errors, errors
    assert seen == list(range(n))
    assert ring.committed == ring.released == n and not ring.overflowed and ring.dropped_steps == 0
    assert ring.waits > 0  # the ring was full at times, and the writer waited instead of losing steps
    ring.close()


def test_a_full_ring_makes_the_writer_wait_until_the_reader_releases() -> None:
    spec = RingSpec(('/a',), (1,), capacity=8)
    ring = StepRing.create(spec, on_full='wait')
    for k in range(8):
        assert ring.put(0, k, float(k)) and ring.commit(k)
    done = threading.Event()

    def writer() -> None:
        ring.put(0, 8, 8.0)
        ring.commit(8)
        done.set()

    th = threading.Thread(target=writer)
    th.start()
    assert not done.wait(0.3), 'the writer overwrote a slot the reader had not released'
    assert ring.committed == 8
    b = ring.take(1)
    assert b is not None and b.k0 == 0 and b.values[0][0, 0] == 0.0
    del b
    ring.release(1)
    assert done.wait(10)
    th.join()
    assert ring.committed == 9 and ring.waits == 1 and ring.wait_s >= 0.25
    b = ring.take()
    assert b is not None and b.k0 == 1 and b.n == 7  # up to the wrap
    assert b.values[0][:, 0].tolist() == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]
    ring.release(b.n)
    b = ring.take()
    assert b is not None and b.k0 == 8 and b.n == 1 and b.values[0][0, 0] == 8.0
    del b
    ring.close()


def test_a_wait_on_a_full_ring_ends_on_stop_on_timeout_and_when_the_reader_has_gone() -> None:
    spec = RingSpec(('/a',), (1,), capacity=2)
    stop = threading.Event()
    ring = StepRing.create(spec, on_full='wait', wait_timeout_s=30.0, should_stop=stop.is_set)
    ring.commit(0)
    ring.commit(1)
    threading.Timer(0.1, stop.set).start()
    t0 = time.monotonic()
    with pytest.raises(RingStopped, match='step 2'):
        ring.put(0, 2, 1.0)
    assert time.monotonic() - t0 < 5.0
    ring.should_stop = None
    ring.wait_timeout_s = 0.05
    with pytest.raises(RingTimeout, match='ring full at step 2'):
        ring.commit(2)
    ring.close_reader()
    with pytest.raises(RingClosed, match='reader has gone'):
        ring.commit(2)
    assert ring.waits == 3
    ring.close()


def test_a_paced_ring_that_fills_latches_overflowed_and_counts_every_dropped_step() -> None:
    spec = RingSpec(('/a', '/b'), (1, 2), capacity=8)
    ring = StepRing.create(spec, on_full='overflow')
    ok = []
    for k in range(20):
        ok.append(ring.put(0, k, float(k)) & ring.put(1, k, 1.0, 2.0) & ring.commit(k))
        if k == 10:
            b = ring.take()
            assert b is not None
            ring.release(b.n)  # room again: a latched overflow stays (the bag would have a gap)
    assert ok == [True] * 8 + [False] * 12
    assert ring.overflowed and ring.overflow_step == 8
    assert ring.dropped_steps == 12 and ring.dropped == {'/a': 12, '/b': 12}
    assert ring.waits == 0  # never waited: a paced loop keeps its clock
    assert ring.committed == 8
    st = ring.stats()
    assert st['overflowed'] and st['overflow_step'] == 8 and st['dropped_steps'] == 12
    ring.close()


def test_a_road_sample_put_ahead_past_a_full_ring_is_the_overflow_step() -> None:
    spec = RingSpec(('/road', '/a'), (1, 1), capacity=8)
    ring = StepRing.create(spec, on_full='overflow')
    for k in range(AHEAD):
        ring.put(0, k, float(k))
    committed = []
    for k in range(10):
        ring.put(0, k + AHEAD, float(k + AHEAD))
        ring.put(1, k, float(k))
        if ring.commit(k):
            committed.append(k)
    assert ring.overflow_step == 8  # road of step 8, put at step 3
    assert committed == list(range(8))
    b = ring.take()
    assert b is not None and b.present.all() and b.values[0][:, 0].tolist() == [float(k) for k in range(8)]
    del b
    ring.close()


def test_the_writer_refuses_steps_out_of_order_and_the_reader_a_release_beyond_what_was_taken() -> None:
    ring = StepRing.create(SPEC)
    with pytest.raises(RingError, match='expected step 0'):
        ring.commit(1)
    ring.commit(0)
    with pytest.raises(RingError, match='already committed'):
        ring.put(0, 0, 1.0, 2.0, 3.0)
    with pytest.raises(RingError, match='release of 2'):
        ring.release(2)
    with pytest.raises(RingError, match='no topic'):
        ring.topic_id('/nope')
    with pytest.raises(RingError, match='distinct'):
        RingSpec(('/a', '/a'), (1, 1))
    ring.close()


def test_a_ring_of_a_mode_holds_its_per_step_topics_with_their_codec_fields() -> None:
    for mode in C.MODES:
        spec = RingSpec.for_mode(mode)
        assert set(spec.topics) == {t.name for t in C.topics_for_mode(mode, per_step=True)}
        assert spec.nfields == tuple(C.CODECS[t].n_values for t in spec.topics)
        assert spec.topics == ring_topics(mode)
    assert ring_topics('hil')[:3] == (C.TOPIC_ROAD, C.TOPIC_REFERENCE, C.TOPIC_MEASURED)


WRITER = textwrap.dedent(
    """
    import sys
    from rrsa_msgs_py.lockstep.ring import StepRing
    sys.path.insert(0, sys.argv[3])
    from test_ring import write_steps
    ring = StepRing.attach(sys.argv[1], on_full='wait', wait_timeout_s=60.0)
    write_steps(ring, int(sys.argv[2]))
    ring.close()
    print('written', flush=True)
    """
)


def test_a_shared_ring_carries_every_step_from_a_writer_process_and_the_creator_unlinks_it() -> None:
    n = 30 * SPEC.capacity
    ring = StepRing.create(SPEC, shared=True, on_full='wait')
    name = ring.name
    assert name is not None and Path('/dev/shm', name).exists()
    proc = subprocess.Popen(
        [sys.executable, '-c', WRITER, name, str(n), str(Path(__file__).parent)], stdout=subprocess.PIPE, text=True
    )
    seen: list[int] = []
    try:
        read_steps(ring, seen, np.random.default_rng(5))
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0 and 'written' in out
    assert seen == list(range(n))
    assert ring.waits > 0  # counted in the shared header by the other process
    assert Path('/dev/shm', name).exists()  # the writer's exit left the creator's segment alone
    ring.close()
    assert not Path('/dev/shm', name).exists()
    with pytest.raises(RingError, match='no shared-memory ring'):
        StepRing.attach(name)


def _frame(topics: tuple[str, ...]) -> tuple[dict[str, tuple[int, int]], int]:
    """A flat frame like the loop's: /clock first, then every topic's fields (spans), its width."""
    spans, at = {}, 0
    for t in (C.TOPIC_CLOCK, *topics):
        n = C.CODECS[t].n_values
        spans[t] = (at, at + n)
        at += n
    return spans, at


@pytest.mark.parametrize('layout', ['frame', 'packed'])
def test_a_frame_writer_puts_every_topic_of_a_step_at_once_as_put_would(layout: str) -> None:
    topics = ring_topics('hil')
    spans, width = _frame(topics)
    spec = RingSpec.for_frame(topics, spans, width, capacity=16) if layout == 'frame' else RingSpec.for_mode('hil', 16)
    ring = StepRing.create(spec, on_full='wait')
    ids = [(ring.topic_id(t), *spans[t]) for t in topics]
    write = ring.frame_writer(ids)
    rng = np.random.default_rng(11)
    frames = rng.standard_normal((40, width)).tolist()
    got: dict[str, list[list[float]]] = {t: [] for t in topics}
    for k in range(40):
        assert write(k, frames[k])
        ring.commit(k)
        b = ring.take()
        assert b is not None and b.present.all()
        for t in topics:
            got[t].extend(b.values[ring.topic_id(t)].tolist())
        n = b.n
        del b
        ring.release(n)
    for t in topics:
        a, z = spans[t]
        assert got[t] == [f[a:z] for f in frames], t
    ring.close()


def test_a_frame_writer_on_a_full_paced_ring_drops_the_step_and_counts_it_per_topic() -> None:
    topics = ring_topics('vehicle')
    spans, width = _frame(topics)
    ring = StepRing.create(RingSpec.for_frame(topics, spans, width, capacity=4), on_full='overflow')
    write = ring.frame_writer([(ring.topic_id(t), *spans[t]) for t in topics])
    ok = [write(k, [float(k)] * width) & ring.commit(k) for k in range(6)]
    assert ok == [True] * 4 + [False] * 2
    assert ring.overflow_step == 4 and ring.dropped == dict.fromkeys(topics, 2) and ring.dropped_steps == 2
    ring.close()


def test_a_frame_layout_with_overlapping_topics_is_refused() -> None:
    with pytest.raises(RingError, match='must not overlap'):
        RingSpec(('/a', '/b'), (3, 3), 8, (0, 2), 6)
    with pytest.raises(RingError, match='span of 2 values'):
        RingSpec.for_frame((C.TOPIC_MEASURED,), {C.TOPIC_MEASURED: (0, 2)}, 4)


def test_closing_a_shared_ring_unlinks_it_even_while_a_batch_view_is_alive() -> None:
    ring = StepRing.create(SPEC, shared=True)
    name = ring.name
    ring.commit(0)
    batch = ring.take()
    assert batch is not None
    ring.close()  # the recorder still holds a batch (an abandoned consumer): the name goes anyway
    assert name is not None and not Path('/dev/shm', name).exists()
    del batch
