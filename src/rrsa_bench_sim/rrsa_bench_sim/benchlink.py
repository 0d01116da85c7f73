"""The bench link: the UDP datagram protocol between the graph's ``bench_io`` node and the bench's I/O
unit (the lab's MicroLabBox, or ``rrsa bench-emulator``). Pure core: standard library only.

Every frame is fixed-size and little-endian, one frame per datagram::

    offset  size  type    field
    0       4     char[4] magic b'RRBL'
    4       2     uint16  version (:data:`VERSION`)
    6       2     uint16  kind (:class:`Kind`)
    8       4     uint32  seq: the sender's datagram counter, +1 per datagram it sends (wraps at 2^32)
    12      8     uint64  stamp: the sender's monotonic clock when it sent the frame, ns
    20      ...   payload of the kind (below)
    N-4     4     uint32  CRC-32 (zlib / IEEE 802.3) of bytes 0 .. N-5

Kinds and their payloads (offsets from the frame start):

* HELLO (graph -> bench, 32 bytes): 20 uint32 step_hz (4000), 24 uint32 reserved (0).
* HELLO_ACK (bench -> graph, 40 bytes): 20 uint32 step_hz, 24 uint32 period_ns (the bench's wall-clock
  period: 250000 at 4 kHz, longer when the emulator runs slower), 28 uint32 status bits, 32 uint32
  next tick.
* COMMAND (graph -> bench, 48 bytes): 20 uint32 step (the bench tick whose state the command was
  computed from; the bench applies it over the step to the next tick), 24 float64 current A
  (Kollmorgen reference), 32 float64 damping Ns/m (MPPM request, at the suspension), 40 uint32 flags
  (bit 0: enable; bit 1: hold, the graph has not answered its step 0 yet: zero current, and an
  emulator in its lockstep check does not tick past it), 44 CRC.
* MEASUREMENT (bench -> graph, 100 bytes): 20 uint32 step (the bench tick it was sampled at), 24
  uint32 answers (the command step applied over the last period; :data:`NO_STEP` for none), 28 uint32
  status bits (:class:`Status`), 32 uint64 echo (the stamp of that command, for the round trip),
  40 float64 theta_out rad (encoder), 48 float64 omega_out rad/s, 56 float64 load_cell N, 64 float64
  piston m, 72 float64 pressure_a Pa, 80 float64 pressure_b Pa, 88 float64 rrsa_current A (MPPM),
  96 CRC.

Floats are IEEE 754 binary64, so the values cross the link bit-exact (the graph against the
emulator equals the in-process engine to 1e-9). :func:`decode` refuses a datagram that is not a
whole, intact frame of this version, with the reason (:class:`FrameError`); :class:`SequenceGuard`
refuses duplicated and reordered ones.
"""

from __future__ import annotations

import enum
import math
import struct
import zlib
from dataclasses import dataclass
from typing import ClassVar

#: Protocol version; a peer speaking another one is refused at the handshake.
VERSION = 1
MAGIC = b'RRBL'
#: "No command step" in a measurement's ``answers`` field.
NO_STEP = 0xFFFFFFFF
HEADER = struct.Struct('<4sHHIQ')
CRC = struct.Struct('<I')


class BenchLinkError(Exception):
    """Base error of the bench link."""


class FrameError(BenchLinkError):
    """A datagram that is not a valid frame; ``reason`` is a short key ('short', 'crc', ...)."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f'{reason}: {detail}')
        self.reason = reason


class Kind(enum.IntEnum):
    HELLO = 1
    HELLO_ACK = 2
    COMMAND = 3
    MEASUREMENT = 4


class Status(enum.IntFlag):
    """Drive / bench status bits of a measurement (and of HELLO_ACK)."""

    #: The drive is enabled (a handshake took place and the last command had the enable bit).
    ENABLED = 1
    #: The drive faulted: no command for the fault time while enabled; current forced to zero until
    #: a new handshake.
    FAULT_NO_COMMAND = 2
    #: The command applied over the last period was not that of the previous tick (late or missing).
    STALE_COMMAND = 4
    #: The peer is the emulator (not the real bench).
    EMULATED = 8
    #: The emulator runs in its lockstep-check mode (it waits for the command of the previous tick).
    LOCKSTEP_CHECK = 16
    #: A handshake took place (the bench knows its peer).
    LINKED = 32


#: Command flag bit: enable the drive.
FLAG_ENABLE = 1
#: Command flag bit: hold (the run's step 0 is waiting for the graph's first answer; current zero).
FLAG_HOLD = 2


@dataclass(frozen=True)
class Header:
    kind: Kind
    seq: int
    stamp_ns: int


@dataclass(frozen=True)
class Hello:
    """Handshake request. step_hz: the graph's loop rate, Hz."""

    header: Header
    step_hz: int

    body: ClassVar[struct.Struct] = struct.Struct('<II')
    kind: ClassVar[Kind] = Kind.HELLO


@dataclass(frozen=True)
class HelloAck:
    """Handshake reply. period_ns: the bench's wall-clock period; next_tick: its next tick index."""

    header: Header
    step_hz: int
    period_ns: int
    status: int
    next_tick: int

    body: ClassVar[struct.Struct] = struct.Struct('<IIII')
    kind: ClassVar[Kind] = Kind.HELLO_ACK


@dataclass(frozen=True)
class Command:
    """Current reference (A) and damping request (Ns/m) computed from the bench's tick ``step``."""

    header: Header
    step: int
    current: float
    damping: float
    enable: bool
    hold: bool = False

    body: ClassVar[struct.Struct] = struct.Struct('<IddI')
    kind: ClassVar[Kind] = Kind.COMMAND


