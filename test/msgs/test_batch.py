"""The batch CDR encoder: n steps of a loop topic at once, byte for byte the codec's encode_values."""

from __future__ import annotations

import numpy as np
import pytest

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.contract.batch import MAX_STEP, BatchEncoder, batch_encoder

#: Every fixed-layout topic (the loop topics, /clock and /bench/damping too).
LAYOUT_TOPICS = sorted(C.CODECS)

#: Edge steps: the first, around a second's boundary, the int32 seconds' last ones.
EDGE_STEPS = np.array([0, 1, 3999, 4000, 4001, 123_456_789, MAX_STEP - 4000, MAX_STEP - 1, MAX_STEP], dtype=np.int64)


def _random_values(rng: np.random.Generator, n: int, m: int) -> np.ndarray:
    """Finite float64s of every scale: normal, huge, tiny (subnormal too), signed zeros, exact integers."""
    kind = rng.integers(0, 5, size=(n, m))
    v = rng.standard_normal((n, m))
    v = np.where(kind == 1, rng.standard_normal((n, m)) * 1e300, v)
    v = np.where(kind == 2, rng.standard_normal((n, m)) * 1e-310, v)
    v = np.where(kind == 3, np.where(rng.random((n, m)) < 0.5, 0.0, -0.0), v)
    v = np.where(kind == 4, rng.integers(-(2**40), 2**40, size=(n, m)).astype(np.float64), v)
    assert np.isfinite(v).all()
    return v


@pytest.mark.parametrize('topic', LAYOUT_TOPICS)
def test_a_batch_encodes_every_row_byte_for_byte_as_encode_values(topic: str) -> None:
    codec = C.CODECS[topic]
    enc = BatchEncoder(codec)
    rng = np.random.default_rng(20261222 + LAYOUT_TOPICS.index(topic))
    ks = np.concatenate([EDGE_STEPS, rng.integers(0, MAX_STEP + 1, size=500), rng.integers(0, 10**6, size=500)])
    vals = _random_values(rng, len(ks), codec.n_values)
    out = enc.encode(ks, vals)
    assert out.shape == (len(ks), codec.size) and out.dtype == np.uint8
    for k, row, msg in zip(ks.tolist(), vals.tolist(), out, strict=True):
        assert msg.tobytes() == codec.encode_values(k, *row), (topic, k)


@pytest.mark.parametrize('topic', LAYOUT_TOPICS)
def test_a_batch_fills_a_preallocated_buffer_and_decodes_back(topic: str) -> None:
    codec = C.CODECS[topic]
    enc = batch_encoder(codec)
    assert batch_encoder(codec) is enc
    rng = np.random.default_rng(7)
    ks = np.arange(1000, 1100, dtype=np.int64)
    vals = _random_values(rng, len(ks), codec.n_values)
    buf = np.full((200, codec.size), 0xAB, dtype=np.uint8)  # stale bytes must not survive
    got = enc.encode(ks, vals, out=buf)
    assert got.base is buf or np.shares_memory(got, buf)
    assert got.shape == (100, codec.size)
    for k, row, msg in zip(ks.tolist(), vals.tolist(), got, strict=True):
        k2, *back = codec.decode(msg.tobytes())
        assert k2 == k
        np.testing.assert_array_equal(np.array(back), np.array(row))  # bit-exact: rtol 0
    assert enc.encode_bytes(ks[:3], vals[:3]) == [codec.encode_values(int(k), *r) for k, r in zip(ks[:3], vals[:3].tolist())]


def test_an_empty_batch_is_an_empty_array() -> None:
    enc = BatchEncoder(C.CODECS[C.TOPIC_MEASURED])
    out = enc.encode(np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    assert out.shape == (0, C.CODECS[C.TOPIC_MEASURED].size)


def test_steps_outside_the_stamp_range_and_bad_shapes_are_refused() -> None:
    enc = BatchEncoder(C.CODECS[C.TOPIC_POWER_MECH])
    with pytest.raises(C.StampError, match='steps must be in'):
        enc.encode(np.array([-1]), np.zeros((1, 3)))
    with pytest.raises(C.StampError, match='steps must be in'):
        enc.encode(np.array([MAX_STEP + 1]), np.zeros((1, 3)))
    with pytest.raises(C.LayoutError, match='shape'):
        enc.encode(np.array([0, 1]), np.zeros((2, 4)))
    with pytest.raises(C.StampError, match='integers'):
        enc.encode(np.array([0.0]), np.zeros((1, 3)))
    with pytest.raises(C.LayoutError, match='out must be'):
        enc.encode(np.array([0]), np.zeros((1, 3)), out=np.zeros((1, 5), dtype=np.uint8))


def test_the_edge_of_the_stamp_range_matches_the_codec_which_refuses_beyond_it() -> None:
    codec = C.CODECS[C.TOPIC_RRSA_CURRENT]
    assert BatchEncoder(codec).encode(np.array([MAX_STEP]), np.ones((1, 3)))[0].tobytes() == codec.encode_values(
        MAX_STEP, 1, 1, 1
    )
    with pytest.raises(Exception):  # noqa: B017, PT011 - struct.error: int32 sec out of range
        codec.encode_values(MAX_STEP + 1, 1, 1, 1)
