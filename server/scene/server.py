"""The scene server: viser on loopback, the robot view and the panel, fed by a controller subscription.

The subscription callback runs on the gait thread and only stores the latest State; a separate updater
thread draws at most ``max_rate_hz`` in one atomic batch per frame, refreshes the panel and plots at
``gui_rate_hz``, and heartbeats the leases of connected operators. Nothing here touches the bus or the
controller's state: the panel only submits commands.

Each start makes a new secret (:attr:`SceneServer.proxy_secret`) for the console's proxy to present to
viser; only clients that arrive with it may act (:mod:`server.scene.access`).
"""

from __future__ import annotations

import contextlib
import io
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import viser

from hardware.os_thread import name_os_thread
from server.core.state import State
from server.scene.access import PROXY_SECRET_HEADER, ProxyGate, new_secret, proxy_handshake
from server.scene.operators import SESSION_HEADER
from server.scene.panel import ControlPanel
from server.scene.replay_panel import ReplayDriver
from server.scene.view import DrawnFrame, RobotView, lay_out
from server.scene.wire import bounded_viser

log = logging.getLogger(__name__)


SCENE_THREAD = "milr-scene"
"""OS name of the updater thread (top -H, /proc/<pid>/task/*/comm)."""
VISER_THREAD = "milr-viser"
"""OS name of viser's own event-loop thread."""

MAX_RATE_HZ = 30.0
"""Frames drawn per second at most (60 cost the server about 10 % of a core more with five viewers)."""


