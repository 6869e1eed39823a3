"""The one wiring: settings -> robot -> controller -> API (+ the 3D scene and its proxy) -> uvicorn.

``build`` is used by the CLI, the tests and the benchmarks alike, so what runs in a test is what runs
for a researcher. Shutdown (Ctrl-C or SIGTERM): uvicorn stops serving, then the controller makes a
controlled stop, turns cable torque off and closes the port.
"""

from __future__ import annotations

import logging
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import uvicorn
from fastapi import FastAPI

from hardware.errors import HardwareError
from hardware.factory import make_robot
from server.api import create_app
from server.api.auth import is_loopback, new_token
from server.core import Controller, MotorIds
from server.settings import Settings

log = logging.getLogger("milr.serve")

WS_PING_INTERVAL_S = 0.5
"""How often uvicorn pings each WebSocket client, s."""
WS_PING_TIMEOUT_S = 1.0
"""A client that has not answered a ping within this long is dropped, s."""


@dataclass
class Console:
    """A built console: the controller (not started until :meth:`start`), its app and its scene."""

    settings: Settings
    controller: Controller
    app: FastAPI
    token: str | None
    """The access token (None on a loopback bind: no token needed)."""
    scene: Any = None
    """The viser ``SceneServer`` (None when headless)."""
    _started: bool = field(default=False, repr=False)

    def start(self) -> None:
        """Start the gait thread (the scene, when there is one, already draws from the snapshot)."""
        self.controller.start()
        self._started = True

    def stop(self) -> None:
        """Stop the scene, then the controller (controlled stop, torque off, port closed)."""
        if self.scene is not None:
            self.scene.stop()
            self.scene = None
        if self._started:
            self.controller.stop()
            self._started = False
        else:
            # Never started: the robot was made (an emulator may be running) but never connected.
            self.controller.robot.close()


def build(settings: Settings, *, token: str | None = None, scene: bool | None = None,
          web_root: Path | None = None) -> Console:
    """The console for ``settings``: the gait thread not yet started, the 3D scene (``scene``, by default
    unless headless) already listening on loopback behind the app's ``/viser`` proxy."""
    robot_cfg = settings.robot
    if settings.backend == "emulator":
        robot = make_robot(backend="emulator", config=robot_cfg, pacing=settings.pacing)
    else:
        robot = make_robot(backend="dynamixel", config=robot_cfg, device=settings.device)
    controller = Controller(
        robot, geometry=robot_cfg.geometry, config=settings.controller, backend=settings.backend,
        motor_ids=MotorIds(robot_cfg.cable_left_ids, robot_cfg.cable_right_ids, robot_cfg.roll_ids),
    )
    routers = []
    scene_server = None
    if (not settings.server.headless) if scene is None else scene:
        from server.api.viser_proxy import viser_proxy_router
        from server.scene import start_scene

        scene_server = start_scene(controller)
        routers.append(viser_proxy_router(viser_port=scene_server.port, token=token))
    app = create_app(controller, token=token, web_root=web_root, routers=routers)
    return Console(settings=settings, controller=controller, app=app, token=token, scene=scene_server)


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def serve(settings: Settings) -> int:
    """``milr serve``: build, start, serve until Ctrl-C or SIGTERM, shut down cleanly."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    host, port = settings.server.host, settings.server.port
    token = None if is_loopback(host) else new_token()
    try:
        console = build(settings, token=token)
    except (ValueError, HardwareError) as exc:  # ConfigError is a ValueError
        print(f"milr serve: {exc}", file=sys.stderr)
        return 2
    try:
        console.start()
        cfg = console.controller.config
        shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
        url = f"http://{shown}:{port}/" + (f"?token={token}" if token else "")
        print(f"milr: {settings.backend} robot, gait loop {cfg.rate_hz:g} Hz, deadman {cfg.deadman_s:g} s",
              flush=True)
        print(f"milr: open {url}", flush=True)
        if token and host in ("0.0.0.0", "::"):
            print("milr: (from another machine use this machine's address in place of 127.0.0.1)", flush=True)
        # permessage-deflate would compress every snapshot once per client: CPU for little gain on a LAN.
        # Fast pings: the viser panel's lease lives as long as its socket, so a laptop that drops off the
        # network must be noticed in about a second, not after uvicorn's default 40 s.
        server = uvicorn.Server(uvicorn.Config(
            console.app, host=host, port=port, log_level="info", lifespan="on", ws_per_message_deflate=False,
            ws_ping_interval=WS_PING_INTERVAL_S, ws_ping_timeout=WS_PING_TIMEOUT_S,
        ))
        # uvicorn stops gracefully on SIGINT/SIGTERM and then re-raises the signal with the previous handler:
        # make SIGTERM (docker stop, systemd) raise like Ctrl-C so the finally below runs.
        signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            server.run()
        except KeyboardInterrupt:
            log.info("interrupted")
    finally:
        console.stop()
        log.info("shut down: controlled stop, cable torque off, port closed")
    return 0
