"""Is a TCP port free to serve on? Checked by the launcher before ``--live PORT`` starts anything.

The live view (:mod:`rrsa_hil.nodes.live_view`) finds out only once it runs, and then says so in its
log file; the run script's user would read "live view ended (died (exit code 2))". Standard library
only (no rclpy), so the launcher checks before any node starts and answers in one line.
"""

from __future__ import annotations

import errno
import socket

from rrsa_hil.output import UsageError

#: Where the live view serves by default (its parameter ``host``).
DEFAULT_HOST = '127.0.0.1'


class PortError(UsageError):
    """A ``--live`` port that is no port, or on which nothing can be served (exit code 2)."""


def check_live_port(port: int, host: str = DEFAULT_HOST, option: str = '--live') -> None:
    """Refuse (:class:`PortError`, one line naming ``option`` and the port) a ``port`` that is not in
    1..65535, that another program listens on, or that this user may not bind (below 1024 without
    root); ``host`` is the address the server will listen on.

    Checked by binding a TCP socket there as the live view's server does (SO_REUSEADDR: a port
    with connections of a previous run in TIME_WAIT is free) and closing it again at once.
    """
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        msg = f'{option} {port}: not a port (1..65535)'
        raise PortError(msg)
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (OSError, UnicodeError) as exc:
        msg = f'{option} {port}: cannot serve on host {host!r}: {exc}'
        raise PortError(msg) from None
    family, kind, proto, _, addr = infos[0]
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError as exc:
            raise PortError(_why(option, port, host, exc)) from None


def _why(option: str, port: int, host: str, exc: OSError) -> str:
    if exc.errno == errno.EADDRINUSE:
        return f'{option} {port}: port in use on {host} (another program listens there); pick another port'
    if exc.errno == errno.EACCES:
        return f'{option} {port}: not allowed to serve on {host}:{port} (ports below 1024 need root); pick another port'
    if exc.errno == errno.EADDRNOTAVAIL:
        return f'{option} {port}: {host} is not an address of this host'
    return f'{option} {port}: cannot serve on {host}:{port}: {exc.strerror or exc}'
