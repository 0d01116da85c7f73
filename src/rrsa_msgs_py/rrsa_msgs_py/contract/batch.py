"""Many steps of one fixed-layout topic encoded at once with numpy (pure: numpy + stdlib).

A loop topic's CDR message (:class:`~rrsa_msgs_py.contract.layouts.CdrLayout`) is a constant
template with the stamp and the float64 values at fixed byte offsets (:meth:`CdrLayout.byte_map`).
So ``n`` messages are one ``(n, size)`` uint8 array: the template repeated, the stamps of the
steps and the values written column by column through a structured dtype laid over it. That is
what the recorder does with the steps it takes from the loop's ring: one numpy pass per topic and
batch instead of one ``struct.pack`` per message. Each row is byte for byte
``layout.encode_values(k, *row)`` (the tests check every loop topic, edge steps included).

>>> import numpy as np
>>> from rrsa_msgs_py.contract import CODECS, TOPIC_LOAD_CELL
>>> enc = BatchEncoder(CODECS[TOPIC_LOAD_CELL])
>>> msgs = enc.encode(np.array([0, 7]), np.array([[1.5, 0, 0, 0, 0, 0], [2.5, 0, 0, 0, 0, 0]]))
>>> bytes(msgs[1]) == CODECS[TOPIC_LOAD_CELL].encode_values(7, 2.5, 0, 0, 0, 0, 0)
True
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rrsa_msgs_py.timebase import NS_PER_S, STEP_NS, StampError

from .layouts import CdrLayout, LayoutError

#: Largest step whose stamp fits the int32 ``sec`` of builtin_interfaces/Time.
MAX_STEP = (2**31 - 1) * (NS_PER_S // STEP_NS) + (NS_PER_S // STEP_NS - 1)


def _runs(offsets: tuple[int, ...]) -> list[tuple[int, int, int]]:
    """``[(first field index, count, byte offset)]``: the float offsets grouped into contiguous runs."""
    runs: list[tuple[int, int, int]] = []
    for j, o in enumerate(offsets):
        if runs and runs[-1][2] + 8 * runs[-1][1] == o:
            j0, m, o0 = runs[-1]
            runs[-1] = (j0, m + 1, o0)
        else:
            runs.append((j, 1, o))
    return runs


class BatchEncoder:
    """The batch encoder of one :class:`CdrLayout` (built once per topic; :meth:`encode` per batch).

    ``size`` is the encoded size of one message in bytes (the layout's ``size``: fixed part and the
    zero padding to a multiple of 4).
    """

    def __init__(self, layout: CdrLayout) -> None:
        self.layout = layout
        bm = layout.byte_map()
        self.size = layout.size
        self.n_values = layout.n_values
        template = np.zeros(self.size, dtype=np.uint8)
        template[: bm.size] = np.frombuffer(bm.template, dtype=np.uint8)
        self._template = template
        self._runs = _runs(bm.floats)
        names: list[str] = ['sec', 'nsec']
        formats: list[Any] = ['<i4', '<u4']
        offsets: list[int] = [bm.stamp, bm.stamp + 4]
        for i, (_j0, m, o) in enumerate(self._runs):
            names.append(f'r{i}')
            formats.append(('<f8', (m,)))
            offsets.append(o)
        #: A structured view of one message: its stamp and each run of floats at their byte offsets.
        self.dtype = np.dtype({'names': names, 'formats': formats, 'offsets': offsets, 'itemsize': self.size})

    def encode(self, ks: np.ndarray, values: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The CDR messages of steps ``ks`` (int, shape (n,)) with ``values`` (float64, shape
        (n, n_values), in the layout's :attr:`~CdrLayout.fields` order): a uint8 array of shape
        (n, size) whose row i is ``layout.encode_values(ks[i], *values[i])``.

        ``out`` (uint8, at least (n, size), each row contiguous: it may be a column block of a wider
        array) is filled instead of a new array (the recorder's preallocated records); its first n rows
        are returned. :class:`StampError` for a
        step below 0 or beyond :data:`MAX_STEP`; :class:`LayoutError` for a shape that does not fit.
        """
        ks = np.asarray(ks)
        values = np.asarray(values, dtype=np.float64)
        n = ks.shape[0] if ks.ndim == 1 else -1
        if ks.ndim != 1 or values.shape != (n, self.n_values):
            msg = (
                f'{self.layout.type_name}: steps of shape (n,) and values of shape (n, {self.n_values}) expected, '
                f'got {ks.shape} and {values.shape}'
            )
            raise LayoutError(msg)
        if ks.dtype.kind not in 'iu':
            msg = f'steps must be integers, got {ks.dtype}'
            raise StampError(msg)
        if n and (int(ks.min()) < 0 or int(ks.max()) > MAX_STEP):
            msg = f'steps must be in 0..{MAX_STEP}, got {int(ks.min())}..{int(ks.max())}'
            raise StampError(msg)
        if out is None:
            buf = np.empty((n, self.size), dtype=np.uint8)
        else:
            if out.dtype != np.uint8 or out.ndim != 2 or out.shape[1] != self.size or out.shape[0] < n:
                msg = f'{self.layout.type_name}: out must be uint8 of shape (>= {n}, {self.size}), got {out.dtype} {out.shape}'
                raise LayoutError(msg)
            if out.strides[1] != 1:
                msg = f'{self.layout.type_name}: out must have contiguous rows'
                raise LayoutError(msg)
            buf = out[:n]
        buf[:] = self._template
        rec = buf.view(self.dtype)[:, 0]  # rows may be strided (a column block of the recorder's records)
        ns = ks.astype(np.int64) * STEP_NS
        rec['sec'] = ns // NS_PER_S
        rec['nsec'] = ns % NS_PER_S
        for i, (j0, m, _o) in enumerate(self._runs):
            rec[f'r{i}'] = values[:, j0 : j0 + m]
        return buf

    def encode_bytes(self, ks: np.ndarray, values: np.ndarray) -> list[bytes]:
        """:meth:`encode` as one ``bytes`` per message (for callers that need bytes objects)."""
        buf = self.encode(ks, values)
        data = buf.tobytes()
        s = self.size
        return [data[i * s : (i + 1) * s] for i in range(buf.shape[0])]


#: Encoders of the contract's codecs, built on first use (topic -> BatchEncoder).
_ENCODERS: dict[int, BatchEncoder] = {}


def batch_encoder(layout: CdrLayout) -> BatchEncoder:
    """The (cached) :class:`BatchEncoder` of ``layout``."""
    enc = _ENCODERS.get(id(layout))
    if enc is None or enc.layout is not layout:
        enc = _ENCODERS[id(layout)] = BatchEncoder(layout)
    return enc


__all__ = ['MAX_STEP', 'BatchEncoder', 'batch_encoder']
