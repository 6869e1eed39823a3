"""The 3D scene in its own process, as ``milr serve`` runs it: what crosses between the processes, and
that nothing the scene process suffers (a kill, a freeze, a flood of viser's own port) reaches the robot.

Real parts throughout: ``milr serve`` as a subprocess on the emulator, its scene child, the viser wire
protocol through the ``/viser`` proxy and on viser's own port.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import psutil
import pytest
from viser import _messages
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from tests.conftest import wait_until
from tests.e2e.serve import Served, serving, write_test_config
from tests.e2e.stack import VISER_SUBPROTOCOL, ViserWireClient, encode

pytestmark = pytest.mark.integration

FLOOD_FRAME_BYTES = 40 * 1024 * 1024
"""The size of the frames the probe flooded viser's port with."""


@pytest.fixture
def served(tmp_path: Path) -> Iterator[Served]:
    with serving(config=write_test_config(tmp_path), extra=["--deadman-s", "0"]) as s:
        yield s


def scene_status(s: Served) -> dict[str, Any]:
    with s.http() as c:
        r = c.get("/api/scene")
        assert r.status_code == 200, r.text
        return dict(r.json())


def running_scene(s: Served, *, restarts: int = 0) -> dict[str, Any]:
    return wait_until(lambda: (st := scene_status(s))["state"] == "running" and st["restarts"] >= restarts
                      and st, timeout_s=120.0, what=f"the scene process running (restarts >= {restarts})")


def thread_names(pid: int) -> set[str]:
    names = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            names.add((task / "comm").read_text().strip())
    return names


def viser_port(pid: int) -> int:
    """The port the scene process's viser listens on (any local user can find it the same way)."""
    ports = [c.laddr.port for c in psutil.Process(pid).net_connections(kind="tcp")
             if c.status == psutil.CONN_LISTEN]
    assert len(ports) == 1, f"the scene process should listen on one port (viser's), got {ports}"
    return ports[0]


def uuid_by_label(client: ViserWireClient, label: str) -> str:
    def find() -> str | None:
        with client._gui_lock:
            for m in client.gui_messages:
                if m.get("type") == "GuiButtonMessage" and (m.get("props") or {}).get("label") == label:
                    return str(m["uuid"])
        return None

    return wait_until(find, timeout_s=30.0, what=f"the {label!r} button")


def click(client: ViserWireClient, label: str) -> None:
    uuid = uuid_by_label(client, label)
    client.ws.send(encode(_messages.GuiUpdateMessage(uuid=uuid, updates={"value": True})))


def run_robot(s: Served) -> dict[str, str]:
    """Take the lease (deadman off) and run; the lease header."""
    with s.http() as c:
        lease = {"X-Lease": c.post("/api/lease", json={"name": "script"}).json()["lease"]}
        assert c.post("/api/run", headers=lease).status_code == 202
    wait_until(lambda: s.state()["motion"] == "running", what="the gait running")
    return lease


def test_the_scene_runs_in_its_own_process_and_drives_through_the_api(served: Served) -> None:
    status = running_scene(served)
    child = status["pid"]
    assert child is not None and child != served.proc.pid
    assert psutil.Process(child).ppid() == served.proc.pid
    # viser, its drawing and its per-viewer serialisation are the child's: none of their threads is here.
    assert {"milr-viser", "milr-scene"} <= thread_names(child)
    assert not {"milr-viser", "milr-scene"} & thread_names(served.proc.pid)
    assert "milr-gait" in thread_names(served.proc.pid)
    # The console's threads run ahead of other programs (root here: the niceness is granted); the scene
    # does not inherit that: it runs at the normal priority, behind the threads holding the loop's lock.
    assert os.getpriority(os.PRIO_PROCESS, served.proc.pid) == -10
    assert os.getpriority(os.PRIO_PROCESS, child) == 0

    client = ViserWireClient(f"ws://127.0.0.1:{served.port}/viser")
    try:
        # The console's --no-scene-shadows (tests/e2e/serve.py) reached the child, and through it the viewer.
        wait_until(client.light_settings, what="the default-light settings to reach the viewer")
        assert client.light_settings() == [(True, False)]
        click(client, "Take control")
        state = wait_until(lambda: (st := served.state())["lease"] and st, what="the panel's lease")
        assert state["lease"]["holder"].startswith("viser client")
        click(client, "Run")
        state = wait_until(lambda: (st := served.state())["motion"] == "running" and st, what="running")
        # The command came through the API and kept its viser source (the scene's secret vouches for it).
        assert state["last_command"]["kind"] == "Run"
        assert state["last_command"]["source"].startswith("viser:")
        click(client, "E-STOP")
        state = wait_until(lambda: (st := served.state())["mode"] == "estop" and st, what="the e-stop")
        assert state["last_command"]["source"].startswith("viser:")
    finally:
        client.close()


