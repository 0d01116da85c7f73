"""The bag off the loop: a run's steps through the step ring and the recorder's consumer thread give the
very bag the message-by-message recorder path writes (every per-step message's bytes and log time),
readable by ``rrsa analyze`` and repairable after a cut.

The run is the in-process engine's 1 s HIL run (iso_b_70), its signals put into the ring by a loop
thread the way the composed loop does (every topic of a step, then commit), /clock and /bench/damping
posted as the ROS messages they still are.
"""

from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from rrsa_hil.bag.io import BagWriter, read_messages
from rrsa_hil.bag.layout import FIELDS
from rrsa_hil.bag.mcap_check import check_mcap, mcap_files
from rrsa_hil.bag.reader import read_run
from rrsa_hil.bag.ring_writer import RingConsumer
from rrsa_hil.cli.main import main as rrsa_main
from rrsa_hil.config.scenario import load
from rrsa_hil.sim.engine import run as engine_run
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.lockstep.ring import RingSpec, StepRing

DURATION = 1.0
CHUNK = 256 * 1024
#: Bytes of the schema and channel records in the first chunk (the message definitions of 14 topics).
SCHEMA_BYTES = 32 * 1024
CLOCK_EVERY = 40  # /clock at 100 Hz, as the step driver publishes it by default


def _values(n: int) -> dict[str, np.ndarray]:
    """Per ring topic, the engine run's values (n, nfields) in codec field order (0.0 where no signal)."""
    sig = engine_run(load('iso_b_70', {'duration': DURATION})).signals
    assert len(sig['acc_s']) == n
    out = {}
    for t in RingSpec.for_mode('hil').topics:
        names = FIELDS.get(t, (None,) * C.CODECS[t].n_values)
        out[t] = np.column_stack([np.asarray(sig[s], dtype=np.float64) if s in sig else np.zeros(n) for s in names])
    return out


def _params(bag: Path) -> None:
    (bag / 'rrsa_params.yaml').write_text(
        yaml.safe_dump({'recorder': {'ros__parameters': {'duration': DURATION, 'mode': 'hil'}}})
    )


def _writer(bag: Path) -> BagWriter:
    w = BagWriter(bag, 'mcap', chunk_size=CHUNK, flush_interval=0.25, compression='zstd')
    for spec in C.topics_for_mode('hil'):
        w.add_topic(spec.name, spec.type_name)
    return w


def _damping(k: int) -> bytes:
    return C.CODECS[C.TOPIC_DAMPING].encode(k, damping=1200.0, step=float(k), previous=1000.0 if k else 1200.0)


def _per_message_bag(bag: Path, vals: dict[str, np.ndarray], n: int) -> Path:
    """Today's path: each message written as it arrives (write_raw at its stamp), step by step."""
    w = _writer(bag)
    topics = list(vals)
    rows = {t: vals[t].tolist() for t in topics}
    for k in range(n):
        if k % CLOCK_EVERY == 0:
            w.write_raw(C.TOPIC_CLOCK, k * C.STEP_NS, C.CODECS[C.TOPIC_CLOCK].encode_values(k))
        if k in (0, 2000):
            w.write_raw(C.TOPIC_DAMPING, k * C.STEP_NS, _damping(k))
        for t in topics:
            w.write_raw(t, k * C.STEP_NS, C.CODECS[t].encode_values(k, *rows[t][k]))
    w.close()
    _params(bag)
    return bag


