"""The recorder's cost per step: the step ring and its batch consumer against today's per-message path.

Prints one JSON object (no pass/fail), us per step of a HIL run's 10 per-step topics (values of the
engine's iso_b_70 run, zstd chunks of 256 KiB, /clock every 40 steps), best of ``--repeat`` (default 5):

* ``ring_put_us``: the loop thread's side: 10 ``put`` (bound putters) and one ``commit`` per step,
  no reader running (a ring as large as the run);
* ``ring_frame_put_us``: the same from a flat frame of the step's values (``frame_writer`` on a ring
  laid out like it: one ``pack_into`` a step) and one ``commit``;
* ``ring_put_with_consumer_us``: the same with the consumer thread writing the bag meanwhile in this
  process (the GIL shared: what the loop thread pays for an in-process recorder);
* ``ring_loop_and_consumer_us``: that run from its first step until its last is in the bag (with
  ``--cpu``: both threads' CPU);
* ``ring_consumer_us``: the consumer's side: take, encode (numpy), write the records, compress and
  flush, over a full ring (``ring_encode_wall_us`` and ``ring_write_wall_us`` of it, wall time always);
* ``per_message_us``: today's recorder path in process: the RecorderNode's own subscription callback
  for each message (stamp, bookkeeping, ``BagWriter.write_raw``) and its checkpoints (the CDR bytes
  made beforehand: over DDS they arrive made; the take itself is not counted);
* ``per_message_encode_us``: what the nodes' ``encode_values`` of those messages cost (the CDR the
  ring path no longer makes on the loop thread).

Usage: python scripts/ring_bench.py [--steps N] [--repeat R] [--cpu]
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rrsa_hil.bag.io import BagWriter
from rrsa_hil.bag.layout import FIELDS
from rrsa_hil.bag.ring_writer import RingConsumer
from rrsa_hil.config.scenario import load
from rrsa_hil.graph.domain import held_domain
from rrsa_hil.sim.engine import run as engine_run
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.lockstep.ring import RingSpec, StepRing

CHUNK = 256 * 1024
#: The clock of every figure: wall time, or with ``--cpu`` this process's CPU time (steadier on a loaded
#: machine; for ``ring_put_with_consumer_us`` it then counts both threads, the loop's and the consumer's).
clock = time.process_time if '--cpu' in sys.argv else time.perf_counter
CLOCK_EVERY = 40


def _arg(name: str, default: str) -> str:
    return sys.argv[sys.argv.index(name) + 1] if name in sys.argv[:-1] else default


def _rows(n: int) -> dict[str, list[list[float]]]:
    sig = engine_run(load('iso_b_70', {'duration': (n - 1) / C.STEP_HZ})).signals
    out = {}
    for t in RingSpec.for_mode('hil').topics:
        names = FIELDS.get(t, (None,) * C.CODECS[t].n_values)
        cols = [np.asarray(sig[s], dtype=np.float64)[:n] if s in sig else np.zeros(n) for s in names]
        out[t] = np.column_stack(cols).tolist()
    return out


def _writer(path: Path) -> BagWriter:
    w = BagWriter(path, 'mcap', chunk_size=CHUNK, flush_interval=0.25, compression='zstd')
    for spec in C.topics_for_mode('hil'):
        w.add_topic(spec.name, spec.type_name)
    return w


def _fill(ring: StepRing, rows: dict[str, list[list[float]]], n: int) -> float:
    """The loop's side: every step put and committed; us per step."""
    puts = [(ring.putter(ring.topic_id(t)), r) for t, r in rows.items()]
    commit = ring.commit
    mono = time.monotonic
    t0 = clock()
    for k in range(n):
        for put, r in puts:
            put(k, *r[k])
        commit(k, mono())
    dt = clock() - t0
    ring.close_writer()
    return dt / n * 1e6


def ring_put(rows: dict[str, list[list[float]]], n: int) -> float:
    ring = StepRing.create(RingSpec.for_mode('hil', capacity=n + 1))
    us = _fill(ring, rows, n)
    ring.close()
    return us


def ring_frame_put(rows: dict[str, list[list[float]]], n: int) -> float:
    """The loop's side with its frame: one ``frame_writer`` call (one pack of the whole row) and a commit."""
    topics = tuple(rows)
    spans, at = {}, 0
    for t in topics:
        spans[t] = (at, at + C.CODECS[t].n_values)
        at = spans[t][1]
    ring = StepRing.create(RingSpec.for_frame(topics, spans, at, capacity=n + 1))
    write = ring.frame_writer([(ring.topic_id(t), *spans[t]) for t in topics])
    frames = [[v for t in topics for v in rows[t][k]] for k in range(n)]
    commit = ring.commit
    mono = time.monotonic
    t0 = clock()
    for k in range(n):
        write(k, frames[k])
        commit(k, mono())
    dt = clock() - t0
    ring.close()
    return dt / n * 1e6


