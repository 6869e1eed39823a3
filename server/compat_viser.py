"""Every reliance of the console on viser's internals (and on the websockets calls viser makes), in one place.

Checked on viser 1.1.1 with websockets 16.1.1 (:data:`CHECKED_ON`); ``tests/test_compat_viser.py`` fails,
naming the installed version and what moved, when an upgrade changes any of these. It sits beside the
layers, not in one: both ``server.api`` (the proxy) and ``server.scene`` use it, they never import each
other and the core may not import viser, so it imports nothing of the console (``tests/test_layers.py``).

- **message classes** (``viser._messages``): the proxy reads every frame as a viser message
  (``Message.deserialize``) and knows their ``type`` names (``Message._subclass_from_type_string``), and
  the scene's gate sorts by class (the camera, share-URL and file-upload messages), all to check what
  a client sends before viser acts on it; no public API names them;
- **the client bundle**: ``client/build`` inside the installed package, which the proxy serves
  (:data:`CLIENT_DIR`);
- **dispatch**: ``ViserServer._websock_server`` and ``_handle_incoming_message`` on it and on each
  connection (``WebsockServer.on_client_connect`` hands the connection over before its first message
  is read): the proxy gate wraps both to drop what a client without the proxy's secret sends
  (:func:`gate_dispatch`);
- **handshakes**: ``WebsockServer._live_connections`` (client id -> websockets connection, with its
  ``request``), the only record of a client's handshake headers (:func:`handshake_header`);
- **viser's port**: ``viser.infra._infra._message_consumer`` (each connection's receive loop) and the
  ``websockets.asyncio.server.serve`` call viser's server thread makes, replaced to bound frames, check
  Origin/Host and keep a malformed frame to one log line (:func:`wire_internals`,
  :func:`replace_message_consumer`, :func:`serve_replaced`);
- **fast poses**: ``SetOrientationMessage``/``SetPositionMessage``, a scene node's state ``_impl``
  (``wxyz``, ``position``, ``name``, ``removed``, ``api``) and ``SceneApi._queue_scene_message``, so
  ``server.scene.props`` moves a node without viser's per-call checks; it falls back to the public
  setters when one is missing (:data:`POSE_MESSAGES`, :data:`SCENE_QUEUE`, :func:`node_state`,
  :func:`queue_scene_message`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Coroutine, Iterator
from importlib import metadata
from pathlib import Path
from typing import Any

import viser
import websockets.asyncio.server
from viser import _messages, infra
from viser.infra import _infra

CHECKED_ON = "1.1.1"
"""The viser version these reliances were read from."""


def installed_version() -> str:
    """The installed viser's version, for messages ("unknown" when its metadata is missing)."""
    try:
        return metadata.version("viser")
    except metadata.PackageNotFoundError:
        return "unknown"


# --- messages ----------------------------------------------------------------------------------------
Message = _messages.Message
"""The base class of viser's messages."""

CAMERA_MESSAGE: type[Message] = _messages.ViewerCameraMessage
SHARE_MESSAGES: tuple[type[Message], ...] = (_messages.ShareUrlRequest, _messages.ShareUrlDisconnect)
UPLOAD_MESSAGES: tuple[type[Message], ...] = (_messages.FileTransferStartUpload, _messages.FileTransferPart)


def message_type_names() -> frozenset[str]:
    """The ``type`` names of viser's messages (what a frame's ``type`` field may hold)."""
    return frozenset(_messages.Message._subclass_from_type_string())


def deserialize(frame: bytes) -> infra.Message:
    """A frame read as a viser message; raises whatever viser's decoder raises for a malformed one."""
    return _messages.Message.deserialize(frame)


CLIENT_DIR = Path(viser.__file__).resolve().parent / "client" / "build"
"""viser's prebuilt client bundle (ships with the wheel)."""

# --- dispatch and handshakes -------------------------------------------------------------------------
Dispatch = Callable[[infra.ClientId, infra.Message], Coroutine[Any, Any, None]]
"""viser's handler of one incoming message (``_handle_incoming_message``)."""


