"""Benchmark: the console under viewer load, against a servo bus in another process, as on the robot.

Method. ``milr emulate`` runs in its own process (the 15-motor bus on a pty, paced at 1 Mbps, as a
U2D2 would be); ``milr calibrate`` stores its zeros in a fresh robot TOML; ``milr serve --backend
dynamixel --device /dev/pts/N`` then runs with the 3D scene on, exactly as a user starts it on the robot,
and runs lateral undulation. This script connects, all on loopback:

- ``--clients`` (50) ``/ws`` clients, of which ``--stalled-clients`` (10) never read: raw sockets that
  complete the handshake and then never call recv (a frozen tab), with a small receive buffer;
- ``--viewers`` (5) viser viewers through the proxy at ``/viser`` (the viser wire protocol of
  ``tests.e2e.stack``: a camera message, then frames counted, not decoded), of which
  ``--stalled-viewers`` (1) never reads.

Over the window (``--seconds``, default 30) it prints:

- scheduling: the policy the kernel holds for the server's gait thread and the emulator's wire thread
  (SCHED_FIFO where permitted, see ``hardware.os_thread``; ``--realtime-priority 0`` runs the baseline
  with both time-shared);
- loop rate: ticks counted in the state stream over the window's monotonic time, as % of nominal (target
  >= 99.5 %), and the periods the loop skipped (``loop.overruns``);
- lateness: the loop's own p99 over its last 1000 ticks, sampled every 2 s (the worst sample; target
  <= 2 ms), and the max since start;
- CPU: psutil user+system time of the server over wall time, % of one core (target <= 35 %), and
  its share per thread (the gait loop, the scene updater, viser's own loop, the trials writer, the
  event loop that serves HTTP, /ws and the viser proxy); the emulator's and this script's CPU beside
  it, since all share the machine's cores;
- memory: server RSS before the clients, once they are connected, and at the end (bounded);
- stalled clients dropped: after the window each stalled socket is drained; one the server closed ends
  in a close frame (its code shown) and EOF, one still open keeps streaming.

Figures are printed, not asserted. Run: ``.venv/bin/python tests/benchmarks/bench_load.py [--seconds 30]
[--nice 19] [--scene-fps 15]`` (``--nice``: the clients yield the cores to the server, as clients on other
machines would; ``--scene-fps``: the server's frame cap, default 30).
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import contextlib
import json
import os
import secrets
import socket
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import psutil
import tomli_w
import websockets

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from hardware.os_thread import thread_cpu_s, thread_named, thread_scheduling  # noqa: E402 (needs the path above)
from server.settings import ServerOptions  # noqa: E402
from tests.serve_process import ServeProcess, free_port, start_milr_serve, wait_served  # noqa: E402 (needs the path above)

CLI = [sys.executable, "-m", "server.cli"]


# --- processes --------------------------------------------------------------------------------------


@dataclass
class Emulate:
    """A running ``milr emulate`` and the device it printed."""

    proc: subprocess.Popen[str]
    device: str
    output: list[str] = field(default_factory=list)


@contextlib.contextmanager
def milr_emulate(timeout_s: float = 30.0, *, realtime_priority: int | None = None,
                 baud: int | None = None) -> Iterator[Emulate]:
    """``milr emulate`` in its own process until the block ends (SIGINT, then kill)."""
    extra = [] if realtime_priority is None else ["--realtime-priority", str(realtime_priority)]
    extra += [] if baud is None else ["--baud", str(baud)]
    proc = subprocess.Popen([*CLI, "emulate", *extra], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    output: list[str] = []
    found = threading.Event()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            output.append(line.rstrip("\n"))
            if line.startswith("DEVICE="):
                found.set()

    reader = threading.Thread(target=pump, name="milr-emulate-output", daemon=True)
    reader.start()
    try:
        if not found.wait(timeout_s):
            raise RuntimeError(f"milr emulate printed no DEVICE= line in {timeout_s} s: {output}")
        device = next(line for line in output if line.startswith("DEVICE=")).split("=", 1)[1]
        yield Emulate(proc=proc, device=device, output=output)
    finally:
        proc.send_signal(2)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
        reader.join(timeout=5)


def calibrated_config(device: str, folder: Path, *, margin_ms: float | None, retries: int | None,
                      realtime_priority: int | None = None, baud: int | None = None) -> Path:
    """A robot TOML with the emulator's zeros, written by ``milr calibrate`` as on the robot; then the
    bus's reply margin and retries, and the gait thread's priority, set unless None (the defaults)."""
    config = folder / "robot.toml"
    rate = [] if baud is None else ["--baud", str(baud)]
    done = subprocess.run([*CLI, "calibrate", "--device", device, "--config", str(config), *rate], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        raise RuntimeError(f"milr calibrate failed ({done.returncode}): {done.stdout}{done.stderr}")
    data = tomllib.loads(config.read_text())
    if margin_ms is not None:
        data["bus"]["timeout_margin_ms"] = margin_ms
    if retries is not None:
        data["bus"]["retries"] = retries
    if realtime_priority is not None:
        data.setdefault("controller", {})["realtime_priority"] = realtime_priority
    config.write_text(tomli_w.dumps(data))
    return config


# --- clients ----------------------------------------------------------------------------------------


def stalled_socket(port: int, path: str, *, subprotocol: str | None = None) -> socket.socket:
    """A WebSocket handshake on a raw socket that will never be read again (a frozen client)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # before connect: the window stays small
    sock.connect(("127.0.0.1", port))
    key = base64.b64encode(secrets.token_bytes(16)).decode()
    lines = [f"GET {path} HTTP/1.1", f"Host: 127.0.0.1:{port}", "Upgrade: websocket", "Connection: Upgrade",
             f"Sec-WebSocket-Key: {key}", "Sec-WebSocket-Version: 13"]
    if subprotocol:
        lines.append(f"Sec-WebSocket-Protocol: {subprotocol}")
    sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
    head = b""
    sock.settimeout(10)
    while b"\r\n\r\n" not in head:
        chunk = sock.recv(1)  # byte by byte: nothing past the headers is read
        if not chunk:
            raise RuntimeError(f"{path}: closed during the handshake: {head!r}")
        head += chunk
    if not head.startswith(b"HTTP/1.1 101"):
        raise RuntimeError(f"{path}: handshake refused: {head.splitlines()[0]!r}")
    return sock


