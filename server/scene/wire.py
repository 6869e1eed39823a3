"""viser's own port, bounded: frame size, Origin and Host checked, malformed frames one log line.

viser listens on a loopback port of its own, which any local program and any web page the operator
visits can open (a WebSocket is not bound by the same-origin policy). viser 1.1 accepts 50 MB frames
from anyone, and a frame its decoder cannot read ends the connection with a traceback. The console's
own clients come through the ``/viser`` proxy, which bounds and checks everything first; this module
makes the port itself no worse:

- **frames** over :data:`MAX_FRAME_BYTES` are refused by the WebSocket layer from their header, before
  the payload is read (close 1009), the same bound as the proxy's;
- **Origin and Host**: a handshake or request whose ``Host`` is not a loopback name (a DNS-rebinding
  page) or whose ``Origin`` is another site's is answered 403; the proxy's upstream handshake sends no
  Origin, and viser's own page on its own port is same-origin (and view only, ``server.scene.access``);
- **malformed frames** (not msgpack, not a viser message) close that client with 1007 and one log line;
- **handshakes** from clients that did not come through the proxy are limited to
  :data:`HANDSHAKES_PER_S` (each new client costs viser a whole setup before it has sent a byte);
- every refusal is logged through :class:`server.core.ratelog.RateLimitedLog`: a flood is a few lines.

The scene runs in its own process (``server.scene.process``), so even a flood that passes these checks
costs that process, never the gait loop's.

viser exposes none of this, so :func:`bounded_viser` reaches into two of its internals, and fails at
start, never open, when they are not there: the ``websockets.asyncio.server.serve`` call its server
thread makes (patched only while the server starts) and its per-connection ``_message_consumer``
(both through ``server.compat_viser``).
"""

from __future__ import annotations

import contextlib
import http
import ipaddress
import logging
import re
import time
from collections.abc import Callable, Iterator
from typing import Any
from urllib.parse import urlsplit

from websockets.exceptions import ConnectionClosed

from server import compat_viser
from server.core.ratelog import RateLimitedLog

log = logging.getLogger(__name__)

MAX_FRAME_BYTES = 64 * 1024
"""The largest frame a client may send to viser's port (the proxy's bound: viser's client sends its
camera, about 210 bytes, and widget values, about 80)."""

HANDSHAKES_PER_S = 10.0
"""New clients a second that did not come through the console's proxy (viewers opening viser's port
directly), with a burst of :data:`HANDSHAKE_BURST`; more are answered 503 before viser sets them up."""
HANDSHAKE_BURST = 20

_MALFORMED = 1007
_refusals = RateLimitedLog(log)


_HOST_RE = re.compile(r"(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+)(:\d{1,5})?")


def is_loopback_host(host: str | None) -> bool:
    """Whether a Host header names this machine (``localhost``, ``127.x.x.x``, ``[::1]``, any port)."""
    m = _HOST_RE.fullmatch((host or "").strip())
    if m is None:
        return False
    name = m.group(1).strip("[]").lower()
    if name == "localhost":
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


def refusal(headers: Any, *, loopback: bool = True) -> str | None:
    """Why a request or handshake to viser's port is refused (``Host`` and ``Origin``), or None.

    ``loopback``: the port is bound to loopback, so only a loopback ``Host`` is genuine (a page whose
    name was re-pointed at 127.0.0.1 still sends its own name). A port bound elsewhere (``milr replay
    --host``) takes any ``Host`` and still refuses another site's ``Origin``.
    """
    hosts, origins = headers.get_all("Host"), headers.get_all("Origin")
    if len(hosts) != 1 or len(origins) > 1:
        return f"{len(hosts)} Host and {len(origins)} Origin headers (one Host, at most one Origin)"
    host = hosts[0]
    if loopback and not is_loopback_host(host):
        return f"Host {host[:100]!r} is not a loopback name"
    if not origins:
        return None  # not a browser: the proxy, a script
    origin = origins[0]
    try:
        netloc = urlsplit(origin).netloc.lower()
    except ValueError:
        netloc = ""
    if netloc != host.lower():
        return f"cross-origin request from {origin[:100]!r}"
    return None


