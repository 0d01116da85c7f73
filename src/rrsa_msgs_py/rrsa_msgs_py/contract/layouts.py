"""Fast fixed-layout CDR codecs of the per-step topics, with named fields (pure Python, no rclpy).

The loop messages have a fixed layout once their strings (frame ids, joint names) and array
lengths are fixed by this contract, so their CDR (XCDR1, little endian, what rmw_fastrtps puts
on the wire and rosbag2 stores) is one ``struct`` format. Encoding with it is ~10x faster than
building an rclpy message and letting rclpy serialize it, the padding bytes are zero (rclpy's
serializer leaves padding bytes uninitialised, so its bytes differ from run to run even for
equal messages), and ``Publisher.publish(bytes)`` / ``create_subscription(..., raw=True)`` move
the bytes without any Python message object.

Every float64 of a layout is a named **field**. A field that carries a quantity of the contract
is named after it (``/bench/load_cell``'s force.x is ``load_cell``); the others keep the name of
their slot in the message (``fy``, ``effort_rrsa``, ``z``) and are 0.0 unless given:

>>> CODECS[TOPIC_LOAD_CELL].fields
('load_cell', 'fy', 'fz', 'tx', 'ty', 'tz')
>>> data = CODECS[TOPIC_LOAD_CELL].encode(3, load_cell=12.5)
>>> CODECS[TOPIC_LOAD_CELL].decode(data)
(3, 12.5, 0.0, 0.0, 0.0, 0.0, 0.0)

``decode`` checks every constant (encapsulation, strings, lengths) and raises ``ValueError`` on a
message with another layout, so a caller can fall back to ``rclpy.serialization``. Vectorised
decoders (the MCAP bag reader) take the same checks from :meth:`CdrLayout.byte_map`.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from operator import itemgetter
from typing import Any

from rrsa_msgs_py.timebase import NS_PER_S, STEP_NS, StampError, ns_of_step, step_of_ns

from .names import (
    FRAME_BENCH,
    FRAME_BENCH_IO,
    FRAME_KOLLMORGEN,
    FRAME_LOAD_CELL,
    FRAME_POWER,
    FRAME_QUARTER_CAR,
    FRAME_ROAD,
    FRAME_RRSA,
    FRAME_SUSPENSION,
    JOINT_ROAD,
    JOINT_RRSA,
    JOINT_SPRUNG,
    QC_JOINTS,
)
from .topics import (
    T_CLOCK,
    T_JOINT_STATE,
    T_TRAJECTORY,
    T_VECTOR3,
    T_WRENCH,
    TOPIC_BENCH_LINK,
    TOPIC_CLOCK,
    TOPIC_DAMPER_FORCE,
    TOPIC_DAMPING,
    TOPIC_KOLLMORGEN_CURRENT,
    TOPIC_LOAD_CELL,
    TOPIC_MEASURED,
    TOPIC_POWER_ELEC,
    TOPIC_POWER_LOSS,
    TOPIC_POWER_MECH,
    TOPIC_QC_STATE,
    TOPIC_REFERENCE,
    TOPIC_ROAD,
    TOPIC_RRSA_CURRENT,
)

#: Bytes a decoder accepts beyond a layout's fixed part: rclpy's serializer may leave up to 7
#: uninitialised tail bytes; the contract itself pads to a multiple of 4 only (rosbags tolerates
#: at most 3 trailing bytes).
MAX_TAIL = 7

#: One item of a layout, in message order:
#: ``('stamp', None)`` | ``('str', s)`` | ``('strseq', names)`` | ``('u32', const)`` | ``('i32', const)``
#: | ``('f64', field names)`` (fixed floats) | ``('f64seq', field names)`` (a sequence of that length).
LayoutItem = tuple[str, Any]


class LayoutError(ValueError):
    """A layout is ill-formed, or values do not fit it (unknown field name, wrong value count)."""


@dataclass(frozen=True)
class ByteMap:
    """Where the parts of a layout's message lie, byte by byte (for decoders over many messages at once).

    ``size`` is the fixed part (encapsulation header to the last field); a message may carry up to
    :data:`MAX_TAIL` more bytes of padding. ``template`` is the message of step 0 with every value 0.0
    (``size`` bytes); ``const_mask`` is 1 at each byte that must equal ``template`` (encapsulation,
    strings, lengths, counts) and 0 at padding, stamp and float bytes.
    """

    size: int
    #: Offset of the stamp's int32 ``sec``; its uint32 ``nanosec`` follows at ``stamp + 4``.
    stamp: int
    #: Offset of each float64 value, in field order.
    floats: tuple[int, ...]
    template: bytes
    const_mask: bytes


class CdrLayout:
    """Fixed CDR layout of one message.

    ``encode(k, **named)`` (or ``encode_fields(k, mapping)``) and ``encode_values(k, *values)`` -> bytes;
    ``decode(buf) -> (k, *values)`` with the values in :attr:`fields` order; :meth:`byte_map` for
    decoders of many messages at once.
    """

    def __init__(self, type_name: str, items: Sequence[LayoutItem]) -> None:
        self.type_name = type_name
        fmt = ['<2s2x']  # encapsulation: CDR_LE 0x0001, options 0
        tmpl: list[Any] = [b'\x00\x01']
        spans: list[tuple[int, int]] = [(0, 2)]  # (byte offset, size) of each template entry
        var: list[int] = []
        fields: list[str] = []
        # CDR aligns relative to the end of the 4-byte encapsulation header: ``off`` counts from
        # there, byte offsets in the message are 4 + off.
        off = 0

        def align(n: int) -> None:
            nonlocal off
            pad = (-off) % n
            if pad:
                fmt.append(f'{pad}x')
                off += pad

        def put(f: str, size: int, value: Any) -> None:
            nonlocal off
            fmt.append(f)
            tmpl.append(value)
            spans.append((4 + off, size))
            off += size

        def string(s: str) -> None:
            b = s.encode() + b'\x00'
            align(4)
            put('I', 4, len(b))
            put(f'{len(b)}s', len(b), b)

        stamp_idx = -1
        for kind, arg in items:
            if kind == 'stamp':
                align(4)
                stamp_idx = len(tmpl)
                put('i', 4, 0)
                put('I', 4, 0)
            elif kind == 'str':
                string(arg)
            elif kind == 'strseq':
                align(4)
                put('I', 4, len(arg))
                for s in arg:
                    string(s)
            elif kind in ('u32', 'i32'):
                align(4)
                put('I' if kind == 'u32' else 'i', 4, arg)
            elif kind in ('f64', 'f64seq'):
                names = tuple(arg)
                if kind == 'f64seq':
                    align(4)
                    put('I', 4, len(names))
                if names:
                    align(8)
                for name in names:
                    var.append(len(tmpl))
                    fields.append(name)
                    put('d', 8, 0.0)
            else:
                msg = f'{type_name}: unknown layout item {kind!r}'
                raise LayoutError(msg)
        if stamp_idx < 0:
            msg = f'{type_name}: a layout needs a stamp'
            raise LayoutError(msg)
        bad = [f for f in fields if not f.isidentifier()]
        if bad or len(set(fields)) != len(fields):
            msg = f'{type_name}: field names must be distinct identifiers, got {fields}'
            raise LayoutError(msg)
        self._struct = struct.Struct(''.join(fmt))
        assert self._struct.size == 4 + off  # noqa: S101 - the layout arithmetic above, not input
        self._pack = self._struct.pack
        # Pad to a multiple of 4 only: rosbags tolerates at most 3 trailing bytes (rclpy's
        # serialize_message leaves longer uninitialised tails after empty sequences).
        self._tail = bytes((-off) % 4)
        self._tmpl = tmpl
        self._spans = spans
        self._stamp = stamp_idx
        self._var = var
        #: Names of the float64 values, in message order (the order of ``decode``'s values).
        self.fields: tuple[str, ...] = tuple(fields)
        self.n_values = len(var)
        #: Encoded size in bytes (encapsulation header and trailing padding included).
        self.size = self._struct.size + len(self._tail)
        # Field name -> index into the pack arguments (built once: a publish only looks names up).
        self._pos: dict[str, int] = dict(zip(fields, var, strict=True))
        self._index: dict[str, int] = {f: j for j, f in enumerate(fields)}
        floats = set(var)
        # Constants checked on decode (everything except stamp and float values).
        self._consts = [(i, v) for i, v in enumerate(tmpl) if i not in (stamp_idx, stamp_idx + 1) and i not in floats]
        self._get = itemgetter(*var) if len(var) > 1 else (lambda t: (t[var[0]],)) if var else (lambda t: ())
        # Contiguous float run: fast path of encode_values (one slice assignment).
        self._run = (var[0], var[-1] + 1) if var and var == list(range(var[0], var[-1] + 1)) else None
        self._byte_map: ByteMap | None = None

    def __repr__(self) -> str:
        return f'CdrLayout({self.type_name!r}, fields={self.fields})'

    def index(self, name: str) -> int:
        """Position of field ``name`` among the values (``decode(buf)[1 + index]``); :class:`LayoutError` if unknown."""
        try:
            return self._index[name]
        except KeyError:
            raise self._unknown(name) from None

    def _unknown(self, name: str) -> LayoutError:
        return LayoutError(f'{self.type_name}: no field {name!r}; fields: {", ".join(self.fields) or "none"}')

    def encode(self, k: int, /, **named: float) -> bytes:
        """CDR bytes (with encapsulation header) of step ``k``; fields not named are 0.0.

        :class:`LayoutError` if a name is not one of :attr:`fields`.
        """
        return self.encode_fields(k, named)

    def encode_fields(self, k: int, fields: Mapping[str, float]) -> bytes:
        """:meth:`encode` with the fields in a mapping (a publisher that already holds its ``**fields``
        passes them on without another dict copy: about a third of the cost of a 9-field message)."""
        a = self._tmpl.copy()
        s = self._stamp
        if k.__class__ is not int or k < 0:  # the checked path (numpy integers; StampError otherwise)
            k = ns_of_step(k) // STEP_NS
        a[s], a[s + 1] = divmod(k * STEP_NS, NS_PER_S)  # sec_nanosec_of_step, inlined: every publish runs it
        pos = self._pos  # field name -> index into the pack arguments, built once in __init__
        try:
            for name, v in fields.items():
                a[pos[name]] = v
        except KeyError as e:
            raise self._unknown(str(e.args[0])) from None
        return self._pack(*a) + self._tail

    def encode_values(self, k: int, *values: float) -> bytes:
        """CDR bytes of step ``k`` with every value given, in :attr:`fields` order (the positional fast path)."""
        if len(values) != self.n_values:
            msg = f'{self.type_name}: expected {self.n_values} values ({", ".join(self.fields)}), got {len(values)}'
            raise LayoutError(msg)
        a = self._tmpl.copy()
        s = self._stamp
        if k.__class__ is not int or k < 0:  # the checked path (numpy integers; StampError otherwise)
            k = ns_of_step(k) // STEP_NS
        a[s], a[s + 1] = divmod(k * STEP_NS, NS_PER_S)  # sec_nanosec_of_step, inlined: every publish runs it
        if self._run is not None:
            a[self._run[0] : self._run[1]] = values
        else:
            for i, v in zip(self._var, values, strict=True):
                a[i] = v
        return self._pack(*a) + self._tail

    def decode(self, buf: bytes | bytearray | memoryview) -> tuple[Any, ...]:
        """``(k, *values)`` in :attr:`fields` order; ``ValueError`` if ``buf`` does not have this exact layout."""
        n = self._struct.size
        if not n <= len(buf) <= n + MAX_TAIL:
            msg = f'{self.type_name}: {len(buf)} bytes, layout has {self.size}'
            raise ValueError(msg)
        t = self._struct.unpack_from(buf)
        for i, v in self._consts:
            if t[i] != v:
                msg = f'{self.type_name}: field {i} is {t[i]!r}, layout expects {v!r}'
                raise ValueError(msg)
        sec, nsec = t[self._stamp], t[self._stamp + 1]
        if sec < 0 or not 0 <= nsec < NS_PER_S:
            msg = f'bad stamp {sec}.{nsec:09d}'
            raise StampError(msg)
        return (step_of_ns(sec * NS_PER_S + nsec), *self._get(t))

    def decode_named(self, buf: bytes | bytearray | memoryview) -> tuple[int, dict[str, float]]:
        """``(k, {field: value})`` of ``buf`` (see :meth:`decode`)."""
        k, *values = self.decode(buf)
        return k, dict(zip(self.fields, values, strict=True))

    def byte_map(self) -> ByteMap:
        """Offsets of the stamp and of every float, and the constant bytes, of this layout's messages."""
        if self._byte_map is None:
            size = self._struct.size
            floats = set(self._var)
            mask = bytearray(size)
            for i, (o, n) in enumerate(self._spans):
                if i not in floats and i not in (self._stamp, self._stamp + 1):
                    mask[o : o + n] = b'\x01' * n
            self._byte_map = ByteMap(
                size=size,
                stamp=self._spans[self._stamp][0],
                floats=tuple(self._spans[i][0] for i in self._var),
                template=self._pack(*self._tmpl),
                const_mask=bytes(mask),
            )
        return self._byte_map


