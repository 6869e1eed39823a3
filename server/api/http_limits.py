"""What uvicorn bounds below the app, and how ``milr serve`` configures it (``uvicorn_limits``).

- request line and headers: 16 KiB (more: 400, connection closed), h11's ``max_incomplete_event_size``;
- time to send complete headers: ``HEADERS_TIMEOUT_S`` from the connection or from the previous
  answer (then the connection is closed), :class:`BoundedH11Protocol`;
- an idle keep-alive connection: ``KEEP_ALIVE_S``, uvicorn;
- a request body: 64 KiB, complete within 5 s (413, 408), ``server.api.guard.EdgeGuard``;
- one WebSocket frame on any socket: ``WS_MAX_FRAME_BYTES`` (more: close 1009, refused from the frame
  header, before the payload is read), uvicorn's ``ws_max_size``;
- one ``/ws`` message: 64 KiB (close 1009), ``server.api.routes.ws``;
- shutdown with open connections: ``GRACEFUL_SHUTDOWN_S``, uvicorn.

h11 is chosen over httptools on purpose: httptools puts no limit on header size, and h11 refuses
a non-ASCII request target as a 400 instead of failing inside the protocol.
"""

from __future__ import annotations

import logging
from typing import Any

from server.api.compat_uvicorn import H11Protocol

log = logging.getLogger(__name__)

HEADERS_TIMEOUT_S = 10.0
"""A connection that has not sent a complete request line and headers in this long is closed, s."""
KEEP_ALIVE_S = 5
"""An idle keep-alive connection is closed after this long, s."""
WS_MAX_FRAME_BYTES = 64 * 1024
"""One WebSocket message on every socket, bytes: the bound of ``/ws`` and of the ``/viser`` bridge
(their own checks, which hold under any server, close with 1009 too); here a larger frame is refused
from its header, before its payload is read."""
GRACEFUL_SHUTDOWN_S = 3
"""Longest wait for open connections at shutdown before they are dropped, s."""


class BoundedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with a deadline for the request line and headers (slowloris).

    uvicorn's keep-alive timer is reset by every byte received, so a client trickling a header a byte
    at a time would hold the connection (and its memory) forever; this deadline is not reset. The hooks
    and state it uses are uvicorn's internals: ``server.api.compat_uvicorn``."""

    _headers_timer: Any = None
    _cycle_at_arm: Any = None

    def connection_made(self, transport: Any) -> None:
        super().connection_made(transport)
        self._arm_headers_deadline()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._arm_headers_deadline()  # the next request on this connection gets its own deadline

    def handle_websocket_upgrade(self, event: Any) -> None:
        self._disarm()  # the transport now belongs to the WebSocket protocol
        super().handle_websocket_upgrade(event)

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def _arm_headers_deadline(self) -> None:
        self._disarm()
        if not self.transport.is_closing():
            self._cycle_at_arm = self.cycle
            self._headers_timer = self.loop.call_later(HEADERS_TIMEOUT_S, self._headers_timeout)

    def _disarm(self) -> None:
        if self._headers_timer is not None:
            self._headers_timer.cancel()
            self._headers_timer = None

    def _headers_timeout(self) -> None:
        self._headers_timer = None
        if self.cycle is not self._cycle_at_arm or self.transport.is_closing():
            return  # a new request arrived in time (it is now the body's deadline that counts)
        if self.client:
            log.warning("%s:%d - closed: no complete request headers within %g s", *self.client,
                        HEADERS_TIMEOUT_S)
        self.transport.close()


def uvicorn_limits() -> dict[str, Any]:
    """The ``uvicorn.Config`` keywords for the bounds above."""
    return {
        "http": BoundedH11Protocol,
        "ws_max_size": WS_MAX_FRAME_BYTES,
        "timeout_keep_alive": KEEP_ALIVE_S,
        "timeout_graceful_shutdown": GRACEFUL_SHUTDOWN_S,
    }
