"""The live Foxglove port: its checking front refuses foreign Origins (and a missing token), bounds client
frames, logs each refusal, and the SDK's own port is no back door (issue 19, item 8).

A real console (``tests.conftest.emulator_controller``: the emulator, the gait thread, the recorder)
publishes; a real ``LiveServer`` runs the SDK's TLS server and the front in its own process; clients are
real WebSocket handshakes (websockets' sync client), with the headers a browser would send.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import ssl
import struct
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import websockets.sync.client as ws_client
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidStatus

from server.trials.live import LiveServer
from server.trials.live_origins import FOXGLOVE_APP_ORIGIN, console_origins
from tests.conftest import emulator_controller, wait_until
from tests.serve_process import ROOT

pytestmark = pytest.mark.integration

SUB = ["foxglove.sdk.v1"]


@pytest.fixture(scope="module")
def recorder() -> Iterator[Any]:
    with emulator_controller() as (_, app):
        yield app.state.trial_recorder


@contextmanager
def live(recorder: Any, **options: Any) -> Iterator[LiveServer]:
    server = LiveServer(recorder, host="127.0.0.1", port=0, **options)
    try:
        yield server
    finally:
        server.stop()


def _connect(port: int, *, origin: str | None = None, path: str = "/", headers: Any = None, **kw: Any) -> Any:
    if headers is None and origin is not None:
        headers = {"Origin": origin}
    return ws_client.connect(f"ws://127.0.0.1:{port}{path}", subprotocols=SUB,  # type: ignore[arg-type]
                             additional_headers=headers, open_timeout=10, **kw)


def _refused(port: int, **kw: Any) -> InvalidStatus:
    with pytest.raises(InvalidStatus) as info:
        _connect(port, **kw).close()
    return info.value


def _reads_the_state(ws: Any, *, fresh: bool = True) -> dict[str, Any]:
    """Subscribe to /state and return one; ``fresh``: the first message must be the server's info."""
    channels: dict[str, int] = {}
    while "/state" not in channels:
        msg = json.loads(ws.recv(timeout=10))
        if fresh:
            assert msg["op"] == "serverInfo" and msg["capabilities"] == []  # read-only: no capability
            fresh = False
        elif msg["op"] == "advertise":
            channels.update({c["topic"]: c["id"] for c in msg["channels"]})
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channels["/state"]}]}))
    frame = ws.recv(timeout=10)
    while isinstance(frame, str):
        frame = ws.recv(timeout=10)
    assert frame[0] == 1 and struct.unpack_from("<I", frame, 1)[0] == 7  # message data, our subscription
    return json.loads(frame[13:])


def test_no_origin_the_app_and_the_consoles_own_origin_receive_the_stream(recorder: Any) -> None:
    own = console_origins("127.0.0.1", 8000)
    with live(recorder, allowed_origins=own) as server:
        for origin in (None, FOXGLOVE_APP_ORIGIN, "http://localhost:8000", "HTTP://127.0.0.1:8000"):
            with _connect(server.port, origin=origin) as ws:
                assert ws.subprotocol == "foxglove.sdk.v1"
                state = _reads_the_state(ws)
                assert "tick" in state and "mode" in state, origin


def test_a_foreign_origin_is_refused_and_logged(recorder: Any, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="server.trials.live"), \
            live(recorder, allowed_origins=console_origins("127.0.0.1", 8000)) as server:
        for origin in ("https://evil.example", "null", "file://", "http://127.0.0.1:8001",
                       "https://app.foxglove.dev.evil.example"):
            refused = _refused(server.port, origin=origin)
            assert refused.response.status_code == 403, origin
            assert b"may not read the live stream" in refused.response.body
        # Two Origin headers: a confused proxy or a forged request, never a browser.
        twice = [("Origin", FOXGLOVE_APP_ORIGIN), ("Origin", FOXGLOVE_APP_ORIGIN)]
        refused = _refused(server.port, headers=twice)
        assert refused.response.status_code == 403
        logged = [r.getMessage() for r in caplog.records]
        assert any("Origin 'https://evil.example' may not read the live stream (403)" in m for m in logged)


def test_refusals_are_logged_at_most_five_lines_a_window(recorder: Any,
                                                         caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="server.trials.live"), live(recorder) as server:
        for k in range(20):
            _refused(server.port, origin=f"https://page{k}.example")
        with _connect(server.port) as ws:  # a line that arrives after them, so they have all been read
            ws.recv(timeout=10)
        lines = [r.getMessage() for r in caplog.records if "may not read the live stream" in r.getMessage()]
        assert 1 <= len(lines) <= 5, lines  # a flood of refusals cannot flood the log


