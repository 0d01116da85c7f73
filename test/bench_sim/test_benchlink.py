"""The bench link's frames: layout byte by byte, round trips, and every kind of bad datagram refused with its reason."""

from __future__ import annotations

import random
import struct
import zlib

import pytest

from rrsa_bench_sim import benchlink as bl


def _measurement(seq: int = 7, step: int = 12) -> bytes:
    return bl.encode_measurement(
        seq, 123456789, step, step - 1, int(bl.Status.ENABLED), 55, (0.1, -0.2, 1500.0, 0.0125, 2.5e6, 0.0, 3.25)
    )


def test_frames_have_the_documented_sizes_and_offsets() -> None:
    assert bl.SIZES == {bl.Kind.HELLO: 32, bl.Kind.HELLO_ACK: 40, bl.Kind.COMMAND: 48, bl.Kind.MEASUREMENT: 100}
    cmd = bl.encode_command(5, 1000, 42, -12.5, 1500.0, True)
    assert len(cmd) == 48
    assert cmd[:4] == b'RRBL'
    assert struct.unpack_from('<HHIQ', cmd, 4) == (bl.VERSION, bl.Kind.COMMAND, 5, 1000)
    assert struct.unpack_from('<I', cmd, 20) == (42,)
    assert struct.unpack_from('<ddI', cmd, 24) == (-12.5, 1500.0, 1)
    assert struct.unpack_from('<I', cmd, 44) == (zlib.crc32(cmd[:44]),)
    m = _measurement()
    assert len(m) == 100
    assert struct.unpack_from('<IIIQ', m, 20) == (12, 11, 1, 55)
    assert struct.unpack_from('<7d', m, 40) == (0.1, -0.2, 1500.0, 0.0125, 2.5e6, 0.0, 3.25)
    assert struct.unpack_from('<I', m, 96) == (zlib.crc32(m[:96]),)


def test_every_kind_round_trips_bit_exact() -> None:
    h = bl.decode(bl.encode_hello(1, 2, 4000))
    assert isinstance(h, bl.Hello) and h.step_hz == 4000 and h.header.seq == 1 and h.header.stamp_ns == 2
    a = bl.decode(bl.encode_hello_ack(3, 4, 4000, 1_000_000, int(bl.Status.EMULATED), 17))
    assert isinstance(a, bl.HelloAck) and (a.period_ns, a.status, a.next_tick) == (1_000_000, 8, 17)
    c = bl.decode(bl.encode_command(2**32 + 9, 2**64 + 3, 9, 1 / 3, 2000.0, False))
    assert isinstance(c, bl.Command)
    assert (c.header.seq, c.header.stamp_ns, c.step, c.current, c.damping, c.enable) == (9, 3, 9, 1 / 3, 2000.0, False)
    m = bl.decode(_measurement())
    assert isinstance(m, bl.Measurement)
    assert (m.step, m.answers, m.status, m.echo_ns, m.theta_out, m.rrsa_current) == (12, 11, 1, 55, 0.1, 3.25)


@pytest.mark.parametrize(
    ('mutate', 'reason'),
    [
        (lambda d: d[:10], 'short'),
        (lambda d: d[:-1], 'short'),
        (lambda d: d + b'\0', 'long'),
        (lambda d: b'XXXX' + d[4:], 'magic'),
        (lambda d: d[:4] + struct.pack('<H', 2) + d[6:], 'version'),
        (lambda d: d[:6] + struct.pack('<H', 99) + d[8:], 'kind'),
        (lambda d: d[:30] + bytes([d[30] ^ 0x10]) + d[31:], 'crc'),
    ],
)
def test_a_bad_datagram_is_refused_with_its_reason(mutate, reason: str) -> None:
    with pytest.raises(bl.FrameError) as exc:
        bl.decode(mutate(_measurement()))
    assert exc.value.reason == reason


def test_the_version_refusal_names_both_versions() -> None:
    data = bytearray(bl.encode_hello(1, 1))
    data[4:6] = struct.pack('<H', 7)
    with pytest.raises(bl.FrameError, match='protocol version 7, this side speaks 1'):
        bl.decode(bytes(data))


def test_a_non_finite_command_is_refused_although_its_crc_is_right() -> None:
    with pytest.raises(bl.FrameError) as exc:
        bl.decode(bl.encode_command(1, 1, 3, float('nan'), 0.0, True))
    assert exc.value.reason == 'non-finite'


def test_random_bytes_are_always_refused_as_a_frame_error() -> None:
    rng = random.Random(28)
    reasons: dict[str, int] = {}
    for _ in range(20000):
        n = rng.choice((rng.randrange(0, 120), 32, 40, 48, 100))
        data = bytes(rng.getrandbits(8) for _ in range(n))
        if rng.random() < 0.5 and n >= 8:  # a right magic, version and kind: reach the size and CRC checks
            data = b'RRBL' + struct.pack('<HH', bl.VERSION, rng.randrange(1, 5)) + data[8:]
        with pytest.raises(bl.FrameError) as exc:
            bl.decode(data)
        reasons[exc.value.reason] = reasons.get(exc.value.reason, 0) + 1
    # The generator reached every check, the CRC too.
    assert {'short', 'long', 'magic', 'crc'} <= set(reasons)


def test_any_single_corrupted_byte_of_a_valid_frame_is_caught() -> None:
    rng = random.Random(5)
    good = _measurement()
    for _ in range(5000):
        i = rng.randrange(len(good))
        bad = good[:i] + bytes([good[i] ^ rng.randrange(1, 256)]) + good[i + 1 :]
        with pytest.raises(bl.FrameError):
            bl.decode(bad)


def test_the_sequence_guard_refuses_duplicates_and_reordering_across_the_wrap() -> None:
    g = bl.SequenceGuard()
    assert g.check(2**32 - 2) is None
    assert g.check(2**32 - 2) == 'duplicate'
    assert g.check(2**32 - 1) is None
    assert g.check(0) is None  # wrapped: still later
    assert g.check(2**32 - 1) == 'reordered'
    assert g.check(5) is None  # a gap (lost datagrams) is fine
    assert g.check(3) == 'reordered'


def test_bench_addresses_parse_or_say_what_is_wrong() -> None:
    assert bl.parse_address('udp://10.0.0.2:5005') == ('10.0.0.2', 5005)
    assert bl.parse_address('127.0.0.1:6000') == ('127.0.0.1', 6000)
    assert bl.parse_address('bench') == ('bench', 5005)
    with pytest.raises(bl.BenchLinkError, match='port must be 1..65535'):
        bl.parse_address('udp://10.0.0.2:99999')
    with pytest.raises(bl.BenchLinkError, match='no host'):
        bl.parse_address('udp://:5005')