def test_the_source_header_is_only_honoured_from_the_scene_process(served: Served) -> None:
    with served.http() as c:
        r = c.post("/api/estop", headers={"X-Milr-Source": "viser:7", "X-Milr-Scene": "guessed"})
        assert r.status_code == 202
    state = wait_until(lambda: (st := served.state())["mode"] == "estop" and st, what="the e-stop")
    assert state["last_command"]["source"].startswith("api:127.0.0.1:")


def test_a_killed_scene_costs_the_robot_nothing_and_is_started_again(served: Served) -> None:
    first = running_scene(served)["pid"]
    run_robot(served)
    before = served.state()
    os.kill(first, signal.SIGKILL)
    gone = wait_until(lambda: (st := scene_status(served))["state"] in ("restarting", "starting") and st,
                      what="the supervisor to see the scene gone")
    assert "SIGKILL" in gone["detail"] or gone["state"] == "starting"
    # The page is told (it polls the same route) while the robot goes on: same motion, no fault.
    during = served.state()
    assert during["motion"] == "running" and during["safety"] == "ok" and not during["faults"]
    assert during["tick"] > before["tick"]
    again = running_scene(served, restarts=1)
    assert again["pid"] not in (None, first)
    after = served.state()
    assert after["motion"] == "running" and after["safety"] == "ok" and not after["faults"]
    # And the new scene serves viewers through the same /viser.
    client = ViserWireClient(f"ws://127.0.0.1:{served.port}/viser")
    try:
        uuid_by_label(client, "E-STOP")
    finally:
        client.close()


def test_a_frozen_scene_is_reported_and_the_estop_still_works(served: Served) -> None:
    pid = running_scene(served)["pid"]
    run_robot(served)
    os.kill(pid, signal.SIGSTOP)
    try:
        frozen = wait_until(lambda: (st := scene_status(served))["state"] == "not_responding" and st,
                            what="the frozen scene reported")
        assert "not affected" in frozen["detail"]
        assert served.state()["motion"] == "running"
        with served.http() as c:
            assert c.post("/api/estop").status_code == 202
        state = wait_until(lambda: (st := served.state())["mode"] == "estop" and st["estop_confirmed"] and st,
                           what="the e-stop latched and confirmed while the scene is frozen")
        assert state["safety"] == "estop"
    finally:
        os.kill(pid, signal.SIGCONT)
    assert running_scene(served)["pid"] == pid  # thawed in time: the same process carries on


def _handshake(port: int, headers: dict[str, str]) -> None:
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[VISER_SUBPROTOCOL], additional_headers=headers,
                 open_timeout=10):
        pass


def test_viser_own_port_refuses_foreign_pages_and_rebinding(served: Served) -> None:
    port = viser_port(running_scene(served)["pid"])
    with pytest.raises(InvalidStatus) as refused:
        _handshake(port, {"Origin": "http://evil.example"})
    assert refused.value.response.status_code == 403
    # A page whose name was re-pointed at 127.0.0.1 sends its own Host (and, same-origin, its Origin).
    assert _raw_status(port, host=f"evil.example:{port}", origin=f"http://evil.example:{port}") == 403
    assert _raw_status(port, host=f"127.0.0.1:{port}", origin=None, twice=True) == 403  # two Hosts
    # viser's own page on its own port is same-origin (view only), and the proxy sends no Origin.
    _handshake(port, {"Origin": f"http://127.0.0.1:{port}"})
    _handshake(port, {})


