"""Runs the 3D scene in its own process (``server.scene.process``), watches it, starts it again.

The backend's side of the split: the gait loop's process keeps the loop, the core, the bus and a thin
HTTP edge; viser and everything it costs live in the child. :class:`SceneSupervisor` is the
:class:`server.api.scene_link.SceneLink` the API sees: where the child's viser listens (for the
``/viser`` proxy), whether it runs (``GET /api/scene``, which the page shows), and the secret its
commands carry.

- **Start**: once the console listens (the child connects to its API), with a fresh proxy secret each
  time; the child answers with its viser port.
- **Watch**: a ``ping`` on the child's stdin every :data:`PING_S`; a child that does not answer within
  :data:`STALL_S` is reported ``not_responding`` (it may be frozen, or starved), and after
  :data:`KILL_AFTER_S` it is killed and started again. The robot never waits for any of this.
- **Start again** after an exit, after a pause that grows (1, 2, 4 ... 30 s); after
  :data:`MAX_QUICK_FAILURES` exits within a minute it is left ``failed`` and the page says why.
- **Stop**: stdin closed (the child stops by itself), then SIGTERM, then SIGKILL. The child also stops
  when the console dies: its stdin ends.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import secrets
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, TYPE_CHECKING

from hardware.os_thread import name_os_thread
from server.api.scene_link import SceneState, SceneStatus

if TYPE_CHECKING:  # the scene (viser) is imported only where it runs: not in the console's process
    from server.scene import SceneServer
    from server.scene.backend import BackendClient

log = logging.getLogger("milr.scene")

READY_TIMEOUT_S = 90.0
"""How long a starting scene process may take to say it listens, s (imports, viser, the meshes)."""
PING_S = 1.0
"""How often the child is asked whether it is alive, s."""
STALL_S = 3.0
"""A child silent this long after a ping is reported not responding, s."""
KILL_AFTER_S = 15.0
"""A child silent this long is killed and started again, s."""
MAX_QUICK_FAILURES = 5
"""Exits within :data:`QUICK_WINDOW_S` after which it is not started again."""
QUICK_WINDOW_S = 60.0
BACKOFF_S = (1.0, 2.0, 4.0, 8.0, 15.0, 30.0)
"""Pauses before each successive restart, s."""


def internal_url(host: str, port: int) -> str:
    """How a process on this machine reaches a console bound to ``host``:``port``."""
    if host in ("", "0.0.0.0"):
        host = "127.0.0.1"
    elif host == "::":
        host = "::1"
    return f"http://[{host}]:{port}" if ":" in host else f"http://{host}:{port}"


def _exit_text(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with status {code}"


class SceneSupervisor:
    """The scene's child process and its state; thread-safe."""

    def __init__(self, *, data_dir: Path | None, max_rate_hz: float, token: str | None,
                 public_url: str | None, shadows: bool = True) -> None:
        self.secret = secrets.token_urlsafe(32)
        """What the child sends in ``X-Milr-Scene`` (``server.api.scene_link``); never logged."""
        self._data_dir = data_dir
        self._max_rate_hz = max_rate_hz
        self._shadows = shadows
        self._token = token
        self._public_url = public_url
        # Guards the fields the API reads (the endpoint and the status) against the watcher thread.
        self._lock = threading.Lock()
        self._state: SceneState = "starting"
        self._detail = "not started yet"
        self._endpoint: tuple[int, str] | None = None
        self._proc: subprocess.Popen[str] | None = None
        self.restarts = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._console_url: str | None = None

    # ----------------------------------------------------------------- SceneLink

    def endpoint(self) -> tuple[int, str] | None:
        with self._lock:
            return self._endpoint if self._state in ("running", "not_responding") else None

    def status(self) -> SceneStatus:
        with self._lock:
            proc = self._proc
            pid = proc.pid if proc is not None and proc.poll() is None else None
            return SceneStatus(state=self._state, detail=self._detail, pid=pid, restarts=self.restarts)

    @property
    def pid(self) -> int | None:
        """The child's process id while one runs (for tests and tools)."""
        return self.status().pid

    # ----------------------------------------------------------------- lifecycle

    def start(self, console_url: str) -> None:
        """Start the child against the console's API at ``console_url`` and keep it running."""
        if self._thread is not None:
            raise RuntimeError("the scene supervisor is already started")
        self._console_url = console_url
        self._thread = threading.Thread(target=self._run, name="scene-supervisor", daemon=True)
        self._thread.start()

    def wait_running(self, timeout_s: float = READY_TIMEOUT_S) -> bool:
        """Block until the child says it listens (tests, benchmarks); False on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.endpoint() is not None:
                return True
            if self.status().state == "failed":
                return False
            time.sleep(0.05)
        return False

    def stop(self) -> None:
        """Stop the child and the watcher (stdin closed, then SIGTERM, then SIGKILL)."""
        self._stop.set()
        thread = self._thread
        if thread is not None:
            thread.join(timeout=15.0)
        self._terminate()
        self._set("off", "the console stopped")

    # ----------------------------------------------------------------- the watcher

    def _set(self, state: SceneState, detail: str, *, endpoint: tuple[int, str] | None = None) -> None:
        with self._lock:
            self._state, self._detail, self._endpoint = state, detail, endpoint

    def _run(self) -> None:
        name_os_thread("milr-scene-sup")
        quick: list[float] = []
        attempt = 0
        while not self._stop.is_set():
            started = time.monotonic()
            why = self._run_child()
            if self._stop.is_set():
                break
            quick = [t for t in quick if started - t < QUICK_WINDOW_S] + [started]
            if len(quick) >= MAX_QUICK_FAILURES:
                msg = (f"the 3D scene process stopped {len(quick)} times within {QUICK_WINDOW_S:g} s "
                       f"(last: {why}); not started again. The robot is not affected; restart milr serve "
                       "to get the 3D view back.")
                log.error("%s", msg)
                self._set("failed", msg)
                return
            pause = BACKOFF_S[min(attempt, len(BACKOFF_S) - 1)]
            attempt = attempt + 1 if time.monotonic() - started < QUICK_WINDOW_S else 0
            msg = f"the 3D scene process {why}; starting it again in {pause:g} s. The robot is not affected."
            log.error("%s", msg)
            self._set("restarting", msg)
            if self._stop.wait(pause):
                break
            self.restarts += 1

    def _spawn(self) -> tuple[subprocess.Popen[str], str]:
        proxy_secret = secrets.token_urlsafe(32)
        options = {
            "console_url": self._console_url, "proxy_secret": proxy_secret, "scene_secret": self.secret,
            "token": self._token, "public_url": self._public_url,
            "data_dir": None if self._data_dir is None else str(self._data_dir),
            "max_rate_hz": self._max_rate_hz, "shadows": self._shadows,
        }
        # Its own session: a Ctrl-C in the terminal is the console's to handle, not the scene's.
        proc = subprocess.Popen(
            [sys.executable, "-m", "server.scene.process"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            text=True, bufsize=1, start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        assert proc.stdin is not None
        proc.stdin.write(json.dumps(options) + "\n")
        proc.stdin.flush()
        return proc, proxy_secret

    def _run_child(self) -> str:
        """Run one child until it exits or is killed; returns what happened, in words."""
        self._set("starting", "the 3D scene process is starting")
        try:
            proc, proxy_secret = self._spawn()
        except OSError as exc:
            return f"could not be started ({exc})"
        with self._lock:
            self._proc = proc
        lines: queue.Queue[str | None] = queue.Queue()
        assert proc.stdout is not None
        reader = threading.Thread(target=_read_lines, args=(proc.stdout, lines), name="scene-stdout",
                                  daemon=True)
        reader.start()
        ready = _wait_ready(lines, proc, timeout_s=READY_TIMEOUT_S, stop=self._stop)
        if isinstance(ready, str):
            self._terminate()
            return ready
        self._set("running", "", endpoint=(ready, proxy_secret))
        log.info("3D scene: process %d, viser on 127.0.0.1:%d, reached through /viser", proc.pid, ready)
        return self._watch(proc, lines, endpoint=(ready, proxy_secret))

    def _watch(self, proc: subprocess.Popen[str], lines: queue.Queue[str | None], *,
               endpoint: tuple[int, str]) -> str:
        last_heard = time.monotonic()
        while not self._stop.is_set():
            code = proc.poll()
            if code is not None:
                return _exit_text(code)
            try:
                assert proc.stdin is not None
                proc.stdin.write("ping\n")
                proc.stdin.flush()
            except (BrokenPipeError, OSError):
                pass  # it is exiting: poll() says how on the next turn
            deadline = time.monotonic() + PING_S
            while (left := deadline - time.monotonic()) > 0:
                try:
                    line = lines.get(timeout=left)
                except queue.Empty:
                    break
                if line is None:
                    break
                if '"pong"' in line:
                    last_heard = time.monotonic()
            silent = time.monotonic() - last_heard
            if silent > KILL_AFTER_S:
                self._terminate(kill_now=True)
                return f"did not answer for {silent:.0f} s and was killed"
            if silent > STALL_S:
                self._set("not_responding", f"the 3D scene process has not answered for {silent:.0f} s "
                          "(frozen or starved); the robot is not affected", endpoint=endpoint)
            elif self.status().state != "running":
                self._set("running", "", endpoint=endpoint)
        return "stopped"

    def _terminate(self, *, kill_now: bool = False) -> None:
        with self._lock:
            proc = self._proc
            self._proc = None
        if proc is None or proc.poll() is not None:
            return
        if not kill_now:
            try:
                assert proc.stdin is not None
                proc.stdin.close()  # the child stops by itself at the end of its stdin
            except OSError:
                pass
            try:
                proc.wait(timeout=5.0)
                return
            except subprocess.TimeoutExpired:
                proc.terminate()
            try:
                proc.wait(timeout=3.0)
                return
            except subprocess.TimeoutExpired:
                pass
        proc.kill()
        proc.wait(timeout=5.0)


def _read_lines(stream: IO[str], lines: queue.Queue[str | None]) -> None:
    for line in stream:
        lines.put(line)
    lines.put(None)


def _wait_ready(lines: queue.Queue[str | None], proc: subprocess.Popen[str], *, timeout_s: float,
                stop: threading.Event) -> int | str:
    """The child's viser port once it says it listens, or what went wrong, in words."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not stop.is_set():
        try:
            line = lines.get(timeout=0.2)
        except queue.Empty:
            continue
        if line is None:
            code = proc.wait(timeout=5.0)
            return f"{_exit_text(code)} before it was ready"
        try:
            message = json.loads(line)
        except ValueError:
            log.info("3D scene: %s", line.rstrip()[:200])  # a stray print of a library
            continue
        if not isinstance(message, dict) or "ready" not in message:
            continue
        if message.get("ready") is True and isinstance(message.get("viser_port"), int):
            return int(message["viser_port"])
        return f"could not start: {message.get('error', 'no reason given')}"
    return "stopped" if stop.is_set() else f"did not say it was ready within {timeout_s:g} s"


