"""One port for everything: viser's client under ``/viser/`` and its WebSocket at ``/viser``, as a router.

viser listens on 127.0.0.1 only. This router serves viser's bundled client (one self-contained
``index.html``) from the installed package and bridges the WebSocket to the loopback viser server,
frame for frame, with the ``viser-v*`` subprotocol passed through. The viser client derives its socket
URL from the page URL (``http://host/viser/?q`` -> ``ws://host/viser``), so no client change is needed.

With auth on, every route demands the same token as the REST API (``server.api.auth``). A page opened
with ``?token=`` gets the ``milr_token`` cookie, so the viser client's WebSocket (whose URL drops the
query) carries the token too.

One operator, one lease: the page sets the ``milr_session`` cookie, and the iframe's WebSocket
handshake carries it here. The bridge tells viser whose socket it is by sending the session id in the
``X-Milr-Session`` header of its own upstream handshake (the browser's headers are never forwarded,
so a client cannot set that header itself). The 3D panel reads it from viser's record of that
connection and acts under the page's lease. A socket without the cookie gets no header: its panel is
an operator of its own.

Only the proxy's clients may act. viser's loopback port is open to every local user, so the 3D scene
makes a secret at each start, and the bridge presents it to viser in the ``X-Milr-Proxy`` header of
its upstream handshake, after this router checked the token and the Origin. A client straight on
viser's port lacks it, and the panel ignores everything it sends (``server.scene.access``).

viser applies every property a client names in a ``GuiUpdateMessage`` to the shared widget, including
its callback list; the browser client only ever sends ``value``. The bridge drops any other update, so
a client cannot, say, strip the E-STOP button of its callback for everyone. It passes on only binary
frames that viser can read as one of its messages, and closes a client that sends a text frame (1003)
or a frame over :data:`MAX_CLIENT_FRAME_BYTES` (1009, the frame is not forwarded). Frames from viser
to the browser are viser's own scene data and are not bounded here.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
from pathlib import Path
from urllib.parse import urlsplit

import msgspec
import websockets
from fastapi import APIRouter, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, RedirectResponse, Response
from starlette.requests import HTTPConnection
from websockets.asyncio.client import connect as ws_connect

from server.api.auth import SESSION_COOKIE, token_ok
from server.api.scene_link import SceneLink
from server.compat_viser import CLIENT_DIR, deserialize, message_type_names

logger = logging.getLogger(__name__)

VISER_CLIENT_DIR = CLIENT_DIR
"""viser's prebuilt client bundle (ships with the wheel)."""

SESSION_HEADER = "X-Milr-Session"
"""Header of the bridge's upstream handshake carrying the browser's console session id (the 3D
panel reads the same name: ``server.scene.SESSION_HEADER``)."""

SECRET_HEADER = "X-Milr-Proxy"
"""Header of the bridge's upstream handshake carrying the scene's per-start secret (the 3D panel checks
the same name: ``server.scene.PROXY_SECRET_HEADER``)."""

MAX_CLIENT_FRAME_BYTES = 64 * 1024
"""The largest frame a browser may send to viser through the bridge. viser's client sends its camera
(about 210 bytes) and widget values (about 80); the console has no file upload. 64 KiB, the bound of
``/ws`` too, is some 300 times that, and small enough that no frame costs the gait loop a tick."""

_SESSION_RE = re.compile(r"[A-Za-z0-9_-]{16,128}")
"""What a session id the API issues looks like (``secrets.token_urlsafe``); anything else is ignored."""

_UNSUPPORTED_DATA = 1003
_POLICY_VIOLATION = 1008
_MESSAGE_TOO_BIG = 1009
_TRY_AGAIN_LATER = 1013
_UNSENDABLE: dict[int, tuple[int, str]] = {
    1005: (1000, ""),
    1006: (1012, "the 3D scene process stopped; it is started again"),
    1015: (1011, "TLS failure upstream"),
}
"""Close codes a peer may report but never send, and what the bridge sends the browser instead."""

_VISER_MESSAGE_TYPES = message_type_names()
"""The ``type`` names of viser's messages."""

