"""The one wiring: settings -> robot -> controller -> API (+ the 3D scene and its proxy) -> uvicorn.

``build`` is used by the CLI, the tests and the benchmarks alike, so what runs in a test is what runs
for a researcher. Shutdown (Ctrl-C or SIGTERM): uvicorn stops serving (open connections get at most
``GRACEFUL_SHUTDOWN_S``), then the controller makes a controlled stop, turns cable torque off, reads it
back and closes the port; the last line says what was confirmed, and why not when it was not. A second
signal at any point forces the exit at once with status 128 + the signal (130 for Ctrl-C): the
shutdown is skipped, so cable torque is not confirmed off (the servos' Bus Watchdog stops them when the
host falls silent).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import uvicorn
from fastapi import FastAPI

from hardware.errors import HardwareError
from hardware.factory import make_fake_robot, make_robot, make_sim_robot
from hardware.interface import Robot
from hardware.os_thread import freeze_startup_heap, prompt_gil_handoff, request_nice
from server.api import create_app, web_dir
from server.api.auth import is_loopback, new_token
from server.api.compat_uvicorn import HookedServer
from server.api.http_limits import uvicorn_limits
from server.api.logs import install_redaction
from server.core import Controller, MotorIds
from server.preflight import check_ports
from server.scene_supervisor import SceneInThread, SceneSupervisor, internal_url
from server.settings import Settings, setting_values
from server.trials.live import LiveServer, live_host
from server.trials.live_origins import console_origins
from server.trials.recorder import TrialRecorder
from server.trials.store import TrialStore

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
    scene: SceneSupervisor | SceneInThread | None = None
    """What runs the 3D scene (its own process; in this process only for tests); None when headless."""
    store: TrialStore | None = None
    """The trials directory (``--data-dir``)."""
    recorder: TrialRecorder | None = None
    """The trial recorder (``/api/trials``), its thread running from ``build`` until :meth:`stop`."""
    live: LiveServer | None = None
    """The live Foxglove stream (``--foxglove-port``), or None."""
    _started: bool = field(default=False, repr=False)

    def start(self) -> None:
        """Recover the trials a killed server left unfinished, then start the gait thread (the scene, when
        there is one, already draws from the snapshot)."""
        if self.store is not None:
            try:
                self.store.recover_unfinished()
            except OSError as exc:  # an unreadable data dir must not keep the robot from starting
                log.error("trials: cannot look for unfinished trials in %s: %s", self.store.root, exc)
        prompt_gil_handoff()  # the process's interpreter setting, chosen here at the composition root
        self.controller.start()
        self._started = True

    def start_scene(self, console_url: str) -> None:
        """Start the 3D scene against the console's API at ``console_url`` (once it listens)."""
        if self.scene is not None:
            self.scene.start(console_url)

    def stop_scene(self) -> None:
        """Stop the 3D scene (before the API stops serving: it releases the leases it took there)."""
        if self.scene is not None:
            self.scene.stop()
            self.scene = None

    def stop(self) -> None:
        """Stop the scene, then the controller (controlled stop, torque off, port closed), then finish a
        trial still recording (its controlled stop included) and the live stream."""
        self.stop_scene()
        if self._started:
            self.controller.stop()
            self._started = False
        else:
            # Never started: the robot was made (an emulator may be running) but never connected.
            self.controller.robot.close()
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        if self.live is not None:
            self.live.stop()
            self.live = None