class SceneServer:
    """viser server + robot view + GUI panel, fed by a controller subscription."""

    def __init__(
        self,
        controller: Any,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        max_rate_hz: float = MAX_RATE_HZ,
        gui_rate_hz: float = 10.0,
        plot_window_s: float = 10.0,
        heartbeat_s: float = 0.2,
        session_header: str = SESSION_HEADER,
        secret_header: str = PROXY_SECRET_HEADER,
        console_url: str | None = None,
        data_dir: Path | None = None,
        proxy_secret: str | None = None,
        shadows: bool = True,
    ) -> None:
        if max_rate_hz <= 0 or gui_rate_hz <= 0:
            raise ValueError(f"rates must be > 0, got max_rate_hz={max_rate_hz}, gui_rate_hz={gui_rate_hz}")
        self.controller = controller
        # viser prints a banner advertising its own port even with verbose=False; users must open the
        # console's port (the proxy), so keep that banner off the terminal and log the truth instead.
        self.proxy_secret: str = proxy_secret or new_secret()
        """What the proxy must present in ``secret_header`` for its clients to act (made here unless the
        process that starts the scene chose it); never logged."""
        def from_proxy(headers: Any) -> bool:
            return proxy_handshake(headers, self.proxy_secret, secret_header)

        before = set(threading.enumerate())
        with contextlib.redirect_stdout(io.StringIO()), bounded_viser(trusted=from_proxy):
            self.server = viser.ViserServer(host=host, port=port, label="Morphing MILR", verbose=False)
        for thread in set(threading.enumerate()) - before:
            if not thread.name.startswith("Thread-"):
                continue  # one of ours (a gait thread starting meanwhile), not viser's
            # viser's own event loop (its sockets, its message windows): named so a profile or
            # tests/benchmarks/bench_load.py can tell its CPU from the console's.
            thread.name = "viser-server"
            if thread.native_id is not None:
                name_os_thread(VISER_THREAD, native_id=thread.native_id)
        self.port: int = int(self.server.get_port())
        """The loopback port viser listens on (the FastAPI proxy connects here)."""
        # Before any widget exists: every message viser dispatches passes the gate.
        self.gate = ProxyGate(self.server, self.proxy_secret, header=secret_header)
        log.info("3D scene: viser on %s:%d (loopback only), reached through /viser on the console's port",
                 host, self.port)
        lay_out(self.server, controller.geometry)
        # Sent either way, so a viewer that joins later is told too (viser keeps it for late joiners).
        self.server.scene.configure_default_lights(cast_shadow=shadows)
        self.view = RobotView(self.server, controller.geometry)
        # Guards the pairing of the drawn nodes with the State they show (read by ``drawn``), and keeps
        # the live drawing and a replay's apart: the live one is skipped while a replay is shown.
        self._frame_lock = threading.Lock()
        self.replay = ReplayDriver(self.view, rate_hz=max_rate_hz, lock=self._frame_lock)
        self.panel = ControlPanel(self.server, controller, view=self.view, gate=self.gate,
                                  plot_window_s=plot_window_s, session_header=session_header,
                                  console_url=console_url, replay=self.replay, data_dir=data_dir)
        self._min_frame_s = 1.0 / max_rate_hz
        self._gui_period_s = 1.0 / gui_rate_hz
        self._heartbeat_s = heartbeat_s
        # Guards _latest: written by the gait thread's callback, taken by the updater thread.
        self._latest_lock = threading.Lock()
        self._latest: State | None = None
        self._wake = threading.Event()
        self._last_drawn: State | None = None
        self._stop = threading.Event()
        self.frames_drawn = 0
        """Frames pushed to viser so far (for tests and benchmarks)."""
        self.states_received = 0
        """Snapshots the subscription delivered so far."""
        self._unsubscribe: Callable[[], None] = controller.subscribe(self._on_state)
        self._on_state(controller.snapshot())
        self._thread = threading.Thread(target=self._run, name="scene-updater", daemon=True)
        self._thread.start()

    def _on_state(self, state: State) -> None:
        # Runs on the gait thread: keep the newest snapshot and wake the updater, nothing else.
        with self._latest_lock:
            self._latest = state
            self.states_received += 1
        self._wake.set()

    def _take(self) -> State | None:
        with self._latest_lock:
            state, self._latest = self._latest, None
        return state

    def _run(self) -> None:
        name_os_thread(SCENE_THREAD)
        next_frame = 0.0
        next_gui = 0.0
        next_beat = 0.0
        while not self._stop.is_set():
            self._wake.wait(timeout=self._heartbeat_s)
            self._wake.clear()
            if self._stop.is_set():
                break
            now = time.monotonic()
            if now < next_frame:
                # Cap the frame rate; newer snapshots replace older ones while we wait.
                if self._stop.wait(next_frame - now):
                    break
                now = time.monotonic()
            state = self._take()
            try:
                if state is not None:
                    next_frame = now + self._min_frame_s
                    with self._frame_lock:
                        if not self.replay.active:
                            self.view.draw_state(state)
                            self._last_drawn = state
                            self.frames_drawn += 1
                    self.panel.record(state)
                    if now >= next_gui:
                        next_gui = now + self._gui_period_s
                        self.panel.sync(state)
                if now >= next_beat:
                    next_beat = now + self._heartbeat_s
                    self.panel.keep_leases_alive()
            except Exception:
                # Keep drawing: one bad frame must not freeze the view; the traceback goes to the log.
                log.exception("scene updater: frame failed")

    def drawn(self) -> DrawnFrame:
        """The last drawn State with the poses the scene nodes hold for it, read atomically."""
        with self._frame_lock:
            return DrawnFrame(
                state=self._last_drawn,
                measured=self.view.module_poses("measured"),
                commanded=self.view.module_poses("commanded"),
                root=self.view.root_pose(),
                true=self.view.module_poses("true") if "true" in self.view.bodies else None,
            )

    def wait_for_frame(self, *, after: int, timeout_s: float = 5.0) -> bool:
        """Block until more than ``after`` frames were drawn (tests)."""
        deadline = time.monotonic() + timeout_s
        while self.frames_drawn <= after:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.005)
        return True

    def stop(self) -> None:
        """Unsubscribe, stop the updater, release the leases the panel took, stop viser."""
        self._unsubscribe()
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=5.0)
        self.replay.close()
        self.panel.release_leases()
        self.server.stop()