def test_the_subprotocol_and_the_token_are_required(recorder: Any) -> None:
    with live(recorder, token="s3cret") as server:
        assert _refused(server.port).response.status_code == 401
        assert _refused(server.port, path="/?token=wrong").response.status_code == 401
        with _connect(server.port, path="/?token=s3cret") as ws:
            _reads_the_state(ws)
        with pytest.raises(InvalidStatus) as info:
            ws_client.connect(f"ws://127.0.0.1:{server.port}/?token=s3cret", open_timeout=10)
        assert info.value.response.status_code == 400  # no foxglove.sdk.v1 offered


def test_an_oversize_frame_closes_that_client_only(recorder: Any, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="server.trials.live"), live(recorder) as server, \
            _connect(server.port) as calm, _connect(server.port, max_size=None) as noisy:
        noisy.recv(timeout=10)
        noisy.send(b"\x00" * (64 * 1024 + 1))
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                noisy.recv(timeout=10)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009  # message too big
        _reads_the_state(calm)  # the other client is served on
        wait_until(lambda: any("a frame over 65536 bytes" in r.getMessage() for r in caplog.records),
                   what="the close's log line")
    # A frame at the bound is a frame like any other.
    with live(recorder) as server, _connect(server.port) as ws:
        ws.recv(timeout=10)
        ws.send(b"\x00" * (64 * 1024))
        _reads_the_state(ws, fresh=False)


def test_the_sdks_own_port_refuses_a_browser_style_connection(recorder: Any) -> None:
    with live(recorder) as server:
        up = server.upstream_port
        assert up != server.port
        # What a page can try: ws:// (it meets TLS) and wss:// (it meets a certificate no browser trusts).
        with pytest.raises((InvalidHandshake, OSError)):
            ws_client.connect(f"ws://127.0.0.1:{up}", subprotocols=SUB,  # type: ignore[arg-type]
                              additional_headers={"Origin": "https://evil.example"}, open_timeout=10).close()
        with pytest.raises(ssl.SSLCertVerificationError):
            ws_client.connect(f"wss://127.0.0.1:{up}", subprotocols=SUB,  # type: ignore[arg-type]
                              additional_headers={"Origin": "https://evil.example"}, open_timeout=10).close()
        # It listens on loopback only.
        with socket.socket() as probe:
            assert probe.connect_ex(("127.0.0.1", up)) == 0


def test_a_busy_port_is_an_oserror_naming_it_and_leaves_nothing_running(recorder: Any) -> None:
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        with pytest.raises(OSError, match=rf"^foxglove port {port} on 127\.0\.0\.1: cannot listen: "):
            LiveServer(recorder, host="127.0.0.1", port=port)
    assert recorder._live == 0  # never attached


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # A zombie (not reaped yet) is gone too.
    return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z" if Path(f"/proc/{pid}").exists() else True


def test_stop_ends_the_front_and_a_killed_console_takes_it_along(recorder: Any, tmp_path: Path) -> None:
    server = LiveServer(recorder, host="127.0.0.1", port=0)
    pid = server.front_pid
    assert pid is not None and not _gone(pid)
    server.stop()
    assert _gone(pid) and recorder._live == 0
    server.stop()  # twice is harmless
    # A console killed outright (SIGKILL runs no cleanup): its front must not outlive it.
    code = ("import sys, time; sys.path.insert(0, '.');"
            "from tests.conftest import emulator_controller;"
            "from server.trials.live import LiveServer;\n"
            "with emulator_controller() as (_, app):\n"
            "    s = LiveServer(app.state.trial_recorder, host='127.0.0.1', port=0)\n"
            "    print('FRONT', s.front_pid, flush=True); time.sleep(600)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        while line and not line.startswith("FRONT "):
            line = proc.stdout.readline()
        front = int(line.split()[1])
        assert not _gone(front)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        wait_until(lambda: _gone(front), timeout_s=15, what="the orphaned front to end")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _listener_inode(port: int) -> str:
    """The inode of the socket listening on 127.0.0.1:``port`` (from /proc/net/tcp)."""
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        local, state, inode = fields[1], fields[3], fields[9]
        if state == "0A" and int(local.split(":")[1], 16) == port:  # 0A: LISTEN
            return inode
    raise AssertionError(f"nothing listens on port {port}")


def _holds_socket(pid: int, inode: str) -> bool:
    fds = Path(f"/proc/{pid}/fd")
    return any(os.readlink(fd) == f"socket:[{inode}]" for fd in fds.iterdir() if fd.is_symlink())


def test_the_relay_runs_in_the_child_not_in_the_consoles_process(recorder: Any) -> None:
    # The public port's socket (every relayed client's frames) belongs to the front's process; the
    # console's process holds the SDK's TLS listener only.
    with live(recorder) as server, _connect(server.port) as ws:
        _reads_the_state(ws)
        front = server.front_pid
        assert front is not None and front != os.getpid()
        public = _listener_inode(server.port)
        assert _holds_socket(front, public) and not _holds_socket(os.getpid(), public)
        assert _holds_socket(os.getpid(), _listener_inode(server.upstream_port))