def build(settings: Settings, *, token: str | None = None, scene: bool | None = None,
          scene_in_thread: bool = False, page: bool = True, web_root: Path | None = None) -> Console:
    """The console for ``settings``: the gait thread not yet started, and the 3D scene (``scene``, by
    default unless headless) ready to start in its own process once the API listens
    (:meth:`Console.start_scene`), behind the app's ``/viser`` proxy. ``scene_in_thread`` runs the same
    scene in this process instead, for tests that look inside it. ``page`` serves the console page at
    ``/`` from ``web_root`` (default: the installed page, :func:`~server.api.web_dir`, which raises
    FileNotFoundError when it is missing); scripted runs, which serve nothing, pass False."""
    if page and web_root is None:
        web_root = web_dir()
    robot_cfg = settings.robot
    robot: Robot
    time_scale = 1.0
    if settings.backend == "emulator":
        lockstep_s = 1.0 / settings.controller.rate_hz if settings.lockstep else None
        robot = make_robot(backend="emulator", config=robot_cfg, pacing=settings.pacing,
                           process=settings.emulator_process, lockstep_s=lockstep_s)
        if settings.lockstep:
            time_scale = math.inf  # the loop never waits; the emulator's clock moves one period a tick
    elif settings.backend == "fake":  # tests only: the in-memory robot (hardware/fake.py)
        lockstep_s = 1.0 / settings.controller.rate_hz if settings.lockstep else None
        robot = make_fake_robot(robot_cfg, lockstep_s=lockstep_s)
        if settings.lockstep:
            time_scale = math.inf
    elif settings.backend == "sim":
        sim = settings.sim
        robot = make_sim_robot(robot_cfg, arena=sim.arena, speed=sim.speed, seed=sim.seed,
                               rate_hz=settings.controller.rate_hz)
        time_scale = sim.speed  # the gait loop keeps pace with the physics: K ticks per period of wall time
    else:
        robot = make_robot(backend="dynamixel", config=robot_cfg, device=settings.device)
    controller = Controller(
        robot, geometry=robot_cfg.geometry, config=settings.controller, backend=settings.backend,
        motor_ids=MotorIds(robot_cfg.cable_left_ids, robot_cfg.cable_right_ids, robot_cfg.roll_ids),
        time_scale=time_scale,
    )
    routers = []
    scene_link: SceneSupervisor | SceneInThread | None = None
    if (not settings.server.headless) if scene is None else scene:
        from server.api.viser_proxy import viser_proxy_router

        host = settings.server.host
        kind = SceneInThread if scene_in_thread else SceneSupervisor
        scene_link = kind(data_dir=settings.server.data_dir, max_rate_hz=settings.server.scene_fps,
                          shadows=settings.server.scene_shadows, token=token,
                          public_url=public_url(host, settings.server.port))
        routers.append(viser_proxy_router(scene=scene_link, token=token))
    app = create_app(controller, token=token, web_root=web_root, routers=routers,
                     allowed_origins=settings.server.allowed_origins,
                     scene_rate_hz=None if scene_link is None else settings.server.scene_fps)
    app.state.scene_link = scene_link
    store = TrialStore(settings.server.data_dir)
    recorder = TrialRecorder(controller, store, metadata=trial_metadata(settings))
    app.state.trial_store, app.state.trial_recorder = store, recorder
    console = Console(settings=settings, controller=controller, app=app, token=token, scene=scene_link,
                      store=store, recorder=recorder)
    if settings.server.foxglove_port is not None:
        try:
            origins = (*console_origins(settings.server.host, settings.server.port),
                       *settings.server.allowed_origins)
            console.live = LiveServer(recorder, port=settings.server.foxglove_port,
                                      host=live_host(settings.server.host, token=token is not None),
                                      allowed_origins=origins, token=token)
        except OSError:
            console.stop()
            raise
    return console


def public_url(host: str, port: int) -> str:
    """Where users open the console for a bind (a wildcard bind is shown as this machine's loopback;
    view-only 3D viewers are told to go there)."""
    shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
    return f"http://[{shown}]:{port}/" if ":" in shown else f"http://{shown}:{port}/"


def trial_metadata(settings: Settings) -> dict[str, dict[str, str]]:
    """The MCAP metadata every trial carries: the settings, the calibration and the software versions."""
    from importlib.metadata import PackageNotFoundError, version

    def ver(package: str) -> str:
        try:
            return version(package)
        except PackageNotFoundError:
            return "not installed"

    robot = settings.robot
    zeros = None if robot.zeros is None else {str(k): v for k, v in robot.zeros.items()}
    calibration = {
        "zeros": json.dumps(zeros), "signs": json.dumps({str(k): v for k, v in robot.signs.items()}),
        "cable_left_ids": json.dumps(robot.cable_left_ids),
        "cable_right_ids": json.dumps(robot.cable_right_ids), "roll_ids": json.dumps(robot.roll_ids),
        "geometry": json.dumps(dataclasses.asdict(robot.geometry), default=str),
        "source": str(robot.source) if robot.source else "(built-in defaults)",
    }
    return {
        "settings": {k: json.dumps(v, default=str) for k, v in setting_values(settings).items()},
        "calibration": calibration,
        "software": {"morphing-milr": ver("morphing-milr"), "python": sys.version.split()[0],
                     "foxglove-sdk": ver("foxglove-sdk"), "mcap": ver("mcap")},
    }


def shutdown_line(console: Console) -> str:
    """What the shutdown really did, from the last State and the close read-back."""
    state = console.controller.snapshot()
    stop = "controlled stop" if state.motion == "idle" else f"stopped while {state.motion} (not finished)"
    loop = console.controller.loop
    ids = console.controller.motor_ids
    if loop.close_confirmed:
        n = len(ids.all) if ids else "every"
        return f"shut down: {stop}, cable torque off, port closed (torque off read back from {n} motors)"
    faults = loop.close_problem or "; ".join(f.message for f in state.faults) or "the robot was not connected"
    return f"shut down: {stop}, port closed; cable torque off NOT confirmed: {faults}"


FORCED_EXIT_ESTOP_WAIT_S = 0.2
"""How long a forced exit waits for the gait thread to cut cable torque (it checks once a period)."""


def _say(text: str) -> None:
    """One line to stderr from a signal handler: a raw write, with no lock and no buffer that the
    interrupted code may be in the middle of (a print there can raise "reentrant call")."""
    os.write(2, (text + "\n").encode())


