"""Every reliance of the console on uvicorn's internals, in one place.

Checked on uvicorn 0.58.0 (:data:`CHECKED_ON`); ``tests/test_compat_uvicorn.py`` fails, naming the installed
version and what moved, when an upgrade changes any of these. uvicorn documents ``uvicorn.Config``'s
keywords and ``uvicorn.Server.run``; the console leans on more:

- **the h11 protocol class** (``uvicorn.protocols.http.h11_impl.H11Protocol``), subclassed by
  :class:`server.api.http_limits.BoundedH11Protocol` for a request-headers deadline (uvicorn has none):
  it overrides ``connection_made``, ``on_response_complete``, ``handle_websocket_upgrade`` and
  ``connection_lost`` (:data:`H11_HOOKS`), which uvicorn calls itself, and reads ``transport``,
  ``cycle``, ``loop`` and ``client`` on the instance (:data:`H11_STATE`);
- **the access log record** (``uvicorn.access``): its arguments are (client, method, path, HTTP
  version, status), which ``server.api.logs`` redacts one by one and reads to drop polls
  (:data:`ACCESS_ARGS`, :data:`ACCESS_METHOD`, :data:`ACCESS_PATH`, :data:`ACCESS_STATUS`);
- **a log message**: the text uvicorn's WebSocket protocol logs, with a traceback, for a text frame that
  is not UTF-8 (:data:`INVALID_UTF8_MESSAGE`), which ``server.api.logs`` turns into one line;
- **the server's hooks** (:data:`SERVER_HOOKS`), used by :class:`HookedServer`: it subclasses
  ``uvicorn.Server``, replaces ``capture_signals`` (so uvicorn installs no signal handler and re-raises
  none at exit), extends ``startup(sockets)`` and ``shutdown(sockets)`` (``milr serve`` starts and stops
  the 3D scene there), and reads ``started`` and ``config``; ``should_exit`` is set by the console's own
  signal handler.
"""

from __future__ import annotations

import contextlib
from collections.abc import Awaitable, Callable, Iterator
from importlib import metadata
from typing import Any

import uvicorn
from uvicorn.protocols.http.h11_impl import H11Protocol

__all__ = ["H11Protocol"]  # re-exported: the base class of server.api.http_limits.BoundedH11Protocol

CHECKED_ON = "0.58.0"
"""The uvicorn version these reliances were read from."""


def installed_version() -> str:
    """The installed uvicorn's version, for messages ("unknown" when its metadata is missing)."""
    try:
        return metadata.version("uvicorn")
    except metadata.PackageNotFoundError:
        return "unknown"


H11_HOOKS = ("connection_made", "on_response_complete", "handle_websocket_upgrade", "connection_lost")
"""The ``H11Protocol`` methods :class:`server.api.http_limits.BoundedH11Protocol` extends."""
H11_STATE = ("transport", "cycle", "loop", "client")
"""The ``H11Protocol`` instance attributes it reads."""

ACCESS_ARGS = 5
"""How many arguments uvicorn's access record has: (client, method, path, HTTP version, status)."""
ACCESS_METHOD, ACCESS_PATH, ACCESS_STATUS = 1, 2, 4
"""Where the method, the path (with its query) and the status code sit among them."""

INVALID_UTF8_MESSAGE = "Invalid UTF-8 sequence received from client."
"""What uvicorn's WebSocket protocol logs, with the traceback, for a text frame that is not UTF-8."""

SERVER_HOOKS = ("capture_signals", "startup", "shutdown")
"""The ``uvicorn.Server`` methods :class:`HookedServer` overrides."""


class HookedServer(uvicorn.Server):
    """uvicorn without its own signal handling (the caller owns SIGINT/SIGTERM for the whole run, shutdown
    included: uvicorn would re-raise them once it returns), calling ``on_started(config)`` once it listens
    and awaiting ``before_shutdown()`` before it stops serving."""

    def __init__(self, config: uvicorn.Config, *, on_started: Callable[[uvicorn.Config], None] | None = None,
                 before_shutdown: Callable[[], Awaitable[None]] | None = None) -> None:
        super().__init__(config)
        self._on_started = on_started
        self._before_shutdown = before_shutdown

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield

    async def startup(self, sockets: list[Any] | None = None) -> None:
        await super().startup(sockets=sockets)
        if self.started and self._on_started is not None:
            self._on_started(self.config)

    async def shutdown(self, sockets: list[Any] | None = None) -> None:
        if self._before_shutdown is not None:
            await self._before_shutdown()
        await super().shutdown(sockets=sockets)
