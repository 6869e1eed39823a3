"""A real ``milr serve`` subprocess on the emulator, and headless Debian Chromium driven by Playwright."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from tests.conftest import TEST_BUS_TOML
from tests.serve_process import ServeProcess, free_port, start_milr_serve

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    # WebGL without a GPU: SwiftShader through ANGLE.
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    # The page itself is composited in software: through SwiftShader's GL every repaint of the console
    # (20 states a second) cost the GPU process three quarters of a core, idle robot and no 3D view.
    "--disable-gpu-compositing",
    "--no-sandbox",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
    # The heartbeat timer must not be throttled while the page is in the background.
    "--disable-background-timer-throttling",
    "--disable-renderer-backgrounding",
]
# A browser rendering WebGL in software shares this 2-core box with the emulator: the emulated bus gets
# the suite's widened reply deadline and 2 s Bus Watchdog, so CPU starvation is not read as a fault.
TEST_CONFIG = TEST_BUS_TOML


def write_test_config(directory: Path) -> Path:
    path = directory / "robot.toml"
    path.write_text(TEST_CONFIG)
    return path


class ConsoleAccess:
    """HTTP access to a console on 127.0.0.1:``port`` (shared by ``Served`` and the in-process ``Stack``)."""

    port: int
    token: str | None

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def http(self, *, with_token: bool = True) -> httpx.Client:
        headers = {"X-Token": self.token} if (with_token and self.token) else {}
        return httpx.Client(base_url=self.base_url, headers=headers, timeout=10.0)

    def state(self) -> dict[str, Any]:
        with self.http() as c:
            r = c.get("/api/state")
            r.raise_for_status()
            return r.json()


@dataclass
class Served(ConsoleAccess):
    """A running ``milr serve``: its URL, token and output."""

    proc: subprocess.Popen[str]
    port: int
    token: str | None
    process: ServeProcess
    """The subprocess handle (tests/serve_process.py) that owns the output reader."""
    output: list[str] = field(default_factory=list)
    """The server's output lines (newline stripped), shared with ``process``."""

    @property
    def page_url(self) -> str:
        return self.base_url + "/" + (f"?token={self.token}" if self.token else "")

    def log_tail(self, n: int = 40) -> str:
        return "\n".join(self.output[-n:])


LOOP_RATE_HZ = 50
"""The gait loop rate of the consoles these tests serve (``--rate``; a lab runs 100 Hz). What they check
(the page, the 3D view, the scene's process) does not depend on it, and an idle console's loop and its
emulator cost per tick: 47 % of a core at 100 Hz, 26 % at 50 (headless; 61 and 38 % with the scene),
which the browser's software renderer and the parallel suite need more. A test can pass its own."""

SHADOWS_FLAG = "--no-scene-shadows"
"""What these consoles are served with unless a test says otherwise: Chromium here draws the 3D view in
software (SwiftShader), where the sun's three shadow maps are half of what an idle view costs (1.2 cores
with them, 0.6 without). Nothing these tests check is in a shadow; the docs' screenshots keep them."""


def start_serve(
    *, port: int, config: Path, host: str = "127.0.0.1", extra: list[str] | None = None
) -> Served:
    """Start ``milr serve`` (``python -m server.cli``) at :data:`LOOP_RATE_HZ` and with
    :data:`SHADOWS_FLAG` unless ``extra`` says otherwise, and wait until /api/health answers."""
    args = list(extra or [])
    if "--rate" not in args:
        args = ["--rate", str(LOOP_RATE_HZ), *args]
    if not {"--scene-shadows", "--no-scene-shadows"} & set(args):
        args = [SHADOWS_FLAG, *args]
    process = start_milr_serve(["--host", host, "--port", str(port), *args], config=config)
    served = Served(proc=process.proc, port=port, token=None, process=process, output=process.output)
    deadline = time.monotonic() + 90.0  # a start on a loaded machine can take 30 s
    while True:
        if process.proc.poll() is not None:
            process.stop()
            raise RuntimeError(f"milr serve exited with {process.proc.returncode}:\n{served.log_tail()}")
        if process.printed_url() is not None:
            served.token = process.printed_token()
            with contextlib.suppress(httpx.TransportError):
                headers = {"X-Token": served.token} if served.token else {}
                health = httpx.get(f"{served.base_url}/api/health", headers=headers, timeout=2.0)
                if health.status_code == 200:
                    return served
        if time.monotonic() > deadline:
            stop_serve(served)
            raise RuntimeError(f"milr serve did not become healthy in 90 s:\n{served.log_tail()}")
        time.sleep(0.1)


def stop_serve(served: Served) -> None:
    """SIGINT (a clean shutdown: controlled stop, torque off), then kill if it hangs."""
    served.process.stop(sig=signal.SIGINT, timeout_s=15.0)


@contextlib.contextmanager
def serving(*, config: Path, host: str = "127.0.0.1", extra: list[str] | None = None) -> Iterator[Served]:
    served = start_serve(port=free_port(), config=config, host=host, extra=extra)
    try:
        yield served
    finally:
        stop_serve(served)