def _ring_bag(
    bag: Path, vals: dict[str, np.ndarray], n: int, capacity: int = 1024, post_from_loop: bool = True
) -> tuple[Path, dict[str, Any]]:
    """The ring's path: a loop thread puts and commits, the consumer thread writes. /clock and
    /bench/damping are posted as the recorder's ROS callbacks do: by the loop thread before it commits
    their step (a message that reached the recorder before its step was written), or by the main thread
    at its own pace (``post_from_loop=False``: whenever it gets the GIL)."""
    ring = StepRing.create(RingSpec.for_mode('hil', capacity), on_full='wait')
    w = _writer(bag)
    cons = RingConsumer(ring, w, checkpoint_s=0.25)
    cons.start()
    puts = [(ring.putter(ring.topic_id(t)), vals[t].tolist()) for t in ring.topics]

    def post(k: int) -> None:
        if k % CLOCK_EVERY == 0:
            cons.post(C.TOPIC_CLOCK, k * C.STEP_NS, C.CODECS[C.TOPIC_CLOCK].encode_values(k))
        if k in (0, 2000):
            cons.post(C.TOPIC_DAMPING, k * C.STEP_NS, _damping(k))

    def loop() -> None:
        for k in range(n):
            if post_from_loop:
                post(k)
            for put, rows in puts:
                put(k, *rows[k])
            ring.commit(k, time.monotonic())
        ring.close_writer()

    th = threading.Thread(target=loop)
    th.start()
    if not post_from_loop:
        for k in range(n):  # the executor thread: the ROS messages, concurrently with the loop
            post(k)
    th.join(120)
    t0 = time.monotonic()
    while not ring.drained and time.monotonic() - t0 < 120:
        time.sleep(0.01)
    cons.stop()
    assert cons.error is None
    stats = {**ring.stats(), **cons.stats()}
    w.close()
    ring.close()
    _params(bag)
    return bag, stats


@pytest.fixture(scope='module')
def bags(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict[str, Any]]:
    n = round(DURATION * C.STEP_HZ) + 1
    vals = _values(n)
    d = tmp_path_factory.mktemp('ringbag')
    ring_bag, stats = _ring_bag(d / 'ring', vals, n)
    return _per_message_bag(d / 'split', vals, n), ring_bag, stats


def test_the_ring_path_writes_every_message_of_every_topic_with_the_same_bytes_and_log_time(
    bags: tuple[Path, Path, dict[str, Any]],
) -> None:
    split, ring, stats = bags
    a, b = read_messages(split, raw=True), read_messages(ring, raw=True)
    assert set(a) == set(b)
    n = round(DURATION * C.STEP_HZ) + 1
    for spec in C.topics_for_mode('hil', per_step=True):
        assert len(b[spec.name]) == n, spec.name
        assert b[spec.name] == a[spec.name], spec.name  # (log time, CDR bytes) message for message
    assert b[C.TOPIC_CLOCK] == a[C.TOPIC_CLOCK] and len(b[C.TOPIC_CLOCK]) == len(range(0, n, CLOCK_EVERY))
    assert b[C.TOPIC_DAMPING] == a[C.TOPIC_DAMPING] and len(b[C.TOPIC_DAMPING]) == 2
    assert stats['steps_written'] == n and stats['queued_written'] == len(b[C.TOPIC_CLOCK]) + 2
    assert not stats['overflowed'] and stats['committed'] == stats['released'] == n


def test_ros_messages_posted_from_another_thread_meanwhile_are_all_in_the_bag_at_their_log_times(tmp_path: Path) -> None:
    n = 4001
    vals = {t: np.random.default_rng(1).standard_normal((n, C.CODECS[t].n_values)) for t in RingSpec.for_mode('hil').topics}
    bag, stats = _ring_bag(tmp_path / 'bag', vals, n, capacity=256, post_from_loop=False)
    got = read_messages(bag, raw=True)
    assert got[C.TOPIC_CLOCK] == [(k * C.STEP_NS, C.CODECS[C.TOPIC_CLOCK].encode_values(k)) for k in range(0, n, CLOCK_EVERY)]
    assert got[C.TOPIC_DAMPING] == [(k * C.STEP_NS, _damping(k)) for k in (0, 2000)]
    assert all(len(got[t]) == n for t in vals)
    assert stats['waits'] > 0  # a small ring: the loop waited for the consumer, and no step was lost


