"""uvicorn still has every internal ``server.api.compat_uvicorn`` relies on, in the shape it needs.

Each assertion names the installed version and what changed, so an upgrade fails here, clearly, rather
than as a slowloris deadline that never fires or a secret left in the access log."""

from __future__ import annotations

import asyncio
import inspect
import logging

import pytest
import uvicorn
from uvicorn.protocols.http import h11_impl
from uvicorn.protocols.websockets import websockets_sansio_impl

from server.api import compat_uvicorn as compat
from server.api.http_limits import BoundedH11Protocol
from server.api.logs import OneLineClientErrors, QuietPolls

pytestmark = pytest.mark.unit

VERSION = f"uvicorn {compat.installed_version()} (checked on {compat.CHECKED_ON})"


def test_h11_protocol_is_where_the_bounded_protocol_imports_it() -> None:
    assert compat.H11Protocol is h11_impl.H11Protocol, f"{VERSION}: H11Protocol moved"
    assert issubclass(BoundedH11Protocol, h11_impl.H11Protocol)


@pytest.mark.parametrize("name", compat.H11_HOOKS)
def test_h11_hooks(name: str) -> None:
    method = getattr(h11_impl.H11Protocol, name, None)
    assert callable(method), f"{VERSION}: H11Protocol.{name} is gone (BoundedH11Protocol extends it)"
    ours = inspect.signature(getattr(BoundedH11Protocol, name))
    assert list(inspect.signature(method).parameters) == list(ours.parameters), (
        f"{VERSION}: H11Protocol.{name}{inspect.signature(method)} no longer takes what BoundedH11Protocol "
        f"passes on{ours}")


def test_h11_calls_the_hooks_and_keeps_the_state() -> None:
    src = inspect.getsource(h11_impl.H11Protocol)
    for hook in ("on_response_complete", "handle_websocket_upgrade"):
        assert f"self.{hook}" in src or f"{hook}=" in src or f"{hook}," in src, (
            f"{VERSION}: H11Protocol no longer calls {hook} itself (the headers deadline would not be "
            "re-armed or disarmed)")
    for name in compat.H11_STATE:
        assert f"self.{name} =" in src or f"self.{name}:" in src, (
            f"{VERSION}: H11Protocol no longer sets self.{name} (BoundedH11Protocol reads it)")


def test_h11_protocol_builds_with_the_state() -> None:
    loop = asyncio.new_event_loop()
    try:
        config = uvicorn.Config(app=lambda scope, receive, send: None, http=BoundedH11Protocol)
        config.load()
        protocol = BoundedH11Protocol(config=config, server_state=uvicorn.server.ServerState(), app_state={},
                                      _loop=loop)
        assert protocol.loop is loop and protocol.cycle is None, (
            f"{VERSION}: a new H11Protocol has no loop or cycle attribute")
    finally:
        loop.close()


def test_access_record_shape() -> None:
    src = inspect.getsource(h11_impl)
    assert "'%s - \"%s %s HTTP/%s\" %d'" in src, (
        f"{VERSION}: the access log's format changed from (client, method, path, HTTP version, status): "
        "QuietPolls and RedactSecrets read those arguments by position")
    record = logging.LogRecord("uvicorn.access", logging.INFO, "", 0, '%s - "%s %s HTTP/%s" %d',
                               ("127.0.0.1:5", "GET", "/api/scene?x=1", "1.1", 200), None)
    assert len(record.args or ()) == compat.ACCESS_ARGS  # type: ignore[arg-type]
    assert not QuietPolls().filter(record)


def test_invalid_utf8_message() -> None:
    assert compat.INVALID_UTF8_MESSAGE in inspect.getsource(websockets_sansio_impl), (
        f"{VERSION}: uvicorn's WebSocket protocol no longer logs {compat.INVALID_UTF8_MESSAGE!r}: "
        "OneLineClientErrors would let its traceback through")
    assert compat.INVALID_UTF8_MESSAGE in OneLineClientErrors.MESSAGES


@pytest.mark.parametrize("name", compat.SERVER_HOOKS)
def test_server_hooks(name: str) -> None:
    """HookedServer overrides these; uvicorn.Server.serve must still go through them."""
    assert callable(getattr(uvicorn.Server, name, None)), f"{VERSION}: uvicorn.Server.{name} is gone"
    src = inspect.getsource(uvicorn.Server)
    assert f"self.{name}(" in src, f"{VERSION}: uvicorn.Server no longer calls self.{name}()"
    if name != "capture_signals":
        params = list(inspect.signature(getattr(uvicorn.Server, name)).parameters)
        assert params == ["self", "sockets"], f"{VERSION}: uvicorn.Server.{name}{params} takes no sockets"


def test_server_state() -> None:
    server = uvicorn.Server(uvicorn.Config(app=lambda scope, receive, send: None))
    for name in ("started", "should_exit", "config"):
        assert hasattr(server, name), f"{VERSION}: uvicorn.Server has no {name} (server/app.py uses it)"
    assert server.started is False and server.should_exit is False
    assert "self.started = True" in inspect.getsource(uvicorn.Server.startup), (
        f"{VERSION}: uvicorn.Server.startup no longer sets started (the 3D scene would never start)")
    assert "should_exit" in inspect.getsource(uvicorn.Server.main_loop), (
        f"{VERSION}: uvicorn.Server's main loop no longer polls should_exit (a signal would not stop it)")