class _Signals:
    """SIGINT/SIGTERM for the whole of ``serve``: the first stops uvicorn (and the shutdown then runs),
    a second cuts cable torque and forces the exit at once.

    The handler runs between two bytecodes of the main thread, which may hold any lock at that moment
    (the controller's inbox, a log handler's stream): so it takes none. It sets flags that uvicorn and
    the gait thread poll, and writes with :func:`_say`.
    """

    def __init__(self, console: Console, *, exit_now: Callable[[int], object] = os._exit) -> None:
        self.console = console
        self.server: uvicorn.Server | None = None
        self.count = 0
        self.exit_now = exit_now

    def __call__(self, signum: int, frame: Any) -> None:
        self.count += 1
        name = signal.Signals(signum).name
        if self.count == 1:
            _say(f"milr: {name}: shutting down (a second signal forces the exit)")
            if self.server is not None:
                self.server.should_exit = True
            if self.console.store is not None:
                # Report and CSV children end now and their callers are answered (a stop request gets its
                # trial, with why the report is missing), not a 500 after uvicorn's grace period. No lock.
                self.console.store.shutdown(f"the server is shutting down ({name})")
            return
        loop = self.console.controller.loop
        loop.estop_from_signal = True
        deadline = time.monotonic() + FORCED_EXIT_ESTOP_WAIT_S
        while not (loop.estop_latched and loop.estop_confirmed) and time.monotonic() < deadline:
            time.sleep(0.002)  # the gait thread runs meanwhile: it holds no lock this thread needs
        if loop.estop_latched and loop.estop_confirmed:
            cut = "e-stop written to the bus (cable torque off), not read back"
        else:
            cut = "cable torque off NOT confirmed"
        _say(f"milr: {name} again: forced exit, shutdown skipped; {cut}")
        self.exit_now(128 + signum)

    @contextlib.contextmanager
    def installed(self) -> Iterator[None]:
        previous = {s: signal.signal(s, self) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)


def serve(settings: Settings) -> int:
    """``milr serve``: build, start, serve until Ctrl-C or SIGTERM, shut down cleanly."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    install_redaction()
    host, port = settings.server.host, settings.server.port
    token = None if is_loopback(host) else new_token()
    # Before any thread or child exists, so that all inherit it; the gait thread then takes SCHED_FIFO.
    niceness = request_nice(settings.server.nice)
    log.info("console threads: %s (the real-time loop asks for SCHED_FIFO)", niceness)
    try:
        # A missing page or a busy port is found before the robot is connected and torqued.
        web_root = web_dir()
        check_ports(settings)
        console = build(settings, token=token, web_root=web_root)
    except (ValueError, HardwareError, OSError) as exc:  # ConfigError is a ValueError; OSError: a port
        print(f"milr serve: {exc}", file=sys.stderr)
        return 2
    signals = _Signals(console)
    with signals.installed():
        try:
            freeze_startup_heap()  # before the gait thread runs: the one full collection stalls nobody
            console.start()
            cfg = console.controller.config
            url = public_url(host, port) + (f"?token={token}" if token else "")
            print(f"milr: {settings.backend} robot, gait loop {cfg.rate_hz:g} Hz, "
                  f"deadman {cfg.deadman_s:g} s", flush=True)
            print(f"milr: open {url}", flush=True)
            print(f"milr: trials recorded into {settings.server.data_dir.resolve()}", flush=True)
            if console.live is not None:
                print(f"milr: live Foxglove stream on ws://{console.live.host}:{console.live.port} "
                      f"(read-only)", flush=True)
            if token and host in ("0.0.0.0", "::"):
                print("milr: (from another machine use this machine's address in place of 127.0.0.1)",
                      flush=True)
            # permessage-deflate would compress every snapshot once per client: CPU for little gain on a
            # LAN. Fast pings: the viser panel's lease lives as long as its socket, so a laptop that drops
            # off the network must be noticed in about a second, not after uvicorn's default 40 s.
            # The 3D scene starts once the API listens and stops before it stops serving (``_Signals``
            # owns SIGINT/SIGTERM for the whole run). Its stop waits for the scene process to end, which
            # releases its leases here: off the event loop.
            server = HookedServer(uvicorn.Config(
                console.app, host=host, port=port, log_level="info", lifespan="on",
                ws_per_message_deflate=False, ws_ping_interval=WS_PING_INTERVAL_S,
                ws_ping_timeout=WS_PING_TIMEOUT_S, **uvicorn_limits(),
            ), on_started=lambda cfg: console.start_scene(internal_url(cfg.host, cfg.port)),
                before_shutdown=lambda: asyncio.to_thread(console.stop_scene))
            signals.server = server
            if signals.count == 0:  # a signal during start-up: go straight to the shutdown
                server.run()
        except KeyboardInterrupt:  # a signal before the handlers were in place (or from a test harness)
            log.info("interrupted")
        finally:
            console.stop()
            log.info(shutdown_line(console))
    return 0
