"""The edge guard: what a request must be before any route sees it (pure ASGI middleware).

In order, for every HTTP request and WebSocket handshake:

1. **Host** (DNS rebinding). A request that arrived on a loopback address must name a loopback host
   (``localhost``, ``127.x.x.x``, ``[::1]``, any port) or a host of ``allowed_origins``: a foreign page
   whose name was re-pointed at 127.0.0.1 still sends its own name. 400 for a malformed Host, 421 for
   a foreign one.
2. **Origin** (cross-site requests). A state-changing request (anything but GET, HEAD, OPTIONS) and
   every WebSocket handshake that carries ``Origin`` must come from the server's own origin (the
   scheme and the request's Host) or from ``allowed_origins``; otherwise 403 and the route never runs.
   Without ``Origin`` (curl, scripts) the request passes: browsers always send it on these requests.
3. **Body** (bounded input). A body is read in full, here, before the app runs: a ``Content-Length``
   over ``max_body_bytes`` is 413 without reading a byte, a chunked body is counted chunk by chunk and
   is 413 once over the bound, and a body not complete ``body_timeout_s`` after the headers is 408. So
   the JSON parser never sees more than 64 KiB (milliseconds of work on the event loop at worst).

Every HTTP answer gets ``Content-Security-Policy: frame-ancestors 'none'`` and ``X-Frame-Options:
DENY`` (no other site may frame the console), except viser's client under ``/viser/``, which the
console page embeds in its own iframe: ``frame-ancestors 'self'``.

Headers themselves are bounded by uvicorn's h11 parser (see ``server.app``): 16 KiB of request line and
headers at most, and a connection that has not sent complete headers within a deadline is closed.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
from collections.abc import Iterable
from typing import Any
from urllib.parse import urlsplit

from server.api.auth import is_loopback
from server.core.origins import normalise_origin

__all__ = ["EdgeGuard", "host_name", "normalise_origin"]

log = logging.getLogger(__name__)

MAX_BODY_BYTES = 64 * 1024
"""Largest REST body read, bytes (the biggest real one, a custom morphology, is under 1 KiB)."""
BODY_TIMEOUT_S = 5.0
"""A body must be complete this long after the headers, s (a trickling client gets 408)."""
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
"""Methods that change nothing, so need no Origin check."""

_HOST_RE = re.compile(r"(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+)(:\d{1,5})?")
_FRAME_NONE = ((b"content-security-policy", b"frame-ancestors 'none'"), (b"x-frame-options", b"DENY"))
_FRAME_SELF = ((b"content-security-policy", b"frame-ancestors 'self'"), (b"x-frame-options", b"SAMEORIGIN"))


def host_name(host: str) -> str | None:
    """The name part of a Host header (``[::1]:8000`` -> ``::1``), lower-case; None when malformed."""
    m = _HOST_RE.fullmatch(host.strip())
    if m is None or (m.group(2) and int(m.group(2)[1:]) > 65535):
        return None
    return m.group(1).strip("[]").lower()


def _header(scope: dict[str, Any], name: bytes) -> str | None:
    for k, v in scope.get("headers", ()):
        if k.lower() == name:
            return str(v.decode("latin-1"))
    return None


def _on_loopback_socket(scope: dict[str, Any]) -> bool:
    """Whether the connection's local address is a loopback IP (always so on a loopback bind)."""
    server = scope.get("server")
    if not server:
        return False
    return is_loopback(str(server[0]))