@dataclass(frozen=True)
class Measurement:
    """The bench's readings at tick ``step``; ``answers``: the command step it applied (or NO_STEP)."""

    header: Header
    step: int
    answers: int
    status: int
    echo_ns: int
    theta_out: float
    omega_out: float
    load_cell: float
    piston: float
    pressure_a: float
    pressure_b: float
    rrsa_current: float

    body: ClassVar[struct.Struct] = struct.Struct('<IIIQddddddd')
    kind: ClassVar[Kind] = Kind.MEASUREMENT


Frame = Hello | HelloAck | Command | Measurement
_CLASSES: dict[int, type[Hello] | type[HelloAck] | type[Command] | type[Measurement]] = {
    Kind.HELLO: Hello,
    Kind.HELLO_ACK: HelloAck,
    Kind.COMMAND: Command,
    Kind.MEASUREMENT: Measurement,
}
#: Size of each kind's frame, bytes.
SIZES: dict[Kind, int] = {Kind(k): HEADER.size + c.body.size + CRC.size for k, c in _CLASSES.items()}


def _frame(kind: Kind, seq: int, stamp_ns: int, body: bytes) -> bytes:
    head = HEADER.pack(MAGIC, VERSION, int(kind), seq & 0xFFFFFFFF, stamp_ns & 0xFFFFFFFFFFFFFFFF)
    data = head + body
    return data + CRC.pack(zlib.crc32(data))


def encode_hello(seq: int, stamp_ns: int, step_hz: int = 4000) -> bytes:
    return _frame(Kind.HELLO, seq, stamp_ns, Hello.body.pack(step_hz, 0))


def encode_hello_ack(seq: int, stamp_ns: int, step_hz: int, period_ns: int, status: int, next_tick: int) -> bytes:
    return _frame(Kind.HELLO_ACK, seq, stamp_ns, HelloAck.body.pack(step_hz, period_ns, status, next_tick))


def encode_command(seq: int, stamp_ns: int, step: int, current: float, damping: float, enable: bool, hold: bool = False) -> bytes:
    flags = (FLAG_ENABLE if enable else 0) | (FLAG_HOLD if hold else 0)
    return _frame(Kind.COMMAND, seq, stamp_ns, Command.body.pack(step, current, damping, flags))


def encode_measurement(
    seq: int,
    stamp_ns: int,
    step: int,
    answers: int,
    status: int,
    echo_ns: int,
    values: tuple[float, float, float, float, float, float, float],
) -> bytes:
    """``values``: theta_out rad, omega_out rad/s, load_cell N, piston m, pressure_a Pa, pressure_b Pa,
    rrsa_current A."""
    return _frame(Kind.MEASUREMENT, seq, stamp_ns, Measurement.body.pack(step, answers, status, echo_ns, *values))


def decode(data: bytes) -> Frame:
    """The frame in ``data``; :class:`FrameError` naming why when it is not a valid frame."""
    n = len(data)
    if n < HEADER.size + CRC.size:
        raise FrameError('short', f'{n} bytes, a frame has at least {HEADER.size + CRC.size}')
    magic, version, kind, seq, stamp = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise FrameError('magic', f'magic {magic!r}, expected {MAGIC!r}')
    if version != VERSION:
        raise FrameError('version', f'protocol version {version}, this side speaks {VERSION}')
    cls = _CLASSES.get(kind)
    if cls is None:
        raise FrameError('kind', f'unknown frame kind {kind}')
    size = SIZES[Kind(kind)]
    if n != size:
        raise FrameError('short' if n < size else 'long', f'{n} bytes, a {Kind(kind).name} frame has {size}')
    (crc,) = CRC.unpack_from(data, size - CRC.size)
    if crc != zlib.crc32(data[: size - CRC.size]):
        raise FrameError('crc', f'CRC {crc:08x} does not match the frame')
    header = Header(Kind(kind), seq, stamp)
    fields = cls.body.unpack_from(data, HEADER.size)
    if cls is Command:
        step, current, damping, flags = fields
        if not (math.isfinite(current) and math.isfinite(damping)):
            raise FrameError('non-finite', f'command of step {step}: current {current}, damping {damping}')
        return Command(header, step, current, damping, bool(flags & FLAG_ENABLE), bool(flags & FLAG_HOLD))
    if cls is Measurement:
        if not all(math.isfinite(v) for v in fields[4:]):
            raise FrameError('non-finite', f'measurement of step {fields[0]} has a non-finite value')
        return Measurement(header, *fields)
    if cls is Hello:
        return Hello(header, fields[0])
    return HelloAck(header, *fields)


class SequenceGuard:
    """Refuses a peer's duplicated and reordered datagrams by their sequence numbers (mod 2^32):
    ``check(seq)`` returns None for a new, later datagram and notes it, else the reason."""

    def __init__(self) -> None:
        self.last: int | None = None

    def reset(self) -> None:
        self.last = None

    def check(self, seq: int) -> str | None:
        if self.last is not None:
            ahead = (seq - self.last) & 0xFFFFFFFF
            if ahead == 0:
                return 'duplicate'
            if ahead >= 1 << 31:
                return 'reordered'
        self.last = seq
        return None


def parse_address(text: str, default_port: int = 5005) -> tuple[str, int]:
    """``HOST:PORT`` or ``udp://HOST:PORT`` -> (host, port); :class:`BenchLinkError` naming what is wrong."""
    body = text[len('udp://') :] if text.startswith('udp://') else text
    host, sep, port_text = body.rpartition(':')
    if not sep:
        host, port_text = body, str(default_port)
    if not host:
        msg = f'bench address {text!r}: no host (expected udp://HOST:PORT)'
        raise BenchLinkError(msg)
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not 0 < port < 65536:
        msg = f'bench address {text!r}: port must be 1..65535, got {port_text!r}'
        raise BenchLinkError(msg)
    return host, port
