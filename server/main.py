"""`milr serve`: config -> robot -> controller -> app (+ optional 3D scene) -> uvicorn.

Shutdown (Ctrl-C or SIGTERM): uvicorn stops serving, then the controller makes a controlled
stop, turns cable torque off and closes the port (``Controller.stop`` -> ``robot.close``).
"""

from __future__ import annotations

import logging
import signal
import sys
from pathlib import Path
from typing import Any

import uvicorn

from hardware.config import load_config
from hardware.errors import HardwareError
from hardware.factory import make_robot
from server.app import create_app
from server.auth import is_loopback, new_token
from server.config import server_config_from
from server.controller import Controller

log = logging.getLogger("milr.serve")

WS_PING_INTERVAL_S = 0.5
"""How often uvicorn pings each WebSocket client, s."""
WS_PING_TIMEOUT_S = 1.0
"""A client that has not answered a ping within this long is dropped, s."""


def build(
    *,
    backend: str,
    device: str | None,
    baud: int | None,
    rate_hz: float | None,
    config_path: Path | None,
    deadman_s: float | None,
    token: str | None,
    pacing: bool = True,
    overrides: dict[str, float] | None = None,
) -> tuple[Controller, Any]:
    """The controller (not started) and its app: shared by ``serve`` and the tests."""
    robot_cfg = load_config(config_path)
    cfg = server_config_from(dict(robot_cfg.extra), rate_hz=rate_hz, deadman_s=deadman_s, **(overrides or {}))
    if backend == "emulator":
        robot = make_robot(backend="emulator", config=robot_cfg, baud=baud, pacing=pacing)
    else:
        robot = make_robot(backend="dynamixel", config=robot_cfg, device=device, baud=baud)
    controller = Controller(robot, geometry=robot_cfg.geometry, config=cfg, backend=backend)
    return controller, create_app(controller, token=token)


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def serve(
    *,
    backend: str,
    device: str | None,
    baud: int | None,
    host: str,
    port: int,
    rate_hz: float,
    headless: bool,
    config_path: Path | None,
    deadman_s: float,
) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    token = None if is_loopback(host) else new_token()
    try:
        controller, app = build(
            backend=backend, device=device, baud=baud, rate_hz=rate_hz, config_path=config_path,
            deadman_s=deadman_s, token=token,
        )
    except (ValueError, HardwareError) as exc:  # ConfigError is a ValueError
        print(f"milr serve: {exc}", file=sys.stderr)
        return 2
    controller.start()
    scene = None
    try:
        if not headless:
            from server.scene import start_scene
            from server.viser_proxy import install_viser_proxy

            scene = start_scene(controller)
            install_viser_proxy(app, viser_port=scene.port, token=token)
        shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
        url = f"http://{shown}:{port}/" + (f"?token={token}" if token else "")
        print(f"milr: {backend} robot, gait loop {controller.config.rate_hz:g} Hz, "
              f"deadman {controller.config.deadman_s:g} s", flush=True)
        print(f"milr: open {url}", flush=True)
        if token and host in ("0.0.0.0", "::"):
            print("milr: (from another machine use this machine's address in place of 127.0.0.1)", flush=True)
        # permessage-deflate would compress every snapshot once per client: CPU for little gain on
        # a LAN, and it grows with the number of watchers.
        # Fast WebSocket pings: the viser panel's lease lives as long as its socket, so a laptop that
        # drops off the network must be noticed in about a second, not after uvicorn's default 40 s.
        server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="info", lifespan="on",
                                               ws_per_message_deflate=False,
                                               ws_ping_interval=WS_PING_INTERVAL_S,
                                               ws_ping_timeout=WS_PING_TIMEOUT_S))
        # uvicorn stops gracefully on SIGINT/SIGTERM, then re-raises the signal with the previous
        # handler: make SIGTERM (docker stop, systemd) raise like Ctrl-C so the finally below runs.
        signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            server.run()
        except KeyboardInterrupt:
            # uvicorn shuts down gracefully on SIGINT and then re-raises it: that is a normal exit.
            log.info("interrupted")
    finally:
        if scene is not None:
            scene.stop()
        controller.stop()
        log.info("shut down: controlled stop, cable torque off, port closed")
    return 0