def drain(sock: socket.socket, timeout_s: float) -> int | None:
    """Read a stalled socket to its end: the close code the server sent (-1 for EOF without a close frame),
    or None if it is still streaming after ``timeout_s`` (the server never dropped it)."""
    deadline = time.monotonic() + timeout_s
    buf = b""
    code: int | None = None
    sock.settimeout(0.5)
    while time.monotonic() < deadline:
        try:
            chunk = sock.recv(1 << 16)
        except TimeoutError:
            continue
        except OSError:
            return code if code is not None else -1
        if not chunk:
            return code if code is not None else -1
        buf += chunk
        # Server frames are unmasked: opcode, 7/16/64-bit length, payload. Keep only a partial frame.
        while len(buf) >= 2:
            opcode, n, head = buf[0] & 0x0F, buf[1] & 0x7F, 2
            if n == 126:
                if len(buf) < 4:
                    break
                n, head = int.from_bytes(buf[2:4], "big"), 4
            elif n == 127:
                if len(buf) < 10:
                    break
                n, head = int.from_bytes(buf[2:10], "big"), 10
            if len(buf) < head + n:
                break
            if opcode == 0x8:
                payload = buf[head : head + n]
                code = int.from_bytes(payload[:2], "big") if len(payload) >= 2 else 1005
            buf = buf[head + n :]
    return None


@dataclass
class Counts:
    ws_messages: list[int]
    ticks: list[tuple[float, int]] = field(default_factory=list)
    """(monotonic, tick) of each state the first client got."""
    viser_frames: list[int] = field(default_factory=list)
    viser_bytes: list[int] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


async def ws_reader(url: str, idx: int, counts: Counts, stop: asyncio.Event) -> None:
    try:
        async with websockets.connect(url, max_size=None, compression=None, open_timeout=30) as ws:
            while not stop.is_set():
                try:
                    msg = await asyncio.wait_for(ws.recv(), timeout=1.0)
                except TimeoutError:
                    continue
                counts.ws_messages[idx] += 1
                if idx == 0:
                    counts.ticks.append((time.monotonic(), int(json.loads(msg)["tick"])))
    except Exception as exc:
        counts.errors.append(f"/ws client {idx}: {exc!r}")


