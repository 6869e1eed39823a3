"""``HookedServer`` (server/api/compat_uvicorn.py), the uvicorn server ``milr serve`` runs: it calls its
start hook once it listens, awaits its shutdown hook before it stops serving, and leaves the process's
signal handlers alone (the console's own handler owns SIGINT and SIGTERM)."""

from __future__ import annotations

import asyncio
import signal
import socket
import threading
import urllib.request

import pytest
import uvicorn

from server.api.compat_uvicorn import HookedServer
from tests.conftest import wait_until

pytestmark = pytest.mark.integration


async def _app(scope: dict, receive: object, send: object) -> None:
    assert scope["type"] == "http"
    await send({"type": "http.response.start", "status": 200, "headers": []})  # type: ignore[operator]
    await send({"type": "http.response.body", "body": b"ok"})  # type: ignore[operator]


def test_hooks_run_in_order_and_no_signal_handler_is_installed() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    events: list[str] = []

    async def before_shutdown() -> None:
        await asyncio.sleep(0)
        events.append("before_shutdown")

    server = HookedServer(uvicorn.Config(_app, host="127.0.0.1", port=port, log_level="warning",
                                         lifespan="off"),
                          on_started=lambda cfg: events.append(f"started {cfg.port}"),
                          before_shutdown=before_shutdown)
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        wait_until(lambda: events, what="the start hook")
        assert events == [f"started {port}"]
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as reply:
            assert reply.read() == b"ok"  # it serves once the hook has run
        assert {sig: signal.getsignal(sig) for sig in handlers} == handlers
    finally:
        server.should_exit = True
        thread.join(10)
    assert not thread.is_alive()
    assert events == [f"started {port}", "before_shutdown"]
