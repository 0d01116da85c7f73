"""Who published a message: the recorder keeps only messages of its own run's nodes.

rclpy (Jazzy) hands a subscription's message info without the publisher's GID, so the recorder
takes its messages through rcl itself (``rcl_take_serialized_message``, through ctypes, from the
librcl of the rclpy install): the same raw CDR bytes rclpy gives, plus ``rmw_message_info_t``,
whose ``publisher_gid`` names the writer. The graph (``get_publishers_info_by_topic``, what
``ros2 topic info -v`` shows) maps each writer's GID to its node; a message is kept when that node
is one of :data:`OWN_NODES` (in the root namespace), and dropped otherwise. Each foreign writer is
named once in the log; :attr:`SourceFilter.foreign` counts what was dropped per writer.

A writer the graph does not know yet (its discovery can be behind its first data, by seconds on a
loaded machine) is looked up again for up to :data:`LEARN_WAIT_S`. A message of one still unknown
then is held, on the topics that are not per step (``hold``: the damping events, parameter events,
diagnostics), until :meth:`SourceFilter.release` finds its node: recorded if the node is the run's,
dropped and counted if not; at the bag's end one still unnamed is recorded (a run's own data is never
dropped for the graph's lag) and said so. A per-step message of an unknown writer is kept at once (its
step is counted on arrival; no foreign writer of those has been seen).

Cost: one take is about 5 us (rclpy's is 1 to 2 us): a few tens of us per step for the recorder.
"""

from __future__ import annotations

import ctypes
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rrsa_msgs_py import contract as C

#: Nodes whose messages a recorder keeps: the graph's (every node of the contract, bench_io included),
#: the live view and the bag player (a replay
#: recorded again). Anything else on the recorded topics (a stray publisher, ``ros2 topic pub``,
#: another program's ``/parameter_events``) is not of the run.
OWN_NODES = frozenset({*C.NODE_PACKAGES, 'live_view', 'bag_player'})
#: How long a writer the graph does not know yet is looked up again, s.
LEARN_WAIT_S = 0.2
#: How rmw names a writer's node before it knows it.
_UNKNOWN = '_NODE_NAME_UNKNOWN_'
#: ``RCL_RET_OK``.
_OK = 0
#: Bytes of a GID compared (``RMW_GID_STORAGE_SIZE`` of Jazzy).
GID_BYTES = 16


class _Allocator(ctypes.Structure):
    _fields_ = [
        ('allocate', ctypes.c_void_p),
        ('deallocate', ctypes.c_void_p),
        ('reallocate', ctypes.c_void_p),
        ('zero_allocate', ctypes.c_void_p),
        ('state', ctypes.c_void_p),
    ]


class _Bytes(ctypes.Structure):  # rcutils_uint8_array_t (rmw_serialized_message_t)
    _fields_ = [
        ('buffer', ctypes.POINTER(ctypes.c_uint8)),
        ('buffer_length', ctypes.c_size_t),
        ('buffer_capacity', ctypes.c_size_t),
        ('allocator', _Allocator),
    ]


class _Gid(ctypes.Structure):  # rmw_gid_t
    _fields_ = [('implementation_identifier', ctypes.c_char_p), ('data', ctypes.c_uint8 * GID_BYTES)]


class _Info(ctypes.Structure):  # rmw_message_info_t
    _fields_ = [
        ('source_timestamp', ctypes.c_int64),
        ('received_timestamp', ctypes.c_int64),
        ('publication_sequence_number', ctypes.c_uint64),
        ('reception_sequence_number', ctypes.c_uint64),
        ('publisher_gid', _Gid),
        ('from_intra_process', ctypes.c_bool),
    ]


def _library(name: str) -> ctypes.CDLL:
    """``lib<name>.so`` of the rclpy install (the venv's lib folder), else the loader's search path."""
    here = Path(sys.prefix) / 'lib' / f'lib{name}.so'
    return ctypes.CDLL(str(here) if here.is_file() else f'lib{name}.so')


