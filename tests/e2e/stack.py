"""In-process test stack: the emulated robot, the controller, the scene, the app and the proxy on uvicorn.

Also a minimal viser wire client (the same msgpack messages the browser client sends), so GUI
callbacks can be driven through the real WebSocket path, proxy included, without a browser.
"""

from __future__ import annotations

import contextlib
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import uvicorn
import viser
from viser import _messages
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

from server.controller import Controller
from server.main import build
from server.scene import SceneServer, start_scene
from server.viser_proxy import install_viser_proxy
from tests.e2e.serve import ConsoleAccess, write_test_config

VISER_SUBPROTOCOL = Subprotocol(f"viser-v{viser.__version__}")


def wait_until(predicate: Callable[[], Any], *, timeout_s: float = 10.0, what: str = "condition") -> Any:
    """Poll ``predicate`` until it returns something truthy; fail naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.01)


@dataclass
class Stack(ConsoleAccess):
    """A running console on the emulator, with the 3D scene and the proxy."""

    controller: Controller
    scene: SceneServer
    app: Any
    port: int
    token: str | None

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"


@contextlib.contextmanager
def running_stack(*, token: str | None = None, deadman_s: float = 0.0) -> Iterator[Stack]:
    """Start everything; tear it all down (server, scene, controller, emulator) on exit."""
    with tempfile.TemporaryDirectory() as tmp:
        # The emulator shares this process (and two cores) with viser and uvicorn: widen its reply margin.
        config_path = write_test_config(Path(tmp))
        controller, app = build(
            backend="emulator", device=None, baud=None, rate_hz=100.0, config_path=config_path,
            deadman_s=deadman_s, token=token,
        )
    controller.start()
    scene: SceneServer | None = None
    server: uvicorn.Server | None = None
    thread: threading.Thread | None = None
    try:
        scene = start_scene(controller)
        install_viser_proxy(app, viser_port=scene.port, token=token)
        config = uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", lifespan="on")
        server = uvicorn.Server(config)
        thread = threading.Thread(target=server.run, name="uvicorn-test", daemon=True)
        thread.start()
        wait_until(lambda: server.started, what="uvicorn to start")
        port = server.servers[0].sockets[0].getsockname()[1]
        yield Stack(controller=controller, scene=scene, app=app, port=port, token=token)
    finally:
        if server is not None:
            server.should_exit = True
        if thread is not None:
            thread.join(timeout=10.0)
        if scene is not None:
            scene.stop()
        controller.stop()


def encode(message: _messages.Message) -> bytes:
    """A client -> server viser message on the wire (msgpack of the message dict)."""
    return msgspec.msgpack.encode(message.as_serializable_dict())


class ViserWireClient:
    """A viser client speaking the real protocol: announces a camera, then sends GUI updates."""

    def __init__(self, url: str, *, headers: dict[str, str] | None = None) -> None:
        self.ws: ClientConnection = connect(
            url, subprotocols=[VISER_SUBPROTOCOL], max_size=None, compression=None,
            additional_headers=headers or {}, open_timeout=10,
        )
        self.frames_received = 0
        self.binary_frames = 0
        self.bytes_received = 0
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
        self._closed.set()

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
