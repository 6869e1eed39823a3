"""In-process test stack: the console as ``server.app.build`` wires it (emulated robot, controller, scene,
API and proxy), served by uvicorn in a thread, with the 3D scene a client of that API in this process.

Also a minimal viser wire client (the same msgpack messages the browser client sends, and a decoder of
what viser sends back), so GUI callbacks can be driven through the real WebSocket path, proxy included,
without a browser.
"""

from __future__ import annotations

import contextlib
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import viser
import zstandard
from viser import _messages
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

from server.app import Console, build
from server.core import Controller
from server.scene import SceneServer
from server.scene_supervisor import SceneInThread
from server.settings import load_settings
from tests.conftest import live_server, wait_until
from tests.e2e.serve import ConsoleAccess, write_test_config

VISER_SUBPROTOCOL = Subprotocol(f"viser-v{viser.__version__}")


@dataclass
class Stack(ConsoleAccess):
    """A running console on the emulator, with the 3D scene and the proxy."""

    console: Console
    controller: Controller
    scene: SceneServer
    app: Any
    port: int
    token: str | None

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"


@contextlib.contextmanager
def running_stack(*, token: str | None = None, deadman_s: float = 0.0,
                  overrides: dict[str, Any] | None = None) -> Iterator[Stack]:
    """Start everything; tear it all down (server, scene, controller, emulator) on exit. ``overrides``:
    more settings by dotted name (``load_settings``)."""
    with tempfile.TemporaryDirectory() as tmp:
        # The emulator shares this process (and two cores) with viser and uvicorn: widen its reply margin.
        config_path = write_test_config(Path(tmp))
        settings = load_settings(config_path=config_path,
                                 overrides={"rate_hz": 100.0, "deadman_s": deadman_s, **(overrides or {})})
        # The scene in this process (not its own), so tests can look inside it; it is the same client of
        # the API as the child process milr serve starts (tests/test_scene_process.py runs that one).
        console = build(settings, token=token, scene=True, scene_in_thread=True)
    try:
        console.start()
        link = console.scene
        assert isinstance(link, SceneInThread)
        with live_server(console.app) as url:
            console.start_scene(url)
            assert link.server is not None
            port = int(url.rsplit(":", 1)[1])
            try:
                yield Stack(console=console, controller=console.controller, scene=link.server,
                            app=console.app, port=port, token=token)
            finally:
                console.stop_scene()  # while the API still answers: the panel gives back its leases
    finally:
        console.stop()


def encode(message: _messages.Message) -> bytes:
    """A client -> server viser message on the wire (msgpack of the message dict)."""
    return msgspec.msgpack.encode(message.as_serializable_dict())


def decode(frame: bytes) -> list[dict[str, Any]]:
    """The messages of one server -> client viser frame (zstd-compressed msgpack, then raw buffers)."""
    inner_size = int.from_bytes(frame[0:8], "little")
    compressed_size = int.from_bytes(frame[8:16], "little")
    payload = frame[16:16 + compressed_size]
    inner = zstandard.ZstdDecompressor().decompress(payload, max_output_size=inner_size)
    return list(msgspec.msgpack.decode(inner)["messages"])


_POSE_FIELDS = {"SetOrientationMessage": "wxyz", "SetPositionMessage": "position"}


