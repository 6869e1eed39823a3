"""The 3D scene's own process: ``python -m server.scene.process``, started by ``milr serve``.

Why a process: viser decodes every frame its port receives, serialises the scene once per viewer and
draws 30 frames a second, all in Python. In the gait loop's process that work took the loop's
interpreter lock: a flood of viser's port stalled the loop for seconds. Here it costs this process only.

This process is a client of the console like the page (:class:`server.scene.backend.BackendClient`):
the state stream and the REST API, the same validation, under the viewer's console session. It talks
to the process that started it (``server.scene_supervisor``) over its standard streams:

- **stdin**, first line: the start-up JSON (:class:`SceneOptions` fields; the token and the secrets
  travel here, never in argv or the environment, which other users' ``ps`` can read);
- **stdout**: one JSON line once viser listens (``{"ready": true, "viser_port": N, "pid": P}``), or
  ``{"ready": false, "error": "..."}`` and exit status 2;
- then every ``ping`` line on stdin is answered ``pong``, so the supervisor can tell a frozen scene
  from a busy one; **end of stdin** (the console stopped, or died) stops this process.

It ignores SIGINT (a Ctrl-C in the terminal reaches the whole process group: the console itself
decides when the scene stops) and stops cleanly on SIGTERM.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
import threading
from dataclasses import dataclass, fields
from pathlib import Path
from typing import IO, Any

from hardware.os_thread import freeze_startup_heap, lower_priority
from server.scene.backend import BackendClient, BackendUnavailableError

log = logging.getLogger("milr.scene")

READY_TIMEOUT_S = 60.0
"""How long the scene waits for the console's API to answer at start, s."""


@dataclass(frozen=True)
class SceneOptions:
    """What the supervisor tells the scene process at start (the first line of its stdin)."""

    console_url: str
    """The console's API, as this process reaches it (``http://127.0.0.1:8000``)."""
    proxy_secret: str
    """What the ``/viser`` proxy will present to this viser (``server.scene.access``)."""
    scene_secret: str
    """What this process presents to the API, so its commands keep their viser source."""
    token: str | None = None
    """The console's access token on a non-loopback bind, else None."""
    public_url: str | None = None
    """Where users open the console (shown to view-only viewers)."""
    data_dir: str | None = None
    """The trials directory, for the Replay tab."""
    max_rate_hz: float = 30.0
    """Frames drawn per second at most (``--scene-fps``)."""
    shadows: bool = True
    """Whether the view's sun casts shadows (``--scene-shadows``)."""

    @classmethod
    def from_json(cls, line: str) -> SceneOptions:
        data = json.loads(line)
        if not isinstance(data, dict):
            raise ValueError("the start-up line must be a JSON object")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown start-up options: {', '.join(unknown)}")
        return cls(**data)


def _say(out: IO[str], message: dict[str, Any]) -> None:
    out.write(json.dumps(message) + "\n")
    out.flush()


def run(stdin: IO[str], stdout: IO[str]) -> int:
    """The process body: connect, serve viser, answer pings until stdin ends or SIGTERM."""
    from server.scene.server import SceneServer

    try:
        options = SceneOptions.from_json(stdin.readline())
    except (ValueError, TypeError) as exc:
        _say(stdout, {"ready": False, "error": f"bad start-up line: {exc}"})
        return 2
    client = BackendClient(options.console_url, token=options.token, scene_secret=options.scene_secret)
    try:
        client.connect(timeout_s=READY_TIMEOUT_S)
        scene = SceneServer(client, proxy_secret=options.proxy_secret, console_url=options.public_url,
                            data_dir=None if options.data_dir is None else Path(options.data_dir),
                            max_rate_hz=options.max_rate_hz, shadows=options.shadows)
    except (BackendUnavailableError, OSError, RuntimeError, ValueError) as exc:
        client.close()
        _say(stdout, {"ready": False, "error": str(exc)})
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    freeze_startup_heap()
    _say(stdout, {"ready": True, "viser_port": scene.port, "pid": os.getpid()})

    def answer_pings() -> None:
        for line in stdin:  # ends at EOF: the console closed its end, or died
            if line.strip() == "ping":
                _say(stdout, {"pong": True, "states": scene.states_received, "frames": scene.frames_drawn})
        stop.set()

    threading.Thread(target=answer_pings, name="scene-pings", daemon=True).start()
    try:
        while not stop.wait(0.5):
            pass
    finally:
        scene.stop()
        client.close()
    return 0


SCENE_NICE = 0
"""The niceness the scene's process runs at (or lower priority): the normal one, not the console's
raised one it would inherit. Not lower: it heartbeats the lease of an operator using the 3D panel, and
a beat later than the deadman would stop the robot under them."""


def main() -> int:
    lower_priority(SCENE_NICE)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    # httpx logs every request at INFO: the backend's access log already has them.
    logging.getLogger("httpx").setLevel(logging.WARNING)
    return run(sys.stdin, sys.stdout)


if __name__ == "__main__":
    sys.exit(main())