def _named(generic: Sequence[str], names: dict[str, str], type_name: str) -> tuple[str, ...]:
    """``generic`` slot names with the contract's names substituted (``names``: slot -> field)."""
    unknown = set(names) - set(generic)
    if unknown:
        msg = f'{type_name}: no slot {", ".join(sorted(unknown))}; slots: {", ".join(generic)}'
        raise LayoutError(msg)
    return tuple(names.get(g, g) for g in generic)


def joint_state_layout(joints: Sequence[str], frame_id: str = '', *, effort: bool = True, **names: str) -> CdrLayout:
    """Layout of a JointState; slots ``position_<joint>``, ``velocity_<joint>``, [``effort_<joint>``]
    for each joint (renamed by ``names``, e.g. ``position_road='zr'``)."""
    kinds = ('position', 'velocity', 'effort') if effort else ('position', 'velocity')
    slots = {kind: [f'{kind}_{j}' for j in joints] for kind in kinds}
    fields = _named([s for kind in kinds for s in slots[kind]], names, T_JOINT_STATE)
    it = iter(fields)
    seqs: list[LayoutItem] = [('f64seq', tuple(next(it) for _ in joints)) for _ in kinds]
    if not effort:
        seqs.append(('f64seq', ()))
    return CdrLayout(T_JOINT_STATE, [('stamp', None), ('str', frame_id), ('strseq', tuple(joints)), *seqs])


