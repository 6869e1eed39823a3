"""``milr serve`` as a subprocess: SIGINT and SIGTERM, idle and running, give a controlled stop, cable
torque off read back from the emulated motors, the port closed and exit 0; a second signal forces the
exit at once (status 128 + signal); the shutdown line never claims a torque-off it did not read back.
And the whole output of a run never shows the token (outside the one URL line) nor a lease id."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
import websockets.sync.client as ws_client

from server.app import build, shutdown_line
from server.settings import load_settings
from tests.conftest import FAST, TEST_BUS_TOML, wait_until
from tests.serve_process import ServeProcess, free_port, milr_serve

pytestmark = pytest.mark.integration

CONFIRMED = re.compile(r"shut down: controlled stop, cable torque off, port closed "
                       r"\(torque off read back from (\d+) motors\)")


@contextmanager
def serving(tmp_path: Path, *args: str, toml: str = TEST_BUS_TOML,
            new_session: bool = False) -> Iterator[tuple[ServeProcess, str]]:
    cfg = tmp_path / "robot.toml"
    cfg.write_text(toml)
    port = free_port()
    flags = ["--headless", "--port", str(port), "--deadman-s", "0", *args]
    with milr_serve(flags, config=cfg, kill=True, new_session=new_session) as s:
        base = f"http://127.0.0.1:{port}"
        wait_until(lambda: _health(base, s.printed_token()), timeout_s=30,
                   what=lambda: f"the server to answer; output: {s.output}")
        yield s, base


def _health(base: str, token: str | None) -> bool:
    try:
        return httpx.get(f"{base}/api/health", headers={"X-Token": token or ""}, timeout=2).status_code == 200
    except httpx.TransportError:
        return False


def _run(base: str, headers: dict[str, str] | None = None) -> str:
    h = dict(headers or {})
    lease = httpx.post(f"{base}/api/lease", json={"name": "ci"}, headers=h).json()["lease"]
    assert httpx.post(f"{base}/api/run", headers={**h, "X-Lease": lease}).status_code == 202
    wait_until(lambda: httpx.get(f"{base}/api/state", headers=h).json()["mode"] == "running",
               what="running")
    return str(lease)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("mode", ["idle", "running"])
def test_a_signal_gives_a_controlled_stop_with_torque_off_read_back(tmp_path: Path, sig: int,
                                                                    mode: str) -> None:
    with serving(tmp_path) as (served, base):
        if mode == "running":
            _run(base)
        served.proc.send_signal(sig)
        assert served.proc.wait(timeout=30) == 0, "\n".join(served.output)
        served.reader.join(timeout=5)  # type: ignore[union-attr]
        text = "\n".join(served.output)
        m = CONFIRMED.search(text)
        assert m and int(m.group(1)) == 15, text
        assert "Traceback" not in text


def test_ctrl_c_in_a_terminal_reaches_the_server_but_not_its_emulator(tmp_path: Path) -> None:
    """A terminal's Ctrl-C sends SIGINT to the whole foreground process group. The emulator child of the
    default backend must not die with it, or the shutdown could not turn the cable torque off."""
    with serving(tmp_path, new_session=True) as (served, base):
        _run(base)
        os.killpg(served.proc.pid, signal.SIGINT)  # the group the server leads, as a shell's job
        assert served.proc.wait(timeout=30) == 0, "\n".join(served.output)
        served.reader.join(timeout=5)  # type: ignore[union-attr]
        text = "\n".join(served.output)
        m = CONFIRMED.search(text)
        assert m and int(m.group(1)) == 15, text


def test_a_second_signal_during_the_shutdown_forces_the_exit(tmp_path: Path) -> None:
    # A 5 s stop ramp keeps the shutdown busy long enough for the second signal to land inside it.
    with serving(tmp_path, toml=TEST_BUS_TOML + "\n[controller]\nramp_s = 5.0\n") as (served, base):
        _run(base)
        served.proc.send_signal(signal.SIGINT)
        wait_until(lambda: any("shutting down (a second signal" in ln for ln in served.output),
                   what="the first signal to be taken")
        served.proc.send_signal(signal.SIGINT)
        assert served.proc.wait(timeout=30) == 128 + signal.SIGINT
        served.reader.join(timeout=5)  # type: ignore[union-attr]
        text = "\n".join(served.output)
        # The gait thread was still ramping down: it cut cable torque before the exit, and says only that.
        assert "forced exit, shutdown skipped; e-stop written to the bus (cable torque off), not read back" \
            in text, text
        assert not CONFIRMED.search(text)


def test_the_signal_handler_takes_no_lock_and_cuts_torque_before_a_forced_exit(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """A handler runs between two bytecodes of the main thread, which may hold any lock just then.
    First the thread that takes both signals holds the controller's observer lock, which an e-stop
    submit takes (a handler that submitted one hung there) and which the gait thread needs to publish:
    the handler still returns, and says what it could not confirm. Then, with no lock held, the second
    signal has the gait thread cut cable torque before the exit."""
    import threading

    from server.app import _Signals
    from server.core import Reset, Run

    cfg = tmp_path / "robot.toml"
    cfg.write_text(TEST_BUS_TOML)
    settings = load_settings(config_path=cfg, overrides={"pacing": False, "deadman_s": 0.0, **FAST})
    console = build(settings, scene=False)
    console.start()
    c = console.controller

    def two_signals(*, holding: bool) -> list[int]:
        exits: list[int] = []
        signals = _Signals(console, exit_now=exits.append)

        def interrupted_main_thread() -> None:
            with c._subs_lock if holding else contextlib.nullcontext():
                signals(signal.SIGINT, None)
                signals(signal.SIGINT, None)

        t = threading.Thread(target=interrupted_main_thread, daemon=True)
        t.start()
        t.join(timeout=10)
        assert not t.is_alive(), "the signal handler hung on a lock the interrupted thread holds"
        return exits

    try:
        grant = c.acquire_lease("ci")
        c.submit(Run(), source="test", lease_id=grant.lease_id)
        wait_until(lambda: c.snapshot().motion == "running", what="running")
        assert console.store is not None and console.store.stopping is None
        assert two_signals(holding=True) == [128 + signal.SIGINT]
        # The first signal ended the report and CSV children too: a stop waiting for its report is answered.
        assert console.store.stopping == "the server is shutting down (SIGINT)"
        held = capfd.readouterr().err
        assert "milr: SIGINT: shutting down (a second signal forces the exit)" in held
        cut = c.loop.estop_latched and c.loop.estop_confirmed
        said = "e-stop written to the bus" if cut else "cable torque off NOT confirmed"
        assert f"milr: SIGINT again: forced exit, shutdown skipped; {said}" in held, held

        if c.loop.estop_latched:
            c.submit(Reset(), source="test", lease_id=grant.lease_id)
            wait_until(lambda: not c.loop.estop_latched, what="the e-stop reset")
        assert two_signals(holding=False) == [128 + signal.SIGINT]
        # The torque-off Sync Write went out (the emulator is a child process here; the loop tests read
        # an e-stop's torque off back from the motors).
        assert c.loop.estop_latched and c.loop.estop_confirmed
    finally:
        console.stop()
    err = capfd.readouterr().err
    assert "milr: SIGINT again: forced exit, shutdown skipped; e-stop written to the bus (cable torque off)" \
        in err, err


def test_the_shutdown_line_does_not_claim_torque_off_over_a_lost_port(tmp_path: Path) -> None:
    cfg = tmp_path / "robot.toml"
    cfg.write_text(TEST_BUS_TOML)
    settings = load_settings(config_path=cfg, overrides={"pacing": False, "deadman_s": 0.0, **FAST})
    console = build(settings, scene=False)
    console.start()
    try:
        console.controller.robot.emulator.pull_port()
        wait_until(lambda: console.controller.snapshot().safety == "fault", what="the lost port to show")
    finally:
        console.stop()
    line = shutdown_line(console)
    assert "NOT confirmed" in line and "cable torque off, port closed" not in line, line


def test_the_log_of_a_whole_run_never_shows_the_token_or_a_lease_id(tmp_path: Path) -> None:
    with serving(tmp_path, "--host", "0.0.0.0") as (served, base):
        token = served.printed_token()
        assert token
        auth = {"X-Token": token}
        assert httpx.get(f"{base}/api/state", params={"token": token}).status_code == 200
        assert httpx.get(f"{base}/", params={"token": token}).status_code == 303
        lease = _run(base, auth)
        ws_url = base.replace("http://", "ws://") + "/ws"
        with ws_client.connect(f"{ws_url}?token={token}", open_timeout=5) as ws:
            ws.send(json.dumps({"type": "heartbeat", "lease": lease}))
            ws.recv(timeout=5)
        cookie = {"Cookie": f"milr_token={token}"}
        with ws_client.connect(ws_url, additional_headers=cookie, open_timeout=5) as ws:
            ws.send(json.dumps({"type": "heartbeat", "lease": lease}))
            ws.recv(timeout=5)
        # A client that does put them in a URL anyway.
        httpx.get(f"{base}/api/state", params={"token": token, "lease": lease})
        assert httpx.post(f"{base}/api/estop", headers=auth).status_code == 202
        served.proc.send_signal(signal.SIGINT)
        assert served.proc.wait(timeout=30) == 0
        served.reader.join(timeout=5)  # type: ignore[union-attr]
    lines = served.output
    assert any('"GET /api/state?token=<redacted>&lease=<redacted> HTTP/1.1" 200' in ln for ln in lines), lines
    with_token = [ln for ln in lines if token in ln]
    assert len(with_token) == 1 and with_token[0].startswith("milr: open "), with_token
    assert not [ln for ln in lines if lease in ln]