def ring_consumer(rows: dict[str, list[list[float]]], n: int, tmp: Path) -> dict[str, float]:
    ring = StepRing.create(RingSpec.for_mode('hil', capacity=n + 1))
    _fill(ring, rows, n)
    w = _writer(tmp / f'ring_consumer_{time.monotonic_ns()}')
    cons = RingConsumer(ring, w, hold_s=0.0)
    for k in range(0, n, CLOCK_EVERY):
        cons.post(C.TOPIC_CLOCK, k * C.STEP_NS, C.CODECS[C.TOPIC_CLOCK].encode_values(k))
    t0 = clock()
    while cons.step_once():
        pass
    cons._write_queue(-1)
    w.flush()
    dt = clock() - t0
    w.close()
    ring.close()
    return {
        'ring_consumer_us': dt / n * 1e6,
        'ring_encode_wall_us': cons.encode_s / n * 1e6,
        'ring_write_wall_us': cons.write_s / n * 1e6,
    }


def ring_put_with_consumer(rows: dict[str, list[list[float]]], n: int, tmp: Path) -> tuple[float, float]:
    """(the loop's us per step with the consumer running, us per step until the last step is in the bag)."""
    ring = StepRing.create(RingSpec.for_mode('hil'), on_full='wait')
    w = _writer(tmp / f'ring_concurrent_{time.monotonic_ns()}')
    cons = RingConsumer(ring, w)
    cons.start()
    t0 = clock()
    us = _fill(ring, rows, n)
    while not ring.drained:
        time.sleep(0.001)
    cons.stop()
    total = (clock() - t0) / n * 1e6
    w.close()
    ring.close()
    return us, total


def per_message(rows: dict[str, list[list[float]]], n: int, tmp: Path) -> tuple[float, float]:
    """Today's recorder callbacks on the bytes of every message; and the nodes' encoding of them."""
    import rclpy  # lazy: only this figure needs a ROS node

    from rrsa_hil.nodes.recorder import RecorderNode
    from rrsa_msgs_py.lockstep import NodeExit

    topics = list(rows)
    t0 = clock()
    msgs = []
    clock_msg = C.CODECS[C.TOPIC_CLOCK].encode_values
    enc = [C.CODECS[t].encode_values for t in topics]
    for k in range(n):
        if k % CLOCK_EVERY == 0:
            msgs.append((C.TOPIC_CLOCK, clock_msg(k)))
        for t, e in zip(topics, enc, strict=True):
            msgs.append((t, e(k, *rows[t][k])))
    encode_us = (clock() - t0) / n * 1e6
    bag = tmp / f'per_message_{time.monotonic_ns()}'
    dur = (n - 1) / C.STEP_HZ
    rclpy.init(args=['--ros-args', '-p', f'bag:={bag}', '-p', f'duration:={dur}', '-p', 'mode:=hil'])
    node = RecorderNode()
    cbs = {spec.name: node._callback(spec.name) for spec in C.topics_for_mode('hil')}
    calls = [(cbs[t], b) for t, b in msgs]
    checkpoint = node.checkpoint
    last = time.monotonic()
    t0 = clock()
    try:
        for i, (cb, b) in enumerate(calls):
            cb(b)
            if i % 512 == 0 and time.monotonic() - last >= 0.25:  # the node's 0.25 s checkpoint timer
                checkpoint()
                last = time.monotonic()
    except NodeExit:
        pass
    dt = clock() - t0
    node.destroy_node()
    rclpy.try_shutdown()
    return dt / n * 1e6, encode_us


def main() -> int:
    n = int(_arg('--steps', '20001'))
    rep = int(_arg('--repeat', '5'))
    rows = _rows(n)
    best: dict[str, float] = {}

    def keep(key: str, v: float) -> None:
        best[key] = min(best.get(key, float('inf')), v)

    # The recorder node of the per-message figure on a domain of its own, localhost only (it sends nothing).
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    with tempfile.TemporaryDirectory() as d, held_domain() as dom:
        os.environ['ROS_DOMAIN_ID'] = str(dom)
        tmp = Path(d)
        for _ in range(rep):
            keep('ring_put_us', ring_put(rows, n))
            keep('ring_frame_put_us', ring_frame_put(rows, n))
            for k, v in ring_consumer(rows, n, tmp).items():
                keep(k, v)
            loop_us, total_us = ring_put_with_consumer(rows, n, tmp)
            keep('ring_put_with_consumer_us', loop_us)
            keep('ring_loop_and_consumer_us', total_us)
            pm, pe = per_message(rows, n, tmp)
            keep('per_message_us', pm)
            keep('per_message_encode_us', pe)
    out: dict[str, object] = {k: round(v, 2) for k, v in best.items()}
    out['steps'] = n
    out['repeat'] = rep
    out['topics'] = len(rows)
    out['clock'] = 'cpu' if '--cpu' in sys.argv else 'wall'
    out['load_average_1min'] = os.getloadavg()[0]
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