def wrench_layout(frame_id: str, **names: str) -> CdrLayout:
    """Layout of a WrenchStamped; slots ``fx, fy, fz, tx, ty, tz`` (renamed by ``names``)."""
    fields = _named(('fx', 'fy', 'fz', 'tx', 'ty', 'tz'), names, T_WRENCH)
    return CdrLayout(T_WRENCH, [('stamp', None), ('str', frame_id), ('f64', fields)])


def vector3_layout(frame_id: str, **names: str) -> CdrLayout:
    """Layout of a Vector3Stamped; slots ``x, y, z`` (renamed by ``names``)."""
    fields = _named(('x', 'y', 'z'), names, T_VECTOR3)
    return CdrLayout(T_VECTOR3, [('stamp', None), ('str', frame_id), ('f64', fields)])


def clock_layout() -> CdrLayout:
    """Layout of a rosgraph_msgs/Clock; no fields."""
    return CdrLayout(T_CLOCK, [('stamp', None)])


def quarter_car_layout(**names: str) -> CdrLayout:
    """Layout of /quarter_car/state: one point with slots ``position_<joint>``, ``velocity_<joint>``,
    ``acceleration_<joint>``, ``effort_<joint>`` for the joints sprung, unsprung, tyre (renamed by ``names``)."""
    kinds = ('position', 'velocity', 'acceleration', 'effort')
    fields = _named([f'{kind}_{j}' for kind in kinds for j in QC_JOINTS], names, T_TRAJECTORY)
    n = len(QC_JOINTS)
    return CdrLayout(
        T_TRAJECTORY,
        [
            ('stamp', None),
            ('str', FRAME_QUARTER_CAR),
            ('strseq', QC_JOINTS),
            ('u32', 1),  # one point
            *(('f64seq', fields[i * n : (i + 1) * n]) for i in range(len(kinds))),
            ('i32', 0),
            ('u32', 0),  # time_from_start 0 s
        ],
    )


