"""``server.preflight``: the ports ``milr serve`` will listen on are checked before anything is built, by
binding them as uvicorn will (a real uvicorn on the port is what "busy" means here)."""

from __future__ import annotations

import errno
import socket
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from fastapi import FastAPI

from server.preflight import check_bindable, check_ports
from server.settings import Settings, load_settings
from tests.conftest import live_server

pytestmark = pytest.mark.integration


@contextmanager
def _listening(host: str = "127.0.0.1") -> Iterator[int]:
    """Another program's listening socket, bound as uvicorn binds (SO_REUSEADDR)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, 0))
    sock.listen()
    try:
        yield sock.getsockname()[1]
    finally:
        sock.close()


def test_a_port_another_server_listens_on_is_refused_naming_the_host_and_the_port() -> None:
    with live_server(FastAPI()) as url:  # a real uvicorn holds the port
        port = int(url.rsplit(":", 1)[1])
        with pytest.raises(OSError) as info:
            check_bindable("127.0.0.1", port)
        assert info.value.errno == errno.EADDRINUSE
        assert str(info.value) == (f"[Errno {errno.EADDRINUSE}] the console cannot listen on "
                                   f"127.0.0.1:{port} (127.0.0.1:{port}): the port is in use; nothing was "
                                   f"started")
    # Once it has stopped, the check passes, and releases the port: uvicorn can bind it right after.
    check_bindable("127.0.0.1", port)
    with live_server(FastAPI(), port=port) as again:
        assert again.endswith(f":{port}")


def test_localhost_is_every_address_it_resolves_to() -> None:
    with _listening("127.0.0.1") as port, \
            pytest.raises(OSError, match=rf"cannot listen on localhost:{port} \(127\.0\.0\.1:{port}\)"):
        check_bindable("localhost", port)


def test_an_address_that_is_not_this_machines_or_does_not_resolve_is_refused() -> None:
    with pytest.raises(OSError, match=r"cannot listen on 192\.0\.2\.1:8000 .*nothing was started"):
        check_bindable("192.0.2.1", 8000)  # TEST-NET-1: never a local address; only bound, nothing is sent
    with pytest.raises(OSError, match=r"cannot listen on no-such-host\.invalid:8000: the host does not "
                                      r"resolve"):
        check_bindable("no-such-host.invalid", 8000)


def _serving(port: int, foxglove_port: int) -> Settings:
    return load_settings(overrides={"server.port": port, "server.foxglove_port": foxglove_port})


def test_check_ports_covers_the_console_and_the_live_foxglove_port() -> None:
    with _listening() as one, _listening() as two:
        pass  # two ports that were free a moment ago (their sockets are closed now)
    check_ports(_serving(one, two))
    with _listening() as taken:
        with pytest.raises(OSError, match=rf"^\[Errno \d+\] the console cannot listen on "
                                          rf"127\.0\.0\.1:{taken} "):
            check_ports(_serving(taken, two))
        with pytest.raises(OSError, match=rf"^\[Errno \d+\] the live Foxglove stream cannot listen on "
                                          rf"127\.0\.0\.1:{taken} "):
            check_ports(_serving(one, taken))
