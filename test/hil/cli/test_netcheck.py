"""``check_live_port``: the launcher's one-line answer to a ``--live`` port that is busy or no port."""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator

import pytest

from rrsa_hil.netcheck import PortError, check_live_port
from rrsa_hil.output import UsageError


@pytest.fixture
def listening() -> Iterator[int]:
    """A port another program listens on (127.0.0.1)."""
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        s.listen()
        yield int(s.getsockname()[1])


@pytest.fixture
def bound() -> Iterator[int]:
    """A port another program has bound without listening yet (no SO_REUSEADDR)."""
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        yield int(s.getsockname()[1])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def test_a_free_port_passes_and_stays_free() -> None:
    port = _free_port()
    check_live_port(port)
    with socket.socket() as s:  # the check closed its socket: the live view can bind the port
        s.bind(('127.0.0.1', port))
        s.listen()


def test_a_port_another_program_listens_on_is_in_use(listening: int) -> None:
    with pytest.raises(PortError) as info:
        check_live_port(listening)
    assert str(info.value).startswith(f'--live {listening}: port in use')
    assert '\n' not in str(info.value)


def test_a_port_another_program_has_bound_is_in_use(bound: int) -> None:
    with pytest.raises(PortError, match=rf'^--live {bound}: port in use'):
        check_live_port(bound)


def test_a_port_in_use_on_another_host_address_is_free_here(listening: int) -> None:
    # The live view serves on 127.0.0.1: a server on 127.0.0.2 with the same port is no conflict.
    with socket.socket() as other:
        try:
            other.bind(('127.0.0.2', 0))
        except OSError:
            pytest.skip('no 127.0.0.2 on this host')
        other.listen()
        check_live_port(int(other.getsockname()[1]), host='127.0.0.1')


@pytest.mark.parametrize('port', [0, -1, 65536, 70000])
def test_a_number_outside_1_to_65535_is_not_a_port(port: int) -> None:
    with pytest.raises(PortError) as info:
        check_live_port(port)
    assert str(info.value) == f'--live {port}: not a port (1..65535)'


def test_a_flag_is_not_a_port() -> None:
    with pytest.raises(PortError, match='not a port'):
        check_live_port(True)


def test_the_error_is_a_usage_error_named_after_the_option(listening: int) -> None:
    with pytest.raises(UsageError, match=rf'^--port {listening}: '):
        check_live_port(listening, option='--port')


def test_a_host_that_does_not_resolve_is_named() -> None:
    with pytest.raises(PortError, match=r"^--live 8765: cannot serve on host 'no-such-host\.invalid'"):
        check_live_port(8765, host='no-such-host.invalid')


def test_an_address_of_another_machine_is_not_served_here() -> None:
    with pytest.raises(PortError, match=r'^--live 8765: 192\.0\.2\.1 is not an address of this host'):
        check_live_port(8765, host='192.0.2.1')  # TEST-NET-1: never a local address


@pytest.mark.skipif(os.geteuid() == 0, reason='root may bind ports below 1024')
def test_a_privileged_port_needs_root() -> None:
    with pytest.raises(PortError, match=r'^--live 80: not allowed'):
        check_live_port(80)