def test_the_ring_bag_is_in_log_time_order_in_whole_crc_checked_chunks_of_the_writers_size(
    bags: tuple[Path, Path, dict[str, Any]],
) -> None:
    split, ring, _stats = bags

    sizes = {}
    for name, bag in (('split', split), ('ring', ring)):
        (mcap,) = mcap_files(bag)
        c = check_mcap(mcap)
        assert c.ok, c
        with mcap.open('rb') as fh:
            summary = make_reader(fh).get_summary()
            assert summary is not None
            sizes[name] = [ci.uncompressed_size for ci in summary.chunk_indexes]
        with mcap.open('rb') as fh:
            times = [r.log_time for r in StreamReader(fh).records if isinstance(r, Message)]  # file order
        assert times == sorted(times), name  # the file itself is in log-time order, /clock and damping included
    assert len(sizes['ring']) >= 8
    # Chunks of the writer's size as message by message (the first carries the schemas too): a batch
    # is cut to fill a chunk, not to overrun it.
    assert max(sizes['ring'][1:]) <= CHUNK, sizes['ring']
    assert sizes['ring'][0] <= CHUNK + SCHEMA_BYTES, sizes['ring']
    assert sum(sizes['ring']) == sum(sizes['split'])  # the same records, cut elsewhere (checkpoints go by the clock)


