"""`milr serve --headless` as a real subprocess: URL printed (with a token off loopback), the API
answers, and Ctrl-C (SIGINT) shuts down cleanly with exit code 0."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest

from tests.conftest import TEST_BUS_TOML, wait_until
from tests.serve_process import ROOT, ServeProcess, free_port
from tests.serve_process import milr_serve as _milr_serve

pytestmark = pytest.mark.integration


@contextmanager
def milr_serve(*args: str, tmp_path: Path) -> Iterator[ServeProcess]:
    cfg = tmp_path / "robot.toml"
    cfg.write_text(TEST_BUS_TOML)
    # The tests signal the server themselves; whatever is still running at the end is killed.
    with _milr_serve(["--headless", *args], config=cfg, kill=True) as served:
        yield served


def _url(served: ServeProcess) -> str:
    return wait_until(served.printed_url, timeout_s=30,
                    what=lambda: f"the URL line; output so far: {served.output}")


def test_serve_on_all_interfaces_requires_the_printed_token_and_stops_on_ctrl_c(tmp_path: Path) -> None:
    port = free_port()
    args = ("--host", "0.0.0.0", "--port", str(port), "--deadman-s", "0")
    with milr_serve(*args, tmp_path=tmp_path) as served:
        p, lines = served.proc, served.output
        url = _url(served)
        m = re.fullmatch(rf"http://127\.0\.0\.1:{port}/\?token=([\w-]+)", url)
        assert m, url
        token = m.group(1)
        base = f"http://127.0.0.1:{port}"
        wait_until(lambda: _get(f"{base}/api/health", token) == 200, timeout_s=20,
                   what="the server to answer")
        assert _get(f"{base}/api/health", None) == 401
        s = httpx.get(f"{base}/api/state", params={"token": token}).json()
        assert s["backend"] == "emulator" and s["loop"]["nominal_rate_hz"] == 100.0 and s["deadman_s"] == 0.0
        # Start a gait so the shutdown has something to stop.
        lease = httpx.post(f"{base}/api/lease", json={"name": "ci"}, params={"token": token}).json()["lease"]
        assert httpx.post(f"{base}/api/run", headers={"X-Lease": lease, "X-Token": token}).status_code == 202
        wait_until(lambda: httpx.get(f"{base}/api/state", params={"token": token}).json()["mode"]
                   == "running")
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=20) == 0, "\n".join(lines)
        done = "shut down: controlled stop, cable torque off, port closed"
        wait_until(lambda: any(done in ln for ln in lines), timeout_s=5, what="the shutdown line")


def test_serve_on_loopback_prints_a_plain_url_and_stops_on_sigterm(tmp_path: Path) -> None:
    port = free_port()
    with milr_serve("--port", str(port), "--rate", "50", tmp_path=tmp_path) as served:
        p, lines = served.proc, served.output
        url = _url(served)
        assert url == f"http://127.0.0.1:{port}/"
        wait_until(lambda: _get(f"{url}api/health", None) == 200, timeout_s=20, what="the server to answer")
        s = httpx.get(f"{url}api/state").json()
        assert s["loop"]["nominal_rate_hz"] == 50.0 and s["deadman_s"] == 0.5
        p.send_signal(signal.SIGTERM)  # docker stop
        assert p.wait(timeout=20) == 0, "\n".join(lines)
        done = "shut down: controlled stop, cable torque off, port closed"
        wait_until(lambda: any(done in ln for ln in lines), timeout_s=5, what="the shutdown line")


def test_serve_refuses_bad_setup_with_a_clear_message(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "server.cli", "serve", "--headless", "--backend", "dynamixel"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    assert "device" in proc.stderr and "Traceback" not in proc.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller]\nrat_hz = 50\n")
    proc = subprocess.run(
        [sys.executable, "-m", "server.cli", "serve", "--headless", "--config", str(bad)],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2 and "rat_hz" in proc.stderr, proc.stderr


def _get(url: str, token: str | None) -> int:
    try:
        return httpx.get(url, params={"token": token} if token else None, timeout=2).status_code
    except httpx.TransportError:
        return 0


def test_serve_on_a_busy_port_exits_2_before_the_robot_is_connected(tmp_path: Path) -> None:
    import socket

    holder = socket.socket()
    holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    holder.bind(("127.0.0.1", 0))
    holder.listen()
    port = holder.getsockname()[1]
    cfg = tmp_path / "robot.toml"
    cfg.write_text(TEST_BUS_TOML)
    try:
        proc = subprocess.run([sys.executable, "-m", "server.cli", "serve", "--headless", "--port", str(port),
                               "--config", str(cfg)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    finally:
        holder.close()
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert f"milr serve: [Errno 98] the console cannot listen on 127.0.0.1:{port}" in proc.stderr
    assert "the port is in use; nothing was started" in proc.stderr
    assert "MILR emulator" not in proc.stdout + proc.stderr and "gait thread" not in proc.stdout + proc.stderr
