"""viser still has every internal ``server.compat_viser`` relies on, in the shape it needs.

Each assertion names the installed version and what changed, so an upgrade fails here, clearly, rather
than as a proxy gate that guards nothing or a viser port without its bounds. (The gate and the bounds
themselves, on a running viser, are tests/test_viser_security.py's.)"""

from __future__ import annotations

import dataclasses
import inspect

import pytest
import viser
import websockets.asyncio.server
from viser import _messages, _scene_handles
from viser.infra import _infra

from server import compat_viser as compat
from server.scene import props

pytestmark = pytest.mark.unit

VERSION = f"viser {compat.installed_version()} (checked on {compat.CHECKED_ON})"


def _params(func: object) -> list[str]:
    return list(inspect.signature(func).parameters)  # type: ignore[arg-type]


def test_message_classes() -> None:
    for cls in (compat.CAMERA_MESSAGE, *compat.SHARE_MESSAGES, *compat.UPLOAD_MESSAGES):
        assert issubclass(cls, _messages.Message), f"{VERSION}: {cls.__name__} is no viser message"
    names = compat.message_type_names()
    for name in ("ViewerCameraMessage", "GuiUpdateMessage", "ShareUrlRequest", "FileTransferStartUpload"):
        assert name in names, (f"{VERSION}: Message._subclass_from_type_string() has no {name} "
                               "(the proxy would refuse or miss it)")
    assert _params(_messages.Message.deserialize) == ["message"], (
        f"{VERSION}: Message.deserialize{inspect.signature(_messages.Message.deserialize)} changed")


def test_client_bundle() -> None:
    assert (compat.CLIENT_DIR / "index.html").is_file(), (
        f"{VERSION}: no client/build/index.html in the package: the proxy serves {compat.CLIENT_DIR}")


def test_dispatch_hooks() -> None:
    assert "self._websock_server =" in inspect.getsource(viser.ViserServer.__init__), (
        f"{VERSION}: ViserServer no longer keeps its WebsockServer in _websock_server")
    for cls in (_infra.WebsockServer, _infra.WebsockClientConnection):
        hook = getattr(cls, "_handle_incoming_message", None)
        assert callable(hook) and inspect.iscoroutinefunction(hook), (
            f"{VERSION}: {cls.__name__}._handle_incoming_message is gone or no longer a coroutine: "
            "the proxy gate wraps it")
        assert _params(hook) == ["self", "client_id", "message"], (
            f"{VERSION}: {cls.__name__}._handle_incoming_message{inspect.signature(hook)} changed")
    handler = inspect.getsource(_infra.WebsockServer)
    for path in ("self._handle_incoming_message(client_id, message)",
                 "client_connection._handle_incoming_message(client_id, message)"):
        assert path in handler, f"{VERSION}: WebsockServer no longer dispatches through {path}"
    # The connection must be handed to on_client_connect before its first message is read.
    assert handler.index("self._client_connect_cb:") < handler.index("_message_consumer("), (
        f"{VERSION}: on_client_connect now runs after the connection's messages are read: "
        "its first messages would pass the gate")
    assert callable(getattr(_infra.WebsockServer, "on_client_connect", None))


def test_handshake_record() -> None:
    src = inspect.getsource(_infra.WebsockServer)
    assert "self._live_connections[client_id] = connection" in src, (
        f"{VERSION}: WebsockServer no longer records each client's connection in _live_connections: "
        "handshake_header would find no header and every client would be view only")
    assert "self.request" in inspect.getsource(websockets.asyncio.server.ServerConnection), (
        "websockets: ServerConnection has no request (the handshake headers)")


def test_port_internals() -> None:
    assert compat.wire_internals() is websockets.asyncio.server.serve
    consumer = getattr(_infra, "_message_consumer", None)
    assert consumer is not None and len(_params(consumer)) == 3, (
        f"{VERSION}: viser.infra._infra._message_consumer is gone or takes other than "
        "(websocket, handle_message, message_class)")
    src = inspect.getsource(_infra)
    assert "websockets.asyncio.server.serve(" in src, (
        f"{VERSION}: viser no longer calls websockets.asyncio.server.serve by that path: the frame, "
        "Origin and Host bounds of bounded_viser would not apply")
    assert "_message_consumer(connection, handle_incoming, message_class)" in src, (
        f"{VERSION}: viser no longer looks up _message_consumer by name per connection")


def test_fast_pose_internals() -> None:
    for field, (cls, _length) in compat.POSE_MESSAGES.items():
        assert cls is not None, f"{VERSION}: the message viser sends for a node's {field} is gone"
        assert [f.name for f in dataclasses.fields(cls)][:2] == ["name", field], (
            f"{VERSION}: {cls.__name__} no longer has the fields (name, {field})")
    assert compat.SCENE_QUEUE, f"{VERSION}: SceneApi._queue_scene_message is gone"
    assert _params(viser.SceneApi._queue_scene_message) == ["self", "message"]
    state = {f.name for f in dataclasses.fields(_scene_handles._SceneNodeHandleState)}
    assert {"name", "api", "wxyz", "position", "removed"} <= state, (
        f"{VERSION}: a scene node's state (_impl) lacks some of name, api, wxyz, position, removed: {state}")
    assert "self._impl" in inspect.getsource(_scene_handles.SceneNodeHandle), (
        f"{VERSION}: SceneNodeHandle no longer keeps its state in _impl")
    assert props.FAST_POSES, f"{VERSION}: the scene's fast pose path is off: it pays viser's checks again"
