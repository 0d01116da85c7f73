"""The live view ends its clients' connections with a close frame that has a status (1001, going
away), where foxglove-sdk's own stop sends one without (a client sees 1005)."""

from __future__ import annotations

import socket
import struct
import time

import foxglove
import pytest
import websocket

from rrsa_hil.nodes.ws_close import GOING_AWAY, CloseFrameRelay, close_frame
from rrsa_hil.tools.live_client import SUBPROTOCOLS, LiveClient


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def test_a_close_frame_carries_its_status_big_endian() -> None:
    assert close_frame() == bytes([0x88, 2]) + struct.pack('>H', 1001)
    assert close_frame(1000, b'bye') == bytes([0x88, 5]) + struct.pack('>H', 1000) + b'bye'


@pytest.mark.parametrize('how', ['server_stops', 'relay_closes'])
def test_a_client_of_the_relay_gets_the_channels_and_then_a_close_frame_with_1001(how: str) -> None:
    server = foxglove.start_server(name='test', host='127.0.0.1', port=0)
    relay = CloseFrameRelay('127.0.0.1', _free_port(), server.port)
    try:
        channel = foxglove.Channel('/t', schema={'type': 'object'})
        client = LiveClient(f'ws://127.0.0.1:{relay.port}', timeout=10.0)
        client.wait_channels(['/t'], timeout=10.0)
        client.subscribe(['/t'])
        deadline = time.monotonic() + 20.0  # a bound on a broken relay, not a timing check
        # The server takes the subscription on its own thread: until a probe comes back, a message logged
        # has no subscriber yet and is dropped.
        while not client.got.messages.get('/t') and time.monotonic() < deadline:
            channel.log({'k': -1}, log_time=0)
            client.poll(0.1)
        for k in range(5):  # frames pass through unchanged (payloads of 1, 2 and 8 length bytes)
            channel.log({'k': k, 'pad': 'x' * (10**k)}, log_time=k)

        def data() -> list[int]:
            return [m['k'] for _, m in client.got.messages.get('/t', []) if m['k'] >= 0]

        while len(data()) < 5 and client.poll(0.5) and time.monotonic() < deadline:
            pass
        assert data() == list(range(5))
        if how == 'server_stops':
            server.stop()  # the live view's end: the SDK closes, the relay passes it on with a status
        else:
            relay.close()
        deadline = time.monotonic() + 20.0
        while client.poll(0.5) and time.monotonic() < deadline:
            pass
        assert client.close_code == GOING_AWAY
        client.close()
    finally:
        server.stop()
        relay.close()


def test_the_sdk_alone_closes_without_a_status() -> None:
    """Why the relay exists: without it a client sees 1005 (no status), as the issue found."""
    server = foxglove.start_server(name='test', host='127.0.0.1', port=0)
    try:
        ws = websocket.create_connection(f'ws://127.0.0.1:{server.port}', subprotocols=SUBPROTOCOLS, timeout=5)
        ws.recv()  # serverInfo
        server.stop()
        while True:
            op, data = ws.recv_data()
            if op == websocket.ABNF.OPCODE_CLOSE:
                break
        assert len(data) < 2  # no status code
    finally:
        server.stop()