_UPSTREAM_LOG = logging.getLogger(__name__ + ".upstream")
# websockets logs every handshake header at debug level, the secret and the session among them: this
# logger of the upstream connections never logs below INFO, whatever the root level.
_UPSTREAM_LOG.setLevel(logging.INFO)

_GUI_UPDATE_KEYS = frozenset({"value"})
"""What viser's browser client sets in a ``GuiUpdateMessage`` (the widget's value, or a click)."""


def _authorised(conn: HTTPConnection, token: str | None) -> bool:
    # The app's TokenAuthMiddleware checks first; checking here too keeps the proxy safe on its own.
    return token_ok(conn.headers, conn.query_params, conn.cookies, token)


def _same_origin(conn: HTTPConnection) -> bool:
    """False when a browser opened the socket from another site's page.

    A WebSocket is not bound by the same-origin policy: without this check, any web page the operator
    visits could open ``/viser`` on the console and press the panel's buttons.
    """
    origin = conn.headers.get("origin")
    if origin is None:
        return True  # not a browser (scripts, tests): the token, if any, was checked
    return urlsplit(origin).netloc.lower() == (conn.headers.get("host") or "").lower()


def session_of(conn: HTTPConnection, *, cookie: str = SESSION_COOKIE) -> str | None:
    """The console session id the request's cookie carries; None without one, or for a malformed one."""
    value = conn.cookies.get(cookie)
    if value is None:
        return None
    if _SESSION_RE.fullmatch(value) is None:
        logger.info("viser proxy: ignoring a malformed %s cookie", cookie)
        return None
    return value


def _client_file(relpath: str) -> Path | None:
    """The bundle file for a URL path, or None; never anything outside the bundle."""
    parts = [p for p in relpath.split("/") if p and p != "."]
    if any(p == ".." or "\\" in p for p in parts):
        return None
    path = VISER_CLIENT_DIR.joinpath(*parts) if parts else VISER_CLIENT_DIR / "index.html"
    return path if path.is_file() else None


def refused_frame(frame: bytes) -> str | None:
    """Why a frame from the browser must not reach viser, or None to pass it on."""
    try:
        message = msgspec.msgpack.decode(frame)
    except (msgspec.DecodeError, RecursionError):
        return "not a msgpack viser message"
    kind = message.get("type") if isinstance(message, dict) else None
    if not isinstance(kind, str) or kind not in _VISER_MESSAGE_TYPES:
        return "not a viser message"
    if kind == "GuiUpdateMessage":
        updates = message.get("updates")
        if not isinstance(updates, dict) or not set(updates) <= _GUI_UPDATE_KEYS:
            keys = sorted(map(str, updates)) if isinstance(updates, dict) else updates
            return f"a GuiUpdateMessage may only set the value, not {keys!r}"
    try:
        deserialize(frame)
    except Exception as exc:  # what viser's reader would fail on, dropping the socket with a traceback
        return f"a malformed {kind} ({type(exc).__name__})"
    return None


async def _pump_client_to_viser(
    client: WebSocket, upstream: websockets.ClientConnection
) -> tuple[int, str] | None:
    """Forward the browser's frames. Returns the close code and reason for a client that broke the
    rules, or None when it left."""
    while True:
        message = await client.receive()
        if message["type"] == "websocket.disconnect":
            return None
        frame = message.get("bytes")
        if frame is None:
            if message.get("text") is not None:
                logger.warning("viser proxy: closed a client that sent a text frame")
                return _UNSUPPORTED_DATA, "viser takes binary frames only"
            continue
        if len(frame) > MAX_CLIENT_FRAME_BYTES:
            logger.warning("viser proxy: closed a client that sent a %d-byte frame (the bound is %d)",
                           len(frame), MAX_CLIENT_FRAME_BYTES)
            return _MESSAGE_TOO_BIG, f"frame over {MAX_CLIENT_FRAME_BYTES // 1024} KiB"
        why = refused_frame(frame)
        if why is not None:
            logger.warning("viser proxy: dropped a client message: %s", why)
            continue
        await upstream.send(frame)


