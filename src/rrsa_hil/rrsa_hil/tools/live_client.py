"""A minimal Foxglove WebSocket client for tests and the bench.

foxglove-sdk 0.30 serves the subprotocol ``foxglove.sdk.v1`` only (it refuses a handshake that
offers nothing but the older ``foxglove.websocket.v1``, 400); its messages are those of
``foxglove.websocket.v1`` (serverInfo, advertise, subscribe, binary message data). The client
offers both, the newer first.

Connects to a live view (:mod:`rrsa_hil.nodes.live_view`), reads the advertised channels,
subscribes to some of them and collects their JSON messages with the log time of each.
"""

from __future__ import annotations

import contextlib
import json
import struct
import time
from dataclasses import dataclass, field
from typing import Any

import websocket

SUBPROTOCOLS = ['foxglove.sdk.v1', 'foxglove.websocket.v1']
#: Binary opcode of a message data frame (server to client).
OP_MESSAGE_DATA = 0x01
_DATA_HEAD = struct.Struct('<BIQ')


class LiveClientError(RuntimeError):
    pass


@dataclass
class Received:
    """What a client got: channels advertised (topic -> channel description) and messages per topic."""

    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: topic -> [(log_time ns, JSON message)] (channels of encoding json).
    messages: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict)
    #: topic -> [(log_time ns, payload)] (other encodings: protobuf for the Log channel).
    raw: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)


class LiveClient:
    """One connection to a Foxglove WebSocket server."""

    def __init__(self, url: str, timeout: float = 10.0) -> None:
        """Connect to ``url`` (``ws://127.0.0.1:8765``), retrying until ``timeout`` s (the server may still be starting)."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.ws = websocket.create_connection(url, subprotocols=SUBPROTOCOLS, timeout=1.0)
                break
            except OSError as exc:  # refused: not listening yet
                if time.monotonic() > deadline:
                    msg = f'cannot connect to {url}: {exc}'
                    raise LiveClientError(msg) from None
                time.sleep(0.1)
        self.got = Received()
        #: The status of the server's close frame (1005: a close frame without one; None: no close
        #: frame yet, or the connection ended without one).
        self.close_code: int | None = None
        self._subs: dict[int, str] = {}
        self._by_id: dict[int, str] = {}

    def poll(self, timeout: float = 0.5) -> bool:
        """Read one frame (up to ``timeout`` s); False once the server has closed the connection."""
        self.ws.settimeout(timeout)
        try:
            opcode, data = self.ws.recv_data()
        except websocket.WebSocketTimeoutException:
            return True
        except (websocket.WebSocketConnectionClosedException, OSError):
            return False
        if opcode == websocket.ABNF.OPCODE_CLOSE:
            self.close_code = int.from_bytes(data[:2], 'big') if len(data) >= 2 else 1005
            return False
        if opcode == websocket.ABNF.OPCODE_TEXT:
            msg = json.loads(data)
            if msg.get('op') == 'advertise':
                for ch in msg['channels']:
                    self.got.channels[ch['topic']] = ch
                    self._by_id[ch['id']] = ch['topic']
        elif opcode == websocket.ABNF.OPCODE_BINARY and data and data[0] == OP_MESSAGE_DATA:
            _, sub, log_time = _DATA_HEAD.unpack_from(data)
            topic = self._subs.get(sub)
            payload = bytes(data[_DATA_HEAD.size :])
            if topic is not None and self.got.channels[topic].get('encoding') == 'json':
                self.got.messages.setdefault(topic, []).append((log_time, json.loads(payload)))
            elif topic is not None:
                self.got.raw.setdefault(topic, []).append((log_time, payload))
        return True

    def wait_channels(self, topics: list[str], timeout: float = 10.0) -> None:
        """Until every topic of ``topics`` is advertised (LiveClientError after ``timeout`` s)."""
        deadline = time.monotonic() + timeout
        while not all(t in self.got.channels for t in topics):
            if time.monotonic() > deadline or not self.poll(0.2):
                missing = [t for t in topics if t not in self.got.channels]
                msg = f'channels not advertised: {", ".join(missing)}'
                raise LiveClientError(msg)

    def subscribe(self, topics: list[str]) -> None:
        """Subscribe to advertised ``topics``."""
        subs = []
        for topic in topics:
            sid = len(self._subs) + 1
            self._subs[sid] = topic
            subs.append({'id': sid, 'channelId': self.got.channels[topic]['id']})
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))

    def run(self, until: float) -> None:
        """Read frames until the wall-clock ``until`` (time.monotonic) or the server closes."""
        while time.monotonic() < until and self.poll(0.2):
            pass

    def close(self) -> None:
        with contextlib.suppress(OSError, websocket.WebSocketException):
            self.ws.close()