class EdgeGuard:
    """Host, Origin and body checks, and the framing headers; see the module docstring."""

    def __init__(self, app: Any, *, allowed_origins: Iterable[str] = (), max_body_bytes: int = MAX_BODY_BYTES,
                 body_timeout_s: float = BODY_TIMEOUT_S) -> None:
        self.app = app
        origins = {normalise_origin(o) for o in allowed_origins}
        if None in origins:
            raise ValueError(f"allowed_origins: each must be scheme://host[:port], "
                             f"got {list(allowed_origins)}")
        self.allowed_origins: frozenset[str] = frozenset(o for o in origins if o)
        self.allowed_hosts = frozenset(urlsplit(o).hostname or "" for o in self.allowed_origins)
        self.max_body_bytes = max_body_bytes
        self.body_timeout_s = body_timeout_s

    def refusal(self, scope: dict[str, Any]) -> tuple[int, str] | None:
        """(status, why) when the request must not reach the app, else None."""
        hosts = [v for k, v in scope.get("headers", ()) if k.lower() == b"host"]
        if len(hosts) > 1:
            return 400, "more than one Host header"
        host = _header(scope, b"host")
        if host is not None and _on_loopback_socket(scope):
            name = host_name(host)
            if name is None:
                return 400, "malformed Host header"
            if not is_loopback(name) and name not in self.allowed_hosts:
                return 421, f"host {name!r} is not served here: this console answers on loopback names only"
        if scope["type"] == "http" and scope["method"] in SAFE_METHODS:
            return None
        origin = _header(scope, b"origin")
        if origin is None or normalise_origin(origin) in self.allowed_origins:
            return None
        scheme = {"ws": "http", "wss": "https"}.get(scope.get("scheme", "http"), scope.get("scheme", "http"))
        own = normalise_origin(f"{scheme}://{host}") if host else None
        if own is not None and normalise_origin(origin) == own:
            return None
        return 403, f"cross-origin request refused (Origin {origin[:100]!r} is not this console)"

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        refused = self.refusal(scope)
        if refused is not None:
            log.warning("refused %s %s: %s", scope.get("method", "WebSocket"), scope.get("path"), refused[1])
            await _answer(scope, receive, send, *refused)
            return
        if scope["type"] == "websocket":
            await self.app(scope, receive, send)
            return
        viser = scope["path"] == "/viser" or scope["path"].startswith("/viser/")
        frame = _FRAME_SELF if viser else _FRAME_NONE

        async def send_framed(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                present = {k.lower() for k, _ in message.get("headers", ())}
                extra = [h for h in frame if h[0] not in present]
                message = {**message, "headers": [*message.get("headers", ()), *extra,
                                                  (b"x-content-type-options", b"nosniff")]}
            await send(message)

        body = await self._read_body(scope, receive, send_framed)
        if body is None:
            return
        replayed = False

        async def replay() -> dict[str, Any]:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            message: dict[str, Any] = await receive()  # after the body: only the disconnect is left
            return message

        await self.app(scope, replay, send_framed)

    async def _read_body(self, scope: dict[str, Any], receive: Any, send: Any) -> bytes | None:
        """The whole body (at most ``max_body_bytes``), or None once a 4xx was sent or the client left."""
        length = _header(scope, b"content-length")
        chunked = "chunked" in (_header(scope, b"transfer-encoding") or "").lower()
        if length is not None:
            if not length.strip().isdigit():
                await _answer(scope, receive, send, 400, "malformed Content-Length")
                return None
            if int(length) > self.max_body_bytes:
                await self._too_large(scope, receive, send, f"Content-Length {int(length)}")
                return None
            if int(length) == 0:
                return b""
        elif not chunked:
            return b""  # HTTP/1.1: no length and not chunked means no body
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.body_timeout_s
        chunks: list[bytes] = []
        size = 0
        while True:
            try:
                message = await asyncio.wait_for(receive(), max(0.0, deadline - loop.time()))
            except TimeoutError:
                log.warning("refused %s %s: body not complete within %g s (%d bytes received)",
                            scope["method"], scope["path"], self.body_timeout_s, size)
                why = f"request body not complete within {self.body_timeout_s:g} s"
                await _answer(scope, receive, send, 408, why)
                return None
            if message["type"] == "http.disconnect":
                return None
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_body_bytes:
                await self._too_large(scope, receive, send, f"{size} bytes and more")
                return None
            chunks.append(chunk)
            if not message.get("more_body", False):
                return b"".join(chunks)

    async def _too_large(self, scope: dict[str, Any], receive: Any, send: Any, seen: str) -> None:
        log.warning("refused %s %s: body too large (%s; bound %d bytes)", scope["method"], scope["path"],
                    seen, self.max_body_bytes)
        why = f"request body too large: at most {self.max_body_bytes} bytes"
        await _answer(scope, receive, send, 413, why)


async def _answer(scope: dict[str, Any], receive: Any, send: Any, status: int, detail: str) -> None:
    """A JSON ``{"detail"}`` refusal; the connection is closed after it (an unread body may follow)."""
    body = json.dumps({"detail": detail}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    if scope["type"] == "http":
        await send({"type": "http.response.start", "status": status,
                    "headers": [*headers, (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})
        return
    await receive()  # websocket.connect
    if "websocket.http.response" in scope.get("extensions", {}):
        await send({"type": "websocket.http.response.start", "status": status, "headers": headers})
        await send({"type": "websocket.http.response.body", "body": body})
    else:
        await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})