async def viser_viewer(url: str, idx: int, counts: Counts, stop: asyncio.Event) -> None:
    from viser import _messages

    from tests.e2e.stack import VISER_SUBPROTOCOL, encode

    camera = encode(_messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, -1.0, 0.5), fov=1.0, near=0.01, far=100.0,
        image_height=480, image_width=640, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0),
    ))
    try:
        async with websockets.connect(url, subprotocols=[VISER_SUBPROTOCOL], max_size=None, compression=None,
                                      open_timeout=30) as ws:
            await ws.send(camera)
            while not stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), timeout=1.0)
                except TimeoutError:
                    continue
                counts.viser_frames[idx] += 1
                counts.viser_bytes[idx] += len(frame)
    except Exception as exc:
        counts.errors.append(f"viser viewer {idx}: {exc!r}")


# --- the run ----------------------------------------------------------------------------------------


async def start_gait(http: httpx.AsyncClient, lease: str, *, attempts: int = 3) -> list[str]:
    """Run the gait; after a fault (a starved host can miss the servos' 200 ms Bus Watchdog while
    everything starts) reset and try again. Returns the faults met on the way."""
    met: list[str] = []
    for _ in range(attempts):
        state = (await http.get("/api/state")).json()
        if state["safety"] != "ok":
            met += [f"{f['code']}: {f['message']}" for f in state["faults"]]
            await http.post("/api/reset", headers={"X-Lease": lease})
        await http.post("/api/run", headers={"X-Lease": lease})
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            state = (await http.get("/api/state")).json()
            if state["motion"] == "running" and state["safety"] == "ok":
                return met
            if state["safety"] != "ok":
                break
            await asyncio.sleep(0.2)
    raise RuntimeError(f"the gait did not start: mode {state['mode']}; faults met {met + state['faults']}")


def thread_policy(pid: int, comm: str) -> str:
    """The scheduling policy of the thread named ``comm`` in process ``pid`` (as the kernel holds it)."""
    tid = thread_named(pid, comm)
    return f"no thread named {comm}" if tid is None else thread_scheduling(tid)


def cpu_s(proc: psutil.Process) -> float:
    t = proc.cpu_times()
    return t.user + t.system


MAIN_THREAD = "event loop"
"""How :func:`cpu_by_thread` labels the main thread: uvicorn's loop (HTTP, /ws, the viser proxy)."""
NAMED_THREADS = ("milr-gait", "milr-scene", "milr-viser", "milr-trials", MAIN_THREAD)


def cpu_by_thread(pid: int) -> dict[str, float]:
    """CPU seconds (user + system) per thread of ``pid``, by OS thread name; the main thread as
    ``MAIN_THREAD``, every thread not in ``NAMED_THREADS`` summed as ``other``."""
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            comm, cpu = thread_cpu_s(pid, int(task.name))
        except OSError:  # the thread ended while we looked
            continue
        name = MAIN_THREAD if int(task.name) == pid else comm
        name = name if name in NAMED_THREADS else "other"
        out[name] = out.get(name, 0.0) + cpu
    return out


def mib(n: float) -> str:
    return f"{n / 2**20:.1f} MiB"


