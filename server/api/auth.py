"""Token auth for non-loopback binds, and the console session cookie.

The token (one per server start) may come as ``Authorization: Bearer <t>``, ``X-Token: <t>``, the
query ``?token=<t>`` or the cookie ``milr_token``. A page opened with ``?token=`` (any GET outside
``/api/``) gets the cookie set and a 303 to the same URL without the token, so the token leaves the
address bar and the browser history, and the page's own fetches, its WebSocket and the proxied viser
socket carry it in the cookie only. An API call with ``?token=`` (scripts) is answered as is and also
gets the cookie; the access log redacts the value (``server.api.logs``). Loopback binds (127.0.0.0/8,
::1, localhost) need no token.

The console session is an opaque random id in the ``milr_session`` cookie, set on the first response
to a browser without one. It is not a credential: it only tells the server that the page and the
embedded 3D panel of one browser are one operator, so both may act under the same lease.
"""

from __future__ import annotations

import ipaddress
import re
import secrets
from collections.abc import Mapping
from http.cookies import CookieError, SimpleCookie
from typing import Any
from urllib.parse import parse_qs, parse_qsl, quote, urlencode

COOKIE_NAME = "milr_token"
HEADER_NAME = "x-token"
QUERY_NAME = "token"

SESSION_COOKIE = "milr_session"
"""Cookie holding the console session id (HttpOnly, SameSite=Strict)."""
SESSION_ID_RE = re.compile(r"[A-Za-z0-9_-]{16,128}")
"""What a session id looks like (``secrets.token_urlsafe``); a cookie that does not is replaced."""
SESSION_SCOPE_KEY = "milr_session"
"""ASGI scope key where :class:`SessionMiddleware` leaves the request's session id."""


