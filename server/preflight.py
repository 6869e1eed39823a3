"""Checks ``milr serve`` makes before anything is built: a busy ``--port`` is found before the robot is
connected and torqued, not after (uvicorn binds only once the console is up).

:func:`check_bindable` binds the address the way uvicorn's server will: uvicorn hands ``host`` and
``port`` to asyncio's ``loop.create_server``, which binds one socket per address ``getaddrinfo`` gives
for the host (``localhost`` can be both 127.0.0.1 and ::1), each with ``SO_REUSEADDR`` (and
``IPV6_V6ONLY`` for IPv6), so a port held by a listening socket fails here exactly as it would there,
while one left in TIME_WAIT by the last run does not. The sockets are closed at once. Between this
check and uvicorn's bind another program may still take the port; that rare race fails as before.
"""

from __future__ import annotations

import contextlib
import errno
import socket

from server.settings import Settings


def check_bindable(host: str, port: int, *, what: str = "the console") -> None:
    """Bind every address of ``host``:``port`` as uvicorn will, then release them.

    OSError (with the errno of the failure) naming ``what``, the host and the port: a port in use, an
    address that is not this machine's, a host name that does not resolve.
    """
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except OSError as exc:  # socket.gaierror: a name that does not resolve
        raise OSError(exc.errno, f"{what} cannot listen on {host}:{port}: the host does not resolve "
                                 f"({exc.strerror or exc})") from None
    sockets: list[socket.socket] = []
    try:
        for family, kind, proto, _, address in dict.fromkeys(infos):  # getaddrinfo may repeat one
            sock = socket.socket(family, kind, proto)
            sockets.append(sock)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if family == socket.AF_INET6 and hasattr(socket, "IPPROTO_IPV6"):
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            try:
                sock.bind(address)
            except OSError as exc:
                shown = f"[{address[0]}]" if family == socket.AF_INET6 else address[0]
                why = "the port is in use" if exc.errno == errno.EADDRINUSE else exc.strerror or exc
                raise OSError(exc.errno, f"{what} cannot listen on {host}:{port} ({shown}:{port}): {why}; "
                                         f"nothing was started") from None
    finally:
        for sock in sockets:
            with contextlib.suppress(OSError):
                sock.close()


def check_ports(settings: Settings) -> None:
    """Every port ``milr serve`` will listen on, before it builds anything: the console's ``--host``:
    ``--port`` and, when on, the live Foxglove port (on the host it will use). OSError names the first
    that cannot be bound."""
    from server.api.auth import is_loopback
    from server.trials.live import live_host

    host = settings.server.host
    check_bindable(host, settings.server.port)
    foxglove_port = settings.server.foxglove_port
    if foxglove_port is not None:
        live = live_host(host, token=not is_loopback(host))
        check_bindable(live, foxglove_port, what="the live Foxglove stream")