#: Codec of every per-step topic (the layout this contract publishes), with the contract's field names.
CODECS: dict[str, CdrLayout] = {
    TOPIC_CLOCK: clock_layout(),
    TOPIC_ROAD: joint_state_layout((JOINT_ROAD,), FRAME_ROAD, position_road='zr', velocity_road='vr'),
    TOPIC_REFERENCE: joint_state_layout(
        (JOINT_RRSA, JOINT_SPRUNG),
        position_rrsa='theta_ref',
        velocity_rrsa='omega_ref',
        position_sprung='zs',
        velocity_sprung='vs',
    ),
    TOPIC_MEASURED: joint_state_layout((JOINT_RRSA,), position_rrsa='theta_out', velocity_rrsa='omega_out', effort_rrsa='torque'),
    TOPIC_LOAD_CELL: wrench_layout(FRAME_LOAD_CELL, fx='load_cell'),
    TOPIC_DAMPER_FORCE: wrench_layout(FRAME_SUSPENSION, fz='force'),
    TOPIC_QC_STATE: quarter_car_layout(
        position_sprung='zs',
        position_unsprung='zu',
        position_tyre='zr',
        velocity_sprung='vs',
        velocity_unsprung='vu',
        velocity_tyre='vr',
        acceleration_sprung='acc_s',
        acceleration_unsprung='acc_u',
        effort_tyre='tyre_force',
    ),
    TOPIC_KOLLMORGEN_CURRENT: vector3_layout(FRAME_KOLLMORGEN, x='current', y='current_request', z='target'),
    TOPIC_RRSA_CURRENT: vector3_layout(FRAME_RRSA, x='current'),
    TOPIC_POWER_MECH: vector3_layout(FRAME_POWER, x='power', y='energy'),
    TOPIC_POWER_ELEC: vector3_layout(FRAME_POWER, x='power', y='energy'),
    TOPIC_POWER_LOSS: vector3_layout(FRAME_POWER, x='power', y='energy'),
    TOPIC_DAMPING: vector3_layout(FRAME_BENCH, x='damping', y='step', z='previous'),
    TOPIC_BENCH_LINK: vector3_layout(FRAME_BENCH_IO, x='round_trip', y='misses', z='status'),
}