def is_loopback(host: str) -> bool:
    """True for addresses only this machine can reach (``0.0.0.0`` and ``::`` are NOT loopback)."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def new_token() -> str:
    return secrets.token_urlsafe(24)


def new_session_id() -> str:
    return secrets.token_urlsafe(18)


def token_ok(
    headers: Mapping[str, str], query_params: Mapping[str, str], cookies: Mapping[str, str], token: str | None
) -> bool:
    """Whether a request carries ``token`` (always true when ``token`` is None: auth is off).

    ``headers`` must be case-insensitive or lower-cased (Starlette's Headers is).
    """
    if token is None:
        return True
    candidates: list[str] = []
    auth = headers.get("authorization") or ""
    if auth.lower().startswith("bearer "):
        candidates.append(auth[7:].strip())
    for v in (headers.get(HEADER_NAME), query_params.get(QUERY_NAME), cookies.get(COOKIE_NAME)):
        if v:
            candidates.append(v)
    return any(secrets.compare_digest(c.encode(), token.encode()) for c in candidates)


def scope_parts(scope: Mapping[str, Any]) -> tuple[dict[str, str], dict[str, str], dict[str, str]]:
    """(headers lower-cased, query params, cookies) of a raw ASGI scope."""
    headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
    query = {k: v[0] for k, v in parse_qs(scope.get("query_string", b"").decode("latin-1")).items() if v}
    cookies: dict[str, str] = {}
    if "cookie" in headers:
        jar: SimpleCookie = SimpleCookie()
        try:
            jar.load(headers["cookie"])
        except CookieError:  # a malformed cookie header simply carries no token
            jar = SimpleCookie()
        cookies = {k: m.value for k, m in jar.items()}
    return headers, query, cookies


class TokenAuthMiddleware:
    """Pure ASGI middleware: 401 on HTTP and WebSocket without the token; sets the cookie from ?token=."""

    def __init__(self, app: Any, *, token: str | None) -> None:
        self.app = app
        self.token = token

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if self.token is None or scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers, query, cookies = scope_parts(scope)
        if not token_ok(headers, query, cookies, self.token):
            await _deny(scope, receive, send)
            return
        if scope["type"] == "http" and _is_page_load(scope) and _same(query.get(QUERY_NAME), self.token):
            await _redirect_without_token(scope, send, self.token)
            return
        if scope["type"] == "http" and query.get(QUERY_NAME) and cookies.get(COOKIE_NAME) != self.token:
            cookie = _token_cookie(self.token)

            async def send_with_cookie(message: dict[str, Any]) -> None:
                if message["type"] == "http.response.start":
                    message = {**message, "headers": [*message.get("headers", []),
                                                      (b"set-cookie", cookie.encode("latin-1"))]}
                await send(message)

            await self.app(scope, receive, send_with_cookie)
            return
        await self.app(scope, receive, send)


def _same(candidate: str | None, token: str) -> bool:
    return candidate is not None and secrets.compare_digest(candidate.encode(), token.encode())


def _token_cookie(token: str) -> str:
    return f"{COOKIE_NAME}={token}; Path=/; HttpOnly; SameSite=Strict"


def _is_page_load(scope: Mapping[str, Any]) -> bool:
    """A browser opening a page (not an API call, which scripts make with ?token= and expect answered)."""
    path = str(scope.get("path", ""))
    return scope.get("method") in ("GET", "HEAD") and not (path == "/api" or path.startswith("/api/"))


async def _redirect_without_token(scope: Mapping[str, Any], send: Any, token: str) -> None:
    """303 to the same path and query less ``token``, with the token cookie set."""
    query = parse_qsl(scope.get("query_string", b"").decode("latin-1"), keep_blank_values=True)
    rest = urlencode([(k, v) for k, v in query if k != QUERY_NAME])
    # "//host" would be a protocol-relative URL, i.e. an open redirect: keep it on this server.
    path = "/" + quote(str(scope.get("path", "/"))).lstrip("/")
    location = path + (f"?{rest}" if rest else "")
    await send({"type": "http.response.start", "status": 303, "headers": [
        (b"location", location.encode("latin-1")), (b"content-length", b"0"), (b"cache-control", b"no-store"),
        (b"set-cookie", _token_cookie(token).encode("latin-1")),
    ]})
    await send({"type": "http.response.body", "body": b""})


_BODY = b'{"detail":"missing or wrong token: open the URL printed at server start (?token=...)"}'


async def _deny(scope: dict[str, Any], receive: Any, send: Any) -> None:
    hdrs = [(b"content-type", b"application/json"), (b"content-length", str(len(_BODY)).encode())]
    if scope["type"] == "http":
        await send({"type": "http.response.start", "status": 401, "headers": hdrs})
        await send({"type": "http.response.body", "body": _BODY})
        return
    # WebSocket: answer the handshake with a real 401 where the server supports it.
    await receive()  # websocket.connect
    if "websocket.http.response" in scope.get("extensions", {}):
        await send({"type": "websocket.http.response.start", "status": 401, "headers": hdrs})
        await send({"type": "websocket.http.response.body", "body": _BODY})
    else:
        await send({"type": "websocket.close", "code": 1008})


class SessionMiddleware:
    """Pure ASGI middleware: every request gets a console session id in its scope.

    A request without the ``milr_session`` cookie gets a fresh id, and its HTTP response sets the
    cookie, so the browser's next requests (and its WebSockets) carry the same id.
    """

    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        session = scope_parts(scope)[2].get(SESSION_COOKIE)
        if session is not None and SESSION_ID_RE.fullmatch(session):
            scope[SESSION_SCOPE_KEY] = session
            await self.app(scope, receive, send)
            return
        session = new_session_id()
        scope[SESSION_SCOPE_KEY] = session
        if scope["type"] != "http":  # a WebSocket handshake cannot set cookies through Starlette
            await self.app(scope, receive, send)
            return
        cookie = f"{SESSION_COOKIE}={session}; Path=/; HttpOnly; SameSite=Strict".encode("latin-1")

        async def send_with_cookie(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), (b"set-cookie", cookie)]}
            await send(message)

        await self.app(scope, receive, send_with_cookie)
