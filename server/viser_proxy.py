"""One port for everything: viser's client under ``/viser/`` and its WebSocket at ``/viser``.

viser listens on 127.0.0.1 only. The FastAPI app serves viser's bundled client
(one self-contained ``index.html``) from the installed package and bridges the
WebSocket to the loopback viser server, frame for frame, with the ``viser-v*``
subprotocol passed through. The viser client derives its socket URL from the page
URL (``http://host/viser/?q`` -> ``ws://host/viser``), so no client change is needed.

With auth on, both routes demand the same token as the REST API
(``server.auth``). A page opened with ``?token=`` gets the ``milr_token`` cookie
from the app's auth middleware, so the viser client's WebSocket (whose URL drops
the query) carries the token too.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from pathlib import Path

import viser
import websockets
from fastapi import FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, RedirectResponse, Response
from starlette.requests import HTTPConnection
from starlette.routing import BaseRoute
from websockets.asyncio.client import connect as ws_connect

from server.auth import token_ok

logger = logging.getLogger(__name__)

VISER_CLIENT_DIR = Path(viser.__file__).resolve().parent / "client" / "build"
"""viser's prebuilt client bundle (ships with the wheel)."""

_POLICY_VIOLATION = 1008


def _authorised(conn: HTTPConnection, token: str | None) -> bool:
    # The app's TokenAuthMiddleware checks first; checking here too keeps the proxy safe on its own.
    return token_ok(conn.headers, conn.query_params, conn.cookies, token)


def _client_file(relpath: str) -> Path | None:
    """The bundle file for a URL path, or None; never anything outside the bundle."""
    parts = [p for p in relpath.split("/") if p and p != "."]
    if any(p == ".." or "\\" in p for p in parts):
        return None
    path = VISER_CLIENT_DIR.joinpath(*parts) if parts else VISER_CLIENT_DIR / "index.html"
    return path if path.is_file() else None


async def _pump_client_to_viser(client: WebSocket, upstream: websockets.ClientConnection) -> None:
    while True:
        message = await client.receive()
        if message["type"] == "websocket.disconnect":
            return
        if message.get("bytes") is not None:
            await upstream.send(message["bytes"])
        elif message.get("text") is not None:
            await upstream.send(message["text"])


async def _pump_viser_to_client(upstream: websockets.ClientConnection, client: WebSocket) -> None:
    async for frame in upstream:
        if isinstance(frame, bytes):
            await client.send_bytes(frame)
        else:
            await client.send_text(frame)


def install_viser_proxy(app: FastAPI, *, viser_port: int, token: str | None) -> None:
    """Add ``/viser/`` (the client) and the ``/viser`` WebSocket bridge to ``app``.

    The routes go in front of the app's other routes so that a static mount at
    ``/`` cannot shadow them.
    """
    n_before = len(app.router.routes)
    upstream_url = f"ws://127.0.0.1:{viser_port}"

    @app.get("/viser", include_in_schema=False)
    async def viser_redirect(request: Request) -> Response:
        query = request.url.query
        return RedirectResponse("/viser/" + (f"?{query}" if query else ""), status_code=307)

    @app.api_route("/viser/{relpath:path}", methods=["GET", "HEAD"], include_in_schema=False)
    async def viser_client(request: Request, relpath: str) -> Response:
        if not _authorised(request, token):
            raise HTTPException(status_code=401, detail="missing or wrong token")
        path = _client_file(relpath)
        if path is None:
            raise HTTPException(status_code=404, detail=f"no such file in the viser client: {relpath!r}")
        return FileResponse(path, headers={"Cache-Control": "no-cache"})

    @app.websocket("/viser")
    async def viser_socket(client: WebSocket) -> None:
        if not _authorised(client, token):
            await client.close(code=_POLICY_VIOLATION, reason="missing or wrong token")
            return
        requested = list(client.scope.get("subprotocols", []))
        try:
            upstream = await ws_connect(
                upstream_url,
                subprotocols=requested or None,  # type: ignore[arg-type]
                max_size=None,
                compression=None,
                open_timeout=5,
            )
        except (OSError, websockets.WebSocketException, TimeoutError) as exc:
            logger.error("viser proxy: cannot reach viser at %s: %s", upstream_url, exc)
            await client.close(code=1011, reason="3D scene server unavailable")
            return
        async with upstream:
            await client.accept(subprotocol=upstream.subprotocol)
            tasks = [
                asyncio.create_task(_pump_client_to_viser(client, upstream)),
                asyncio.create_task(_pump_viser_to_client(upstream, client)),
            ]
            try:
                done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            finally:
                for task in tasks:
                    task.cancel()
                await asyncio.gather(*tasks, return_exceptions=True)
            for task in done:
                exc = task.exception()
                if isinstance(exc, WebSocketDisconnect | websockets.ConnectionClosed):
                    logger.debug("viser proxy: peer closed: %r", exc)
                elif exc is not None:
                    logger.error("viser proxy: bridge failed: %r", exc)
            # Pass viser's close code through (it uses 1002 for a client/server version mismatch).
            code = upstream.close_code if upstream.close_code is not None else 1000
            reason = upstream.close_reason or ""
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):
            await client.close(code=code if code != 1005 else 1000, reason=reason)

    new_routes: list[BaseRoute] = app.router.routes[n_before:]
    del app.router.routes[n_before:]
    app.router.routes[0:0] = new_routes