def test_the_ring_bag_analyses_to_the_same_metrics_as_the_per_message_bag(
    bags: tuple[Path, Path, dict[str, Any]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    split, ring, _stats = bags
    got = {}
    for name, bag in (('split', split), ('ring', ring)):
        js = tmp_path / f'{name}.json'
        assert rrsa_main(['analyze', str(bag), '--json', str(js)]) == 0, capsys.readouterr().err
        got[name] = json.loads(js.read_text())
    assert got['ring']['steps'] == round(DURATION * C.STEP_HZ) + 1 and got['ring']['complete'] is True
    assert got['ring'] == got['split']
    np.testing.assert_array_equal(read_run(ring).signals['theta_out'], read_run(split).signals['theta_out'])


def test_a_cut_ring_bag_is_repaired_to_its_last_whole_chunk_and_analyses_as_incomplete(
    bags: tuple[Path, Path, dict[str, Any]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _split, ring, _stats = bags
    bag = tmp_path / 'bag'
    shutil.copytree(ring, bag)
    (mcap,) = mcap_files(bag)
    cut = mcap.stat().st_size // 2
    with mcap.open('r+b') as fh:
        fh.truncate(cut)
    assert rrsa_main(['bag', 'repair', str(bag)]) == 0
    out = capsys.readouterr().out
    assert 'steps kept' in out and f'cut at byte {cut}' in out
    js = tmp_path / 'm.json'
    assert rrsa_main(['analyze', str(bag), '--json', str(js)]) == 0, capsys.readouterr().err
    m = json.loads(js.read_text())
    n = round(DURATION * C.STEP_HZ) + 1
    assert m['complete'] is False and 0.3 * n < m['steps'] < 0.6 * n
    kept = read_messages(bag, raw=True)
    whole = read_messages(ring, raw=True)
    for spec in C.topics_for_mode('hil', per_step=True):
        rows = kept[spec.name]
        assert rows == whole[spec.name][: len(rows)], spec.name  # a prefix of the run, nothing altered


def test_topics_absent_at_some_steps_are_left_out_and_the_rest_is_the_per_message_bag(tmp_path: Path) -> None:
    # A trip: the bench's topics end at step 1500 while the others go on; the power monitor misses
    # every 7th step besides (absent values are never written, stale slot contents never leak).
    n = 2001
    topics = RingSpec.for_mode('hil').topics
    rng = np.random.default_rng(9)
    vals = {t: rng.standard_normal((n, C.CODECS[t].n_values)).tolist() for t in topics}
    bench = {C.TOPIC_MEASURED, C.TOPIC_LOAD_CELL, C.TOPIC_KOLLMORGEN_CURRENT, C.TOPIC_RRSA_CURRENT}

    def present(t: str, k: int) -> bool:
        return not (t in bench and k >= 1500) and not (t == C.TOPIC_POWER_ELEC and k % 7 == 3)

    w = _writer(tmp_path / 'split')
    for k in range(n):
        for t in topics:
            if present(t, k):
                w.write_raw(t, k * C.STEP_NS, C.CODECS[t].encode_values(k, *vals[t][k]))
    w.close()
    ring = StepRing.create(RingSpec.for_mode('hil', 128), on_full='wait')  # wraps many times: stale slots
    w = _writer(tmp_path / 'ring')
    cons = RingConsumer(ring, w)
    cons.start()
    for k in range(n):
        for t in topics:
            if present(t, k):
                ring.put(ring.topic_id(t), k, *vals[t][k])
        ring.commit(k, time.monotonic())
    ring.close_writer()
    t0 = time.monotonic()
    while not ring.drained and time.monotonic() - t0 < 60:
        time.sleep(0.01)
    cons.stop()
    w.close()
    ring.close()
    assert cons.error is None
    a, b = read_messages(tmp_path / 'split', raw=True), read_messages(tmp_path / 'ring', raw=True)
    for t in topics:
        assert len(b[t]) == sum(present(t, k) for k in range(n)), t
        assert b[t] == a[t], t


def _commit(ring: StepRing, ks: range, wall: float) -> None:
    puts = [(ring.putter(ring.topic_id(t)), C.CODECS[t].n_values) for t in ring.topics]
    for k in ks:
        for put, nv in puts:
            put(k, *([0.0] * nv))
        ring.commit(k, wall)


@pytest.mark.parametrize(
    ('steps', 'age_s', 'written'),
    [
        (10, 0.06, 0),  # ready (past the hold), but 10 steps of a paced loop: they wait for more
        (64, 0.06, 64),  # a whole batch: at once
        (10, 0.5, 10),  # waited past the hold and BATCH_WAIT_S (a slowly paced loop): at once
    ],
    ids=['few_and_fresh_wait', 'a_batch_goes', 'few_but_old_go'],
)
def test_the_consumer_encodes_a_paced_loops_steps_in_batches_not_a_few_at_a_time(
    tmp_path: Path, steps: int, age_s: float, written: int
) -> None:
    # A batch costs ~150 numpy calls whatever its size: 4 steps a poll cost the consumer 117 us of CPU a
    # step, holding the GIL the paced loop needs.
    ring = StepRing.create(RingSpec.for_mode('hil', 1024), on_full='wait')
    w = _writer(tmp_path / 'bag')
    cons = RingConsumer(ring, w, checkpoint_s=None, hold_s=0.05, min_batch=64)
    _commit(ring, range(steps), time.monotonic() - age_s)
    assert cons.step_once() is (written > 0)
    assert cons.steps_written == written and ring.released == written
    w.close()
    ring.close()


def test_a_batch_cut_by_the_rings_wrap_is_written_at_once_when_every_step_of_it_is_ready(tmp_path: Path) -> None:
    ring = StepRing.create(RingSpec.for_mode('hil', 128), on_full='wait')
    w = _writer(tmp_path / 'bag')
    cons = RingConsumer(ring, w, checkpoint_s=None, hold_s=0.05, min_batch=64)
    old = time.monotonic() - 0.06
    _commit(ring, range(120), old)
    assert cons.step_once() and cons.steps_written == 120  # 120 ready steps: a batch
    _commit(ring, range(120, 140), old)  # 8 steps up to the wrap, 12 after it
    assert cons.step_once() and cons.steps_written == 128, 'the 8 before the wrap waited for a batch'
    w.close()
    ring.close()