class SourceFilter:
    """Takes for the recorder's subscriptions that drop what foreign writers sent.

    ``node``: the recorder (its graph view); ``warn``: called once per foreign writer with a line
    naming the topic and the node."""

    def __init__(
        self, node: Any, warn: Callable[[str], None], own: frozenset[str] = OWN_NODES, hold: frozenset[str] = frozenset()
    ) -> None:
        self.node = node
        self.warn = warn
        self.own = own
        self.hold = hold
        #: Writer GID -> (topic, message) held while the graph does not name the writer.
        self.held: dict[bytes, list[tuple[str, bytes]]] = {}
        rcl, rcutils = _library('rcl'), _library('rcutils')
        self._take = rcl.rcl_take_serialized_message
        self._take.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Bytes), ctypes.POINTER(_Info), ctypes.c_void_p]
        self._take.restype = ctypes.c_int
        rcutils.rcutils_get_default_allocator.restype = _Allocator
        init = rcutils.rcutils_uint8_array_init
        init.argtypes = [ctypes.POINTER(_Bytes), ctypes.c_size_t, ctypes.POINTER(_Allocator)]
        self._alloc = rcutils.rcutils_get_default_allocator()
        self._msg = _Bytes()
        if init(ctypes.byref(self._msg), 0, ctypes.byref(self._alloc)) != _OK:
            msg = 'cannot allocate the message buffer of rcl_take_serialized_message'
            raise MemoryError(msg)
        self._fini = rcutils.rcutils_uint8_array_fini
        self._info = _Info()
        #: Writer GID -> whether it is one of the run's own nodes.
        self._known: dict[bytes, bool] = {}
        #: Foreign writers named in the log already.
        self._warned: set[bytes] = set()
        #: Writer GID -> its node's full name (as the graph named it).
        self._names: dict[bytes, str] = {}
        #: (topic, node) of each foreign writer -> messages dropped.
        self.foreign: dict[tuple[str, str], int] = {}

    def close(self) -> None:
        if self._msg.buffer:
            self._fini(ctypes.byref(self._msg))
            self._msg.buffer = None

    @property
    def dropped(self) -> int:
        """Messages of foreign writers not recorded."""
        return sum(self.foreign.values())

    def take_for(self, sub: Any, topic: str) -> Callable[[Any, bool], tuple[bytes, None] | None]:
        """A drop-in for ``sub.handle.take_message(type, raw=True)``: the next message of an own
        writer as ``(bytes, None)``, None when there is none (foreign ones are taken and dropped)."""
        take, string_at = self._take, ctypes.string_at
        msg, info = self._msg, self._info
        bm, bi = ctypes.byref(msg), ctypes.byref(info)
        known = self._known
        held, hold = self.held, self.hold
        ptr: list[int] = []

        def take_own(typ: Any, raw: bool) -> tuple[bytes, None] | None:
            if not ptr:
                ptr.append(sub.handle.pointer)
            p = ptr[0]
            while True:
                if take(p, bm, bi, None) != _OK:
                    return None
                data = string_at(msg.buffer, msg.buffer_length)
                gid = bytes(info.publisher_gid.data)
                own = known.get(gid)
                if own is None and gid in held:
                    held[gid].append((topic, data))  # release() asks the graph again
                    continue
                if own is None:
                    own = self._learn(topic, gid)
                if own is None and topic in hold:
                    held[gid] = [(topic, data)]
                    continue
                if own is None or own:
                    return data, None
                key = (topic, self._names.get(gid, 'a publisher the graph does not know'))
                self.foreign[key] = self.foreign.get(key, 0) + 1

        return take_own

    def _learn(self, topic: str, gid: bytes, wait: float = LEARN_WAIT_S) -> bool | None:
        """Whether writer ``gid`` of ``topic`` is an own node's, from the graph (looked up again for up to
        ``wait`` s while the graph does not know it; None: still unknown); a foreign one is named once."""
        deadline = time.monotonic() + wait
        while True:
            for i in self.node.get_publishers_info_by_topic(topic):
                g = bytes(i.endpoint_gid)[:GID_BYTES]
                # The graph may know a writer before its node's name (rmw's "_NODE_NAME_UNKNOWN_"): not yet.
                if g in self._known or i.node_name.startswith(_UNKNOWN):
                    continue
                ns = i.node_namespace
                self._names[g] = f'{ns.rstrip("/")}/{i.node_name}'
                self._known[g] = ns == '/' and i.node_name in self.own
            if gid in self._known:
                break
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.005)
        own = self._known[gid]
        if not own:
            self._name_foreign(topic, gid)
        return own

    def _name_foreign(self, topic: str, gid: bytes) -> None:
        """The log line of a foreign writer, once per writer."""
        if gid in self._warned:
            return
        self._warned.add(gid)
        name = self._names.setdefault(gid, 'a publisher the graph does not know')
        self.warn(f'{topic}: messages of {name}, which is not a node of this run: not recorded')

    def release(self, deliver: Callable[[str, bytes], None], final: bool = False) -> None:
        """The held messages of each writer the graph now names: ``deliver(topic, message)`` for the run's
        own, counted in :attr:`foreign` for another's. ``final`` (the bag's end): a writer still unnamed
        is delivered too, with one line."""
        for gid in list(self.held):
            topic = self.held[gid][0][0]
            own = self._known.get(gid)
            if own is None:
                own = self._learn(topic, gid, wait=0.0)
            if own is None and not final:
                continue
            messages = self.held.pop(gid)
            if own is None:
                topics = ', '.join(sorted({t for t, _ in messages}))
                self.warn(f'{topics}: {len(messages)} message(s) of a publisher the graph never named: recorded')
            if own is None or own:
                for t, data in messages:
                    deliver(t, data)
                continue
            self._name_foreign(topic, gid)
            for t, _ in messages:
                key = (t, self._names.get(gid, 'a publisher the graph does not know'))
                self.foreign[key] = self.foreign.get(key, 0) + 1
