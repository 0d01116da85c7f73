"""A relay in front of the live view's Foxglove WebSocket server that ends each connection with a
close frame carrying a status code (pure: sockets and threads of the standard library).

foxglove-sdk (0.30) ends its connections on ``stop()`` with a close frame without a status code:
a client then reports 1005 ("no status received") and cannot tell a server that went away from a
fault. The relay listens on the live view's address, opens one connection to the SDK's server (on
127.0.0.1, a free port) per client and passes the bytes through both ways unchanged, the server's
side frame by frame (RFC 6455 framing: 2 to 14 bytes of header, then the payload). The server's close
frame is passed on with :data:`GOING_AWAY` (1001, "the server is going away") in place of its empty
status, and the client's answer ends the connection; a client still connected when the relay is
closed gets the same frame.

Cost: one more local TCP hop per client and a few us of Python per frame (the view sends some
hundred frames per second); the loop never waits for it (the view's own process, best-effort).
"""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
from typing import IO

#: The status of the close frame sent to a client when the run ends (RFC 6455 7.4.1: going away).
GOING_AWAY = 1001
#: How long a client may take to answer the close frame before its socket is closed, s.
CLOSE_WAIT_S = 1.0
_OP_CLOSE = 0x8


def close_frame(code: int = GOING_AWAY, reason: bytes = b'') -> bytes:
    """A server's close frame (unmasked) with status ``code``."""
    payload = struct.pack('>H', code) + reason[:123]
    return bytes([0x80 | _OP_CLOSE, len(payload)]) + payload


def _read_exact(stream: IO[bytes], n: int) -> bytes:
    data = stream.read(n)
    if data is None or len(data) < n:
        raise EOFError
    return data


def read_frame(stream: IO[bytes]) -> tuple[int, bytes]:
    """One WebSocket frame of ``stream``: (opcode, the frame's bytes as they were). EOFError at the end."""
    head = _read_exact(stream, 2)
    n = head[1] & 0x7F
    ext = b''
    if n == 126:
        ext = _read_exact(stream, 2)
        n = struct.unpack('>H', ext)[0]
    elif n == 127:
        ext = _read_exact(stream, 8)
        n = struct.unpack('>Q', ext)[0]
    mask = _read_exact(stream, 4) if head[1] & 0x80 else b''
    return head[0] & 0x0F, head + ext + mask + _read_exact(stream, n)


class CloseFrameRelay:
    """Listen on ``host``:``port`` (0: a free port, see :attr:`port`) and relay every connection to the
    WebSocket server on 127.0.0.1:``upstream_port``; :meth:`close` ends the remaining connections with a
    close frame of status :data:`GOING_AWAY`."""

    def __init__(self, host: str, port: int, upstream_port: int) -> None:
        self.upstream = ('127.0.0.1', upstream_port)
        self._listen = socket.create_server((host, port), reuse_port=False)
        self.port = int(self._listen.getsockname()[1])
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._closed = threading.Event()
        threading.Thread(target=self._accept, name='ws-close-accept', daemon=True).start()

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                client, _ = self._listen.accept()
            except OSError:  # closed
                return
            try:
                server = socket.create_connection(self.upstream, timeout=5.0)
            except OSError:
                client.close()
                continue
            server.settimeout(None)
            for s in (client, server):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._clients.append(client)
            threading.Thread(target=self._upstream, args=(client, server), name='ws-close-down', daemon=True).start()
            threading.Thread(target=self._downstream, args=(client, server), name='ws-close-up', daemon=True).start()

    @staticmethod
    def _downstream(client: socket.socket, server: socket.socket) -> None:
        """The client's bytes to the server, unchanged (its close answer included)."""
        with contextlib.suppress(OSError):
            while data := client.recv(65536):
                server.sendall(data)
        with contextlib.suppress(OSError):
            server.shutdown(socket.SHUT_WR)

    def _upstream(self, client: socket.socket, server: socket.socket) -> None:
        """The server's bytes to the client: the HTTP upgrade answer, then frame by frame; its close
        frame with a status."""
        stream = server.makefile('rb')
        try:
            head = b''
            while not head.endswith(b'\r\n\r\n'):  # the handshake's answer, as it comes
                byte = stream.read(1)
                if not byte:
                    raise EOFError
                head += byte
            client.sendall(head)
            while True:
                op, frame = read_frame(stream)
                if op == _OP_CLOSE:
                    break
                client.sendall(frame)
        except (EOFError, OSError):
            pass
        self._end(client)
        with contextlib.suppress(OSError):
            server.close()

    def _end(self, client: socket.socket) -> None:
        """Close frame (going away) to ``client``, a moment for its answer, then its socket."""
        with self._lock:
            if client not in self._clients:
                return
            self._clients.remove(client)
        with contextlib.suppress(OSError):
            client.sendall(close_frame())
            client.shutdown(socket.SHUT_WR)
            client.settimeout(CLOSE_WAIT_S)
            while client.recv(4096):
                pass
        with contextlib.suppress(OSError):
            client.close()

    def close(self) -> None:
        """Stop listening; every connection still open gets its close frame."""
        self._closed.set()
        with contextlib.suppress(OSError):
            self._listen.close()
        with self._lock:
            left = list(self._clients)
        for c in left:
            self._end(c)