class SceneInThread:
    """The scene the child process runs, run in this process instead: for tests that look inside it
    (its panel, its drawn frames). It is the same client of the API; only where it runs differs."""

    def __init__(self, *, data_dir: Path | None, max_rate_hz: float, token: str | None,
                 public_url: str | None, shadows: bool = True) -> None:
        self.secret = secrets.token_urlsafe(32)
        self._data_dir, self._max_rate_hz, self._public_url = data_dir, max_rate_hz, public_url
        self._shadows = shadows
        self._token = token
        self.server: SceneServer | None = None
        """The scene once started."""
        self._client: BackendClient | None = None

    def start(self, console_url: str) -> None:
        from server.scene import SceneServer
        from server.scene.backend import BackendClient

        client = BackendClient(console_url, token=self._token, scene_secret=self.secret)
        client.connect(timeout_s=30.0)
        self._client = client
        self.server = SceneServer(client, data_dir=self._data_dir, max_rate_hz=self._max_rate_hz,
                                  console_url=self._public_url, shadows=self._shadows)

    def endpoint(self) -> tuple[int, str] | None:
        server = self.server
        return None if server is None else (server.port, server.proxy_secret)

    def status(self) -> SceneStatus:
        if self.server is None:
            return SceneStatus(state="starting", detail="not started yet")
        return SceneStatus(state="running", detail="", pid=os.getpid())

    def stop(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None
        if self._client is not None:
            self._client.close()
            self._client = None