def gate_dispatch(server: viser.ViserServer, wrap: Callable[[Dispatch], Dispatch]) -> None:
    """Put ``wrap(dispatch)`` in front of both of viser's dispatch paths of ``server``.

    Raises RuntimeError when viser has no such hook: a gate must fail at start, never open.
    """
    websock = server._websock_server
    if not callable(getattr(websock, "_handle_incoming_message", None)):
        raise RuntimeError("this viser has no WebsockServer._handle_incoming_message: the panel's "
                           "proxy gate needs viser 1.1")
    # Both dispatch paths of viser 1.1 go through ``_handle_incoming_message``: the server's (shared
    # widgets) and each connection's (client-scoped widgets, the camera). Wrap both, the latter
    # when the socket opens, before viser reads the connection's first message.
    # The hook replaces viser's method on the instance (mypy refuses assigning to a method, and types
    # the attribute with its self).
    websock._handle_incoming_message = wrap(  # type: ignore[method-assign, assignment]
        websock._handle_incoming_message)

    def guard_connection(connection: Any) -> None:
        connection._handle_incoming_message = wrap(connection._handle_incoming_message)

    websock.on_client_connect(guard_connection)


def handshake_header(server: viser.ViserServer, client_id: int, header: str) -> str | None:
    """The value of ``header`` in viser client ``client_id``'s handshake, or None (also once it left)."""
    # viser 1.1 keeps each live client's websockets connection, with its handshake request, in
    # WebsockServer._live_connections; no public API exposes the handshake headers.
    connections = getattr(server._websock_server, "_live_connections", {})
    request = getattr(connections.get(client_id), "request", None)
    return None if request is None else request.headers.get(header)


# --- viser's port ------------------------------------------------------------------------------------
def wire_internals() -> Callable[..., Any]:
    """The ``websockets.asyncio.server.serve`` viser's server thread calls; RuntimeError when it or
    viser's ``_message_consumer`` is not there (the bounds must fail at start, never open)."""
    original = getattr(websockets.asyncio.server, "serve", None)
    if not callable(original) or not callable(getattr(_infra, "_message_consumer", None)):
        raise RuntimeError("this viser/websockets lacks the internals the bounded viser port needs "
                           "(websockets.asyncio.server.serve, viser.infra._infra._message_consumer)")
    return original


def replace_message_consumer(consumer: Callable[[Any, Callable[[Any], None], Any], Coroutine[Any, Any, None]]
                             ) -> None:
    """Make ``consumer(websocket, handle_message, message_class)`` every new connection's receive loop
    (for the life of the process: viser looks the name up as each connection opens)."""
    # Ours takes any websocket and message class; viser types its own with its classes.
    _infra._message_consumer = consumer  # type: ignore[assignment]


@contextlib.contextmanager
def serve_replaced(serve: Callable[..., Any], original: Callable[..., Any]) -> Iterator[None]:
    """Within this block, viser's server thread calls ``serve`` for ``websockets.asyncio.server.serve``;
    ``original`` is put back on leaving."""
    # websockets types serve as a class; the patch puts a function in its place for the block.
    websockets.asyncio.server.serve = serve  # type: ignore[misc, assignment]
    try:
        yield
    finally:
        websockets.asyncio.server.serve = original  # type: ignore[misc, assignment]


# --- fast poses --------------------------------------------------------------------------------------
POSE_MESSAGES: dict[str, tuple[type[Any] | None, int]] = {
    "wxyz": (getattr(_messages, "SetOrientationMessage", None), 4),
    "position": (getattr(_messages, "SetPositionMessage", None), 3),
}
"""Pose field -> (the message viser's setter queues, or None if this viser has none; its length)."""

SCENE_QUEUE = hasattr(viser.SceneApi, "_queue_scene_message")
"""Whether this viser has the owner-stamping queue its setters send scene messages through."""


def node_state(node: viser.SceneNodeHandle) -> Any | None:
    """A scene node's state (``name``, ``removed``, ``api``, its pose arrays), or None."""
    return getattr(node, "_impl", None)


def queue_scene_message(state: Any, message: Any) -> None:
    """Queue ``message`` as the node's own setters do, through its scene's queue."""
    state.api._queue_scene_message(message)