def _raw_status(port: int, *, host: str, origin: str | None, twice: bool = False) -> int:
    """The status viser's port answers a handshake with exactly these Host and Origin headers."""
    lines = [f"Host: {host}"] * (2 if twice else 1) + ([f"Origin: {origin}"] if origin else [])
    request = ("GET / HTTP/1.1\r\n" + "".join(f"{h}\r\n" for h in lines)
               + "Upgrade: websocket\r\nConnection: Upgrade\r\n"
               "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
               f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {VISER_SUBPROTOCOL}\r\n\r\n")
    with contextlib.closing(socket.create_connection(("127.0.0.1", port), timeout=10)) as sock:
        sock.sendall(request.encode())
        status_line = sock.recv(4096).split(b"\r\n", 1)[0]
    return int(status_line.split()[1])


def _send_oversize(port: int) -> int | None:
    """One client sending a 40 MB frame: the frame header alone gets it closed (1009), the payload unread."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    with contextlib.closing(sock):
        key = "dGhlIHNhbXBsZSBub25jZQ=="
        sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                      f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                      f"Sec-WebSocket-Protocol: {VISER_SUBPROTOCOL}\r\n\r\n").encode())
        reply = b""
        while b"\r\n\r\n" not in reply:
            reply += sock.recv(4096)
        head, _, first = reply.partition(b"\r\n\r\n")
        assert b" 101 " in head, head[:200]
        # A masked binary frame header claiming 40 MB, then as much of the payload as the server takes.
        header = bytes([0x82, 0x80 | 127]) + FLOOD_FRAME_BYTES.to_bytes(8, "big") + b"\x01\x02\x03\x04"
        sock.sendall(header)
        chunk = b"\x00" * (1 << 20)
        sent = 0
        with contextlib.suppress(OSError):
            while sent < FLOOD_FRAME_BYTES:
                sock.sendall(chunk)
                sent += len(chunk)
        # What came back: viser's scene data, then the close frame; read to the end (the server hangs up).
        sock.settimeout(10)
        received = bytearray(first)  # frames may follow the handshake's reply in the same read
        with contextlib.suppress(OSError):
            while len(received) < (64 << 20) and (data := sock.recv(1 << 16)):
                received += data
    return _close_code(bytes(received))


def _close_code(stream: bytes) -> int | None:
    """The code of the close frame in a server's byte stream (frames walked from the start), or None."""
    i = 0
    while i + 2 <= len(stream):
        opcode, length = stream[i] & 0x0F, stream[i + 1] & 0x7F
        i += 2
        if length == 126:
            length, i = int.from_bytes(stream[i:i + 2], "big"), i + 2
        elif length == 127:
            length, i = int.from_bytes(stream[i:i + 8], "big"), i + 8
        if opcode == 0x8:
            return int.from_bytes(stream[i:i + 2], "big") if length >= 2 else None
        i += length
    return None


def test_a_flood_of_viser_own_port_costs_only_the_scene_and_the_estop_still_works(served: Served) -> None:
    pid = running_scene(served)["pid"]
    port = viser_port(pid)
    run_robot(served)
    closes = [_send_oversize(port) for _ in range(5)]
    # The server answered each with a close frame carrying 1009: message too big.
    assert closes == [1009] * 5, closes
    # Memory: the payload was never buffered (the probe saw 117 MB grow to 7.5 GB and stay there).
    assert psutil.Process(pid).memory_info().rss < 600 * 1024 * 1024
    # A malformed frame (not a viser message) closes that client: one log line, no traceback.
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[VISER_SUBPROTOCOL], open_timeout=10) as ws:
        ws.send(b"\xc1 definitely not msgpack")
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                ws.recv(timeout=10)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1007
    with served.http() as c:
        assert c.post("/api/estop").status_code == 202
    wait_until(lambda: (st := served.state())["mode"] == "estop" and st["estop_confirmed"],
               what="the e-stop during the flood")
    state = served.state()
    assert not state["faults"], state["faults"]  # no watchdog, no lost port: the loop never stalled
    wait_until(lambda: any("viser port: closed a client that sent a malformed frame" in line
                           for line in served.output), what="the one-line log of the malformed frame")
    assert not any("Traceback" in line for line in served.output), served.log_tail(80)
    assert any("frame over 65536 bytes" in line for line in served.output), served.log_tail(80)


def test_stopping_the_console_stops_the_scene_process(tmp_path: Path) -> None:
    with serving(config=write_test_config(tmp_path)) as s:
        pid = running_scene(s)["pid"]
        child = psutil.Process(pid)
    # serving() stopped milr serve with SIGINT: its scene went with it.
    child.wait(timeout=30)
    assert not psutil.pid_exists(pid) or child.status() == psutil.STATUS_ZOMBIE


def test_the_scene_process_dies_with_a_killed_console(tmp_path: Path) -> None:
    with serving(config=write_test_config(tmp_path)) as s:
        pid = running_scene(s)["pid"]
        child = psutil.Process(pid)
        s.proc.kill()  # no shutdown at all: the child's stdin ends
        s.proc.wait(timeout=10)
        child.wait(timeout=30)
    with contextlib.suppress(psutil.NoSuchProcess):
        assert child.status() == psutil.STATUS_ZOMBIE