async def measure(args: argparse.Namespace, base: str, served: ServeProcess, emulate: Emulate) -> None:
    port = int(base.rsplit(":", 1)[1])
    server_ps, emulator_ps = psutil.Process(served.proc.pid), psutil.Process(emulate.proc.pid)
    me = psutil.Process()
    async with httpx.AsyncClient(base_url=base, timeout=30) as http:
        lease = (await http.post("/api/lease", json={"name": "bench_load"})).json()["lease"]
        start_faults: list[str] = []
        for _ in range(3):  # running, and still running 2 s later
            start_faults += await start_gait(http, lease)
            await asyncio.sleep(2.0)
            if (await http.get("/api/state")).json()["safety"] == "ok":
                break
        rss_start = server_ps.memory_info().rss

        readers = args.clients - args.stalled_clients
        viewers = args.viewers - args.stalled_viewers
        counts = Counts(ws_messages=[0] * readers, viser_frames=[0] * viewers, viser_bytes=[0] * viewers)
        stop = asyncio.Event()
        from tests.e2e.stack import VISER_SUBPROTOCOL

        stalled = [stalled_socket(port, "/ws") for _ in range(args.stalled_clients)]
        stalled += [stalled_socket(port, "/viser", subprotocol=VISER_SUBPROTOCOL)
                    for _ in range(args.stalled_viewers)]
        ws = base.replace("http://", "ws://")
        tasks = [asyncio.create_task(ws_reader(f"{ws}/ws", i, counts, stop)) for i in range(readers)]
        tasks += [asyncio.create_task(viser_viewer(f"{ws}/viser", i, counts, stop)) for i in range(viewers)]
        await asyncio.sleep(3.0)  # every client connected and the viewers sent the whole scene
        rss_connected = server_ps.memory_info().rss

        state0 = (await http.get("/api/state")).json()
        w0, c0, e0, m0 = time.monotonic(), cpu_s(server_ps), cpu_s(emulator_ps), cpu_s(me)
        threads0 = cpu_by_thread(served.proc.pid)
        n0 = len(counts.ticks)
        per_client0 = list(counts.ws_messages)
        msgs0, frames0 = sum(per_client0), sum(counts.viser_frames)
        p99_samples: list[float] = []
        while time.monotonic() - w0 < args.seconds:
            await asyncio.sleep(2.0)
            p99_samples.append(float((await http.get("/api/state")).json()["loop"]["lateness_p99_ms"]))
        w1, c1, e1, m1 = time.monotonic(), cpu_s(server_ps), cpu_s(emulator_ps), cpu_s(me)
        threads1 = cpu_by_thread(served.proc.pid)
        state1 = (await http.get("/api/state")).json()
        rss_end = server_ps.memory_info().rss
        window_ticks = counts.ticks[n0:]
        msgs, frames = sum(counts.ws_messages) - msgs0, sum(counts.viser_frames) - frames0
        per_client = sorted(b - a for a, b in zip(per_client0, counts.ws_messages, strict=True))
        stop.set()
        await asyncio.gather(*tasks)
        dropped = [await asyncio.to_thread(drain, s, 15.0) for s in stalled]
        for s in stalled:
            s.close()

    wall = w1 - w0
    loop0, loop1 = state0["loop"], state1["loop"]
    nominal = float(loop1["nominal_rate_hz"])
    # `tick` is the deadline index (it jumps over skipped periods): the ticks run are the deadlines that
    # passed minus the ones skipped.
    deadlines = int(state1["tick"]) - int(state0["tick"])
    skipped = int(loop1["overruns"]) - int(loop0["overruns"])
    rate = (deadlines - skipped) / deadlines * nominal if deadlines else float("nan")
    streamed = (window_ticks[-1][1] - window_ticks[0][1]) if len(window_ticks) >= 2 else 0
    cpu = (c1 - c0) / wall * 100.0
    ws_dropped = [c for c in dropped[: args.stalled_clients] if c is not None]
    viser_dropped = [c for c in dropped[args.stalled_clients :] if c is not None]
    print(f"bench_load: {args.clients} /ws clients ({args.stalled_clients} never reading), "
          f"{args.viewers} viser viewers through the proxy ({args.stalled_viewers} never reading), scene on "
          f"at {args.scene_fps or ServerOptions().scene_fps:g} fps at most, "
          f"milr serve against milr emulate ({emulate.device}) in its own process; {wall:.1f} s window")
    print(f"  machine: {os.cpu_count()} cores, shared; load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"  scheduling         server gait thread {thread_policy(served.proc.pid, 'milr-gait')}, "
          f"emulator wire thread {thread_policy(emulate.proc.pid, 'dxl-emulator')}; every other thread "
          f"time-shared (--realtime-priority 0 measures without)")
    print(f"  loop rate          {rate:8.2f} Hz = {rate / nominal * 100:6.2f} % of {nominal:g} Hz "
          f"(target >= 99.5 %): {skipped} of {deadlines} periods skipped; the loop's own last-1000-tick "
          f"figure {loop1['rate_hz']:.2f} Hz; the first client saw {streamed} ticks go by")
    print(f"  lateness p99       {max(p99_samples):8.2f} ms worst 2 s sample of the last-1000-tick p99, "
          f"median sample {sorted(p99_samples)[len(p99_samples) // 2]:.2f} ms (target <= 2 ms); "
          f"p50 {loop1['lateness_p50_ms']:.2f} ms; max since start {loop1['lateness_max_ms']:.1f} ms")
    print(f"  server CPU         {cpu:8.1f} %  of one core (target <= 35 %)")
    by_thread = {name: (threads1.get(name, 0.0) - threads0.get(name, 0.0)) / wall * 100.0
                 for name in (*NAMED_THREADS, "other")}
    print("  server threads     " + ", ".join(f"{name} {pct:.1f} %" for name, pct in by_thread.items())
          + f" (% of one core; {MAIN_THREAD}: HTTP, /ws and the viser proxy)")
    print(f"  emulator CPU       {(e1 - e0) / wall * 100:8.1f} %  (its own process: the servos)")
    print(f"  this script's CPU  {(m1 - m0) / wall * 100:8.1f} %  (the clients, on the same cores)")
    print(f"  server RSS         {mib(rss_start)} before the clients, {mib(rss_connected)} connected, "
          f"{mib(rss_end)} at the end ({(rss_end - rss_connected) / 2**20:+.1f} MiB over the window)")
    print(f"  /ws traffic        {msgs / wall:8.1f} msg/s to {len(per_client)} readers "
          f"(per client min {per_client[0] / wall if per_client else 0:.1f}/s, "
          f"median {per_client[len(per_client) // 2] / wall if per_client else 0:.1f}/s)")
    print(f"  viser traffic      {frames / wall:8.1f} frames/s to {len(counts.viser_frames)} viewers, "
          f"{sum(counts.viser_bytes) / 2**20:.1f} MiB in total")
    print(f"  stalled dropped    /ws {len(ws_dropped)} of {args.stalled_clients} (close codes "
          f"{sorted(set(ws_dropped))}), /viser {len(viser_dropped)} of {args.stalled_viewers} "
          f"(close codes {sorted(set(viser_dropped))}); -1 = EOF without a close frame")
    faults0 = {json.dumps(f, sort_keys=True) for f in state0.get("faults", [])}
    new = [f for f in state1.get("faults", []) if json.dumps(f, sort_keys=True) not in faults0]
    if state0["safety"] != "ok" or state1["safety"] != "ok":
        print("  NOTE               the robot was not running throughout (fault or e-stop): these loop and "
              "CPU figures are not those of a running gait")
    if start_faults:
        print(f"  before the window  {len(start_faults)} fault(s) while starting, reset: {start_faults[:2]}")
    print(f"  mode               {state0['mode']} at the start, {state1['mode']} at the end; bus margin "
          f"{args.bus_margin_ms} ms, retries {args.bus_retries}; {len(new)} new fault(s)"
          + "".join(f"\n    {f.get('code')}: {f.get('message')}" for f in new[:5]))
    if counts.errors:
        print(f"  client errors      {len(counts.errors)}: {counts.errors[:5]}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=30.0, help="measurement window, s")
    p.add_argument("--clients", type=int, default=50)
    p.add_argument("--stalled-clients", type=int, default=10)
    p.add_argument("--viewers", type=int, default=5)
    p.add_argument("--stalled-viewers", type=int, default=1)
    p.add_argument("--bus-margin-ms", type=float, default=30.0,
                   help="[bus] timeout_margin_ms; the emulator is a process on the same loaded cores, "
                        "where a U2D2 answers in hardware (the robot default is 4 ms: --robot-bus keeps it)")
    p.add_argument("--bus-retries", type=int, default=2, help="[bus] retries")
    p.add_argument("--robot-bus", action="store_true", help="keep the [bus] defaults milr calibrate writes")
    p.add_argument("--realtime-priority", type=int, default=None, metavar="P",
                   help="SCHED_FIFO priority of the server's gait thread ([controller] realtime_priority) "
                        "and of the emulator's wire thread; 0 keeps both time-shared (default: the "
                        "defaults, 20 and 30, where the kernel allows them)")
    p.add_argument("--scene-fps", type=float, default=None,
                   help="milr serve --scene-fps: most frames a second the scene draws (default: its 30)")
    p.add_argument("--nice", type=int, default=0,
                   help="lower this script's priority by N once the server and the emulator run (as if the "
                        "clients were on other machines, not on the server's two cores); 0 keeps it equal")
    args = p.parse_args()
    if args.robot_bus:
        args.bus_margin_ms = args.bus_retries = None
    priority = args.realtime_priority
    with tempfile.TemporaryDirectory() as tmp, milr_emulate(realtime_priority=priority) as emulate:
        config = calibrated_config(emulate.device, Path(tmp), margin_ms=args.bus_margin_ms,
                                   retries=args.bus_retries, realtime_priority=priority)
        port = free_port()
        fps = [] if args.scene_fps is None else ["--scene-fps", f"{args.scene_fps:g}"]
        served = start_milr_serve(["--backend", "dynamixel", "--device", emulate.device, "--port", str(port),
                                   "--deadman-s", "0", *fps], config=config)
        try:
            base = wait_served(served, port)
            if args.nice:
                os.nice(args.nice)  # only this process: the server and the emulator started before
                print(f"  (the clients run at niceness {os.nice(0)}; the server and the emulator at 0)")
            asyncio.run(measure(args, base, served, emulate))
        finally:
            code = served.stop()
            print(f"  milr serve exited {code}")


if __name__ == "__main__":
    main()