@dataclass(frozen=True)
class QuarterCarState:
    """The quarter-car quantities carried by /quarter_car/state (SI units)."""

    zs: float
    zu: float
    vs: float
    vu: float
    acc_s: float
    acc_u: float
    ft: float  # tyre force N (>= 0, 0 on lift-off)
    zr: float = 0.0  # road height under the tyre m
    vr: float = 0.0  # road velocity m/s

    @property
    def deflection(self) -> float:
        """Suspension deflection zs - zu (m)."""
        return self.zs - self.zu


def encode_quarter_car_state(k: int, s: QuarterCarState) -> bytes:
    """CDR bytes of /quarter_car/state (same content as :func:`rrsa_msgs_py.contract.quarter_car_state`)."""
    return CODECS[TOPIC_QC_STATE].encode(
        k, zs=s.zs, zu=s.zu, zr=s.zr, vs=s.vs, vu=s.vu, vr=s.vr, acc_s=s.acc_s, acc_u=s.acc_u, tyre_force=s.ft
    )


def decode_quarter_car_state(buf: bytes) -> tuple[int, QuarterCarState]:
    """``(k, QuarterCarState)`` of /quarter_car/state CDR bytes."""
    k, v = CODECS[TOPIC_QC_STATE].decode_named(buf)
    return k, QuarterCarState(v['zs'], v['zu'], v['vs'], v['vu'], v['acc_s'], v['acc_u'], v['tyre_force'], v['zr'], v['vr'])