class ViserWireClient:
    """A viser client speaking the real protocol: announces a camera, then sends GUI updates.

    It keeps the GUI messages viser sends it (creations and updates of widgets) and its notifications, so
    a test can see what this one client was shown.
    """

    def __init__(self, url: str, *, headers: dict[str, str] | None = None) -> None:
        self.ws: ClientConnection = connect(
            url, subprotocols=[VISER_SUBPROTOCOL], max_size=None, compression=None,
            additional_headers=headers or {}, open_timeout=10,
        )
        self.frames_received = 0
        self.binary_frames = 0
        self.bytes_received = 0
        # Guards gui_messages and the three below it: appended by the reader thread, read by the test.
        self._gui_lock = threading.Lock()
        self.gui_messages: list[dict[str, Any]] = []
        self.notifications: list[dict[str, Any]] = []
        self.poses: dict[str, dict[str, tuple[float, ...]]] = {}
        """The last ``wxyz`` and ``position`` this client was sent, per scene node name."""
        self.lights: list[dict[str, Any]] = []
        """The default-light settings this client was sent (``EnableLightsMessage``), oldest first."""
        self._closed = threading.Event()
        # viser streams the whole scene at us; drain it so the server never blocks on this client.
        self._reader = threading.Thread(target=self._drain, name="viser-wire-reader", daemon=True)
        self._reader.start()
        self.ws.send(encode(_messages.ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, -1.0, 0.5), fov=1.0, near=0.01, far=100.0,
            image_height=480, image_width=640, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0),
        )))

    def _drain(self) -> None:
        with contextlib.suppress(ConnectionClosed):  # the iterator ends (or raises) when the socket closes
            for frame in self.ws:
                self.frames_received += 1
                self.bytes_received += len(frame)
                if isinstance(frame, bytes):
                    self.binary_frames += 1
                    messages = decode(frame)
                    gui = [m for m in messages if str(m.get("type", "")).startswith("Gui")]
                    shown = [m for m in messages if m.get("type") == "NotificationShowMessage"]
                    moved = [m for m in messages if m.get("type") in _POSE_FIELDS]
                    lit = [m for m in messages if m.get("type") == "EnableLightsMessage"]
                    if gui or shown or moved or lit:
                        with self._gui_lock:
                            self.gui_messages.extend(gui)
                            self.notifications.extend(shown)
                            self.lights.extend(lit)
                            for m in moved:
                                field = _POSE_FIELDS[m["type"]]
                                self.poses.setdefault(m["name"], {})[field] = tuple(m[field])
        self._closed.set()

    def pose(self, name: str) -> dict[str, tuple[float, ...]]:
        """The last orientation and position this client was sent for the node ``name`` (may be empty)."""
        with self._gui_lock:
            return dict(self.poses.get(name, {}))

    def light_settings(self) -> list[tuple[bool, bool]]:
        """Every ``(enabled, cast_shadow)`` of the default lights this client was sent, oldest first."""
        with self._gui_lock:
            return [(m["enabled"], m["cast_shadow"]) for m in self.lights]

    def texts(self, handle: Any) -> list[str]:
        """Every ``content`` this client was sent for the widget ``handle``, oldest first."""
        uuid = handle._impl.uuid
        out: list[str] = []
        with self._gui_lock:
            for m in self.gui_messages:
                if m.get("uuid") != uuid:
                    continue
                content = (m.get("updates") or m.get("props") or {}).get("content")
                if isinstance(content, str):
                    out.append(content)
        return out

    def saw(self, text: str) -> bool:
        """Whether any widget content this client was sent contains ``text``."""
        with self._gui_lock:
            return any(
                isinstance(c := (m.get("updates") or m.get("props") or {}).get("content"), str) and text in c
                for m in self.gui_messages
            )

    def notifications_sent(self) -> list[dict[str, Any]]:
        """The props (``title``, ``body``, ...) of every notification this client was shown."""
        with self._gui_lock:
            return [dict(m.get("props") or {}) for m in self.notifications]

    def set_value(self, handle: Any, value: Any) -> None:
        """What the browser sends when the user changes a widget (or clicks a button: True)."""
        self.ws.send(encode(_messages.GuiUpdateMessage(uuid=handle._impl.uuid, updates={"value": value})))

    def click(self, button: Any) -> None:
        self.set_value(button, True)

    def close(self) -> None:
        self.ws.close()
        self._closed.wait(5.0)
        self._reader.join(timeout=5.0)


def viser_client_ids(scene: SceneServer) -> set[int]:
    return set(scene.server.get_clients())


def _client_id_of(stack: Stack, client: ViserWireClient, *, what: str) -> int:
    """The viser client id of ``client``'s own connection, once the panel knows it.

    Told apart by the per-client widgets viser sent this socket (its operator's "Take control" button), not
    by which id appeared since some moment: a socket the test closed just before can still register late
    on a loaded machine, and its id would then look new.
    """

    def own() -> tuple[int] | None:  # a tuple: client id 0 is falsy
        with client._gui_lock:
            seen = {m.get("uuid") for m in client.gui_messages}
        operators = stack.scene.panel.operators
        mine = [cid for cid in viser_client_ids(stack.scene)
                if (op := operators.get(cid)) is not None and op.take._impl.uuid in seen]
        assert len(mine) <= 1, f"one socket was sent the widgets of several operators: {mine}"
        return (mine[0],) if mine else None

    (client_id,) = wait_until(own, what=what)
    return client_id


def take_in_panel(stack: Stack, client: ViserWireClient, cid: int) -> None:
    """Take control in the 3D panel as viser client ``cid`` (its Take control button), and wait for it."""
    operator = stack.scene.panel.operators.get(cid)
    assert operator is not None
    client.click(operator.take)
    wait_until(lambda: stack.scene.panel.operators.lease_id(cid) is not None,
               what="the client to take control")


def open_wire_client(stack: Stack, *, headers: dict[str, str] | None = None) -> tuple[ViserWireClient, int]:
    """A wire client through the proxy, and its viser client id once the panel knows it."""
    client = ViserWireClient(f"{stack.ws_url}/viser", headers=headers)
    try:
        client_id = _client_id_of(stack, client, what="the panel to see the viser client")
    except BaseException:
        client.close()
        raise
    return client, client_id


def open_direct_client(stack: Stack, *, headers: dict[str, str] | None = None) -> tuple[ViserWireClient, int]:
    """A wire client straight on viser's loopback port (no proxy, so no proxy secret), once the panel
    knows it: what any local user who found the port with ``ss -ltn`` could open."""
    client = ViserWireClient(f"ws://127.0.0.1:{stack.scene.port}", headers=headers)
    try:
        client_id = _client_id_of(stack, client, what="the panel to see the direct viser client")
    except BaseException:
        client.close()
        raise
    return client, client_id
