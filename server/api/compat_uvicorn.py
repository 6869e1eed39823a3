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
- **the server's hooks** (:data:`SERVER_HOOKS`), still used directly by ``server/app.py``'s ``_Server``:
  it subclasses ``uvicorn.Server``, replaces ``capture_signals`` (so uvicorn installs no signal handler
  and re-raises none at exit), extends ``startup(sockets)`` and ``shutdown(sockets)`` to start and stop
  the 3D scene, and reads ``started``, ``config`` and sets ``should_exit``.
"""

from __future__ import annotations

from importlib import metadata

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
"""The ``uvicorn.Server`` methods ``server/app.py``'s ``_Server`` overrides."""
