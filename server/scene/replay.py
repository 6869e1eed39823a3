"""Replay of a recorded trial into the 3D scene: the commanded ghost and the measured body, as recorded
(and a physics twin's trial at its world pose, over its arena).

The parts: :mod:`server.scene.replay_player` (the recording as arrays, the play position),
:mod:`server.scene.replay_panel` (the driver that draws it into a :class:`~server.scene.view.RobotView`
from its own thread, and the widgets). The console's scene (:mod:`server.scene.server`) has them in its
Replay tab; :func:`serve_replay` is ``milr replay TRIAL.mcap``: a viser server of its own, with no
robot and no API. A replay only moves scene nodes: it never touches a controller or the bus.
"""

from __future__ import annotations

import contextlib
import io
import signal
import sys
import threading
import time
from pathlib import Path

import viser

from server.scene.replay_panel import ReplayControls, ReplayDriver
from server.scene.replay_player import (
    DRAW_RATE_HZ,
    MAX_SPEED,
    Clock,
    Recording,
    ReplayError,
    ReplayFrame,
    ReplayPlayer,
    load_recording,
)
from server.scene.view import RobotView, lay_out
from server.scene.wire import bounded_viser, is_loopback_host

__all__ = [
    "DEFAULT_PORT", "DRAW_RATE_HZ", "MAX_SPEED", "Recording", "ReplayControls", "ReplayDriver", "ReplayError",
    "ReplayFrame", "ReplayPlayer", "ReplayScene", "load_recording", "serve_replay",
]

DEFAULT_PORT = 8090
"""``milr replay``'s viser port when none is given (the next free one if it is taken)."""


class ReplayScene:
    """``milr replay``'s own viser server: the robot view and the replay controls, no robot."""

    def __init__(self, recording: Recording, *, host: str, port: int, clock: Clock = time.monotonic) -> None:
        # viser's banner goes: we print the URL ourselves. Its port is bounded like the console's (frames,
        # Origin, Host): any page the user visits could otherwise read the recording through it.
        with contextlib.redirect_stdout(io.StringIO()), bounded_viser(loopback=is_loopback_host(host)):
            self.server = viser.ViserServer(host=host, port=port, label="Morphing MILR replay", verbose=False)
        self.host, self.port = host, int(self.server.get_port())
        lay_out(self.server, recording.geometry)
        self.view = RobotView(self.server, recording.geometry)
        self.driver = ReplayDriver(self.view)
        banner = self.server.gui.add_html("")
        with self.server.gui.add_folder("Replay"):
            self.controls = ReplayControls(self.server.gui, self.driver, banner=banner, clock=clock)
        self.controls.open(recording, title=recording.path.name)

    @property
    def url(self) -> str:
        shown = "127.0.0.1" if self.host in ("0.0.0.0", "::", "") else self.host
        return f"http://[{shown}]:{self.port}/" if ":" in shown else f"http://{shown}:{self.port}/"

    def stop(self) -> None:
        self.driver.close()
        self.server.stop()


def serve_replay(path: Path, *, host: str = "127.0.0.1", port: int = DEFAULT_PORT) -> int:
    """``milr replay TRIAL.mcap``: serve the replay until Ctrl-C or SIGTERM (exit 0); 2 on a bad file."""
    try:
        recording = load_recording(Path(path))
    except ReplayError as exc:
        print(f"milr replay: {exc}", file=sys.stderr)
        return 2
    try:
        scene = ReplayScene(recording, host=host, port=port)
    except OSError as exc:
        print(f"milr replay: cannot serve on {host}:{port}: {exc}", file=sys.stderr)
        return 2
    done = threading.Event()
    # Both signals explicitly, as milr serve does: a SIGINT disposition inherited as "ignored" (a script's
    # background job, a parent that ignores Ctrl-C) must not leave a replay that Ctrl-C cannot stop.
    previous = {sig: signal.signal(sig, lambda *_: done.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    print(f"milr replay: {path}: {recording.duration_s:.1f} s, {len(recording)} frames "
          f"({recording.states_read} states)", flush=True)
    print(f"milr replay: open {scene.url}  (Ctrl-C to quit)", flush=True)
    try:
        while not done.wait(0.2):
            pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        scene.stop()
    print("milr replay: stopped", flush=True)
    return 0