async def _pump_viser_to_client(upstream: websockets.ClientConnection, client: WebSocket) -> None:
    async for frame in upstream:
        if isinstance(frame, bytes):
            await client.send_bytes(frame)
        else:
            await client.send_text(frame)


def viser_proxy_router(
    *,
    scene: SceneLink,
    token: str | None,
    session_cookie: str = SESSION_COOKIE,
    session_header: str = SESSION_HEADER,
    secret_header: str = SECRET_HEADER,
) -> APIRouter:
    """``/viser`` (redirect), ``/viser/{path}`` (the client files) and the ``/viser`` WebSocket bridge.

    Include it before mounting anything at ``/``. ``token`` None means no auth (loopback bind).
    For each socket the bridge asks ``scene`` where viser listens now (the scene process may have been
    started again on another port) and presents that start's secret as ``secret_header``, with the
    ``session_cookie`` value as ``session_header``.
    """
    router = APIRouter()

    @router.get("/viser", include_in_schema=False)
    async def viser_redirect(request: Request) -> Response:
        query = request.url.query
        return RedirectResponse("/viser/" + (f"?{query}" if query else ""), status_code=307)

    @router.api_route("/viser/{relpath:path}", methods=["GET", "HEAD"], include_in_schema=False)
    async def viser_client(request: Request, relpath: str) -> Response:
        if not _authorised(request, token):
            raise HTTPException(status_code=401, detail="missing or wrong token")
        path = _client_file(relpath)
        if path is None:
            raise HTTPException(status_code=404, detail=f"no such file in the viser client: {relpath!r}")
        return FileResponse(path, headers={"Cache-Control": "no-cache"})

    @router.websocket("/viser")
    async def viser_socket(client: WebSocket) -> None:
        if not _authorised(client, token):
            await client.close(code=_POLICY_VIOLATION, reason="missing or wrong token")
            return
        if not _same_origin(client):
            logger.warning("viser proxy: refused a socket opened from %s", client.headers.get("origin"))
            await client.close(code=_POLICY_VIOLATION, reason="cross-origin socket refused")
            return
        endpoint = scene.endpoint()
        if endpoint is None:
            why = scene.status().detail or "not running"
            logger.info("viser proxy: no 3D scene to connect a viewer to: %s", why)
            # Accepted first: a socket closed before it is accepted is a bare 403, with no reason to show.
            await client.accept()
            await client.close(code=_TRY_AGAIN_LATER, reason=f"3D scene unavailable: {why}"[:120])
            return
        viser_port, upstream_secret = endpoint
        upstream_url = f"ws://127.0.0.1:{viser_port}"
        session = session_of(client, cookie=session_cookie)
        requested = list(client.scope.get("subprotocols", []))
        headers = {secret_header: upstream_secret}
        if session is not None:
            headers[session_header] = session
        try:
            upstream = await ws_connect(
                upstream_url,
                subprotocols=requested or None,
                additional_headers=headers,
                max_size=None,  # viser's own frames (the scene's meshes): not bounded
                compression=None,
                open_timeout=5,
                logger=_UPSTREAM_LOG,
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
            broke: tuple[int, str] | None = None
            for task in done:
                error = task.exception()  # not `exc`: the except clause above deletes that name
                if isinstance(error, WebSocketDisconnect | websockets.ConnectionClosed):
                    logger.debug("viser proxy: peer closed: %r", error)
                elif error is not None:
                    logger.error("viser proxy: bridge failed: %r", error)
                elif task is tasks[0]:
                    broke = task.result()
            # Pass viser's close code through (it uses 1002 for a client/server version mismatch). The codes
            # that only describe a closing and may not be sent (1005 none given, 1006 the connection died:
            # a scene process that was killed, 1015 TLS) become 1000, or 1012 "service restart", which
            # is what the supervisor does next; viser's client reconnects either way.
            code = upstream.close_code if upstream.close_code is not None else 1000
            code, reason = broke if broke is not None else (code, upstream.close_reason or "")
            if code in _UNSENDABLE:
                code, reason = _UNSENDABLE[code]
        with contextlib.suppress(RuntimeError, WebSocketDisconnect, websockets.WebSocketException):
            await client.close(code=code, reason=reason)

    return router