class HandshakeBudget:
    """A token bucket for the handshakes of clients that did not come through the console's proxy.

    Each new viser client costs the scene a whole setup (the scene's backlog serialised for it, the
    panel's per-client widgets) before it has sent a byte; a flood of connections would be a flood of
    those. The proxy's own upstream handshakes carry its secret and are never counted.
    """

    def __init__(self, *, rate_per_s: float = HANDSHAKES_PER_S, burst: int = HANDSHAKE_BURST,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.rate_per_s, self.burst, self._clock = rate_per_s, burst, clock
        self._tokens = float(burst)
        self._at = clock()

    def take(self) -> bool:
        """One handshake may go ahead (only viser's event loop calls this: no lock)."""
        now = self._clock()
        self._tokens = min(self.burst, self._tokens + (now - self._at) * self.rate_per_s)
        self._at = now
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True


def _checked(inner: Callable[..., Any] | None, *, loopback: bool,
             trusted: Callable[[Any], bool] | None) -> Callable[..., Any]:
    budget = HandshakeBudget()

    def process_request(connection: Any, request: Any) -> Any:
        why = refusal(request.headers, loopback=loopback)
        if why is not None:
            _refusals.warn("origin", "viser port: refused a request: %s", why)
            return connection.respond(http.HTTPStatus.FORBIDDEN, f"refused: {why}\n")
        upgrade = request.headers.get("Upgrade", "").lower() == "websocket"
        if upgrade and not (trusted is not None and trusted(request.headers)) and not budget.take():
            _refusals.warn("rate", "viser port: refused a handshake: more than %g a second from clients "
                           "that did not come through the console", budget.rate_per_s)
            return connection.respond(http.HTTPStatus.SERVICE_UNAVAILABLE, "too many connections\n")
        return None if inner is None else inner(connection, request)

    return process_request


async def _consumer(websocket: Any, handle_message: Callable[[Any], None], message_class: Any) -> None:
    """viser's message loop, with a malformed or oversize frame one log line instead of a traceback."""
    while True:
        try:
            raw = await websocket.recv()
        except ConnectionClosed as exc:
            sent = exc.sent
            if sent is not None and sent.code == 1009:
                _refusals.warn("size", "viser port: closed a client that sent a frame over %d bytes",
                               MAX_FRAME_BYTES)
            raise
        if not isinstance(raw, bytes):
            _refusals.warn("malformed", "viser port: closed a client that sent a text frame")
            await websocket.close(_MALFORMED, "viser takes binary frames only")
            return
        try:
            message = message_class.deserialize(raw)
        except Exception as exc:  # what viser would raise out of its handler, with a traceback
            _refusals.warn("malformed", "viser port: closed a client that sent a malformed frame (%s)",
                           type(exc).__name__)
            await websocket.close(_MALFORMED, "not a viser message")
            return
        handle_message(message)


@contextlib.contextmanager
def bounded_viser(*, loopback: bool = True,
                  trusted: Callable[[Any], bool] | None = None) -> Iterator[None]:
    """Within this block, a viser server that starts listens with the bounds above (``loopback``: its
    host is a loopback address, see :func:`refusal`; ``trusted(headers)``: a handshake the handshake
    budget does not count, the console's proxy's).

    Build the ``viser.ViserServer`` inside it: its constructor returns once its thread has called
    ``serve``, and the patch of ``serve`` is undone on leaving. The message loop stays bounded for the
    life of the process (it is the same for every viser server, and only ever more careful).
    """
    original = compat_viser.wire_internals()
    compat_viser.replace_message_consumer(_consumer)

    def serve(handler: Any, host: Any = None, port: Any = None, **kwargs: Any) -> Any:
        kwargs["max_size"] = MAX_FRAME_BYTES
        kwargs["process_request"] = _checked(kwargs.get("process_request"), loopback=loopback,
                                             trusted=trusted)
        return original(handler, host, port, **kwargs)

    with compat_viser.serve_replaced(serve, original):
        yield
