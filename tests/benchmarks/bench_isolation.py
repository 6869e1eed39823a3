"""Benchmark: the gait loop alone, quiet and attacked, side by side in one run.

Method. Each phase starts a fresh robot as a user would on the real one: ``milr emulate`` in its own
process (the 15-motor bus on a pty, paced at the baud rate, its wire thread at SCHED_FIFO 30), ``milr
calibrate`` against it, then ``milr serve --backend dynamixel`` with the 3D scene on (in its own
process) and a data directory of 5000 trials plus one 10-minute trial (``tests.trial_fixtures``). The
lease is taken (deadman off), lateral undulation runs, and after a warm-up the window (``--seconds``,
default 30) is measured. The phases:

- **quiet**: nothing else.
- **attacked**, all at once, from this script on the same two cores: ``--clients`` (50) ``/ws`` clients,
  10 of which never read; ``--viewers`` (5) viser viewers through ``/viser``; the console page open in
  headless Chromium (SwiftShader WebGL, the 3D view included); ``--flooders`` (2) threads that open
  viser's *own* port and send 40 MB frames, over and over; a thread exporting the 10-minute trial's CSV
  again and again (its cached copy deleted each time, so each is built anew); a thread listing all 5000
  trials, page by page, again and again.
- **busy**: two busy loops (``while True: pass``, nice 0) on both cores; the gait thread has its
  SCHED_FIFO (the machine's root grants it).
- **stretch** (``--stretch``): quiet, at 200 Hz on a 4 Mbps bus (the emulator paces 4 Mbps timing).

For each window it prints: the periods run (% of the deadlines, target >= 99.9 % attacked, >= 99.5 %
busy), the loop's p99 lateness (the worst 2 s sample of its last-1000-tick p99, target <= 1 ms), the
worst tick (the largest last-1000-tick maximum sampled, target <= 10 ms), faults (a Bus Watchdog fault
means the loop stalled past 200 ms: target none), and, at the end of the window with the attack still on,
``--estops`` (20) E-STOP -> torque-off times, sent by a prober process of its own (as the operator's
browser is): from its send to the gait thread's completed torque-off write (``last_command.written_t``,
CLOCK_MONOTONIC on both sides; target p99 <= 10 ms), split at the server's handler (``submitted_t``), with
the server's and the scene process's CPU and memory.

Figures are printed, not asserted. Run: ``.venv/bin/python tests/benchmarks/bench_isolation.py
[--seconds 30] [--phases quiet,attacked,busy] [--stretch]``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from tests.benchmarks.bench_load import (  # noqa: E402 (needs the path above)
    Counts,
    calibrated_config,
    cpu_by_thread,
    cpu_s,
    milr_emulate,
    stalled_socket,
    start_gait,
    thread_policy,
    viser_viewer,
    ws_reader,
)
from tests.serve_process import free_port, start_milr_serve, wait_served  # noqa: E402

FLOOD_FRAME_BYTES = 40 * 1024 * 1024


# --- the data directory ------------------------------------------------------------------------------


def prepare_data_dir(root: Path, *, trials: int, minutes: float) -> str:
    """``trials`` small trials and one of ``minutes`` at 100 Hz with its MCAP; returns the long one's id."""
    from server.trials.store import MCAP_NAME
    from tests.trial_fixtures import make_data_dir, make_trial, trial_id, write_trial_mcap

    make_data_dir(root, trials)
    long_id = trial_id(trials + 1, name="ten-minutes")
    folder = make_trial(root, long_id, duration_s=minutes * 60.0, ticks=int(minutes * 6000))
    write_trial_mcap(folder / MCAP_NAME, seconds=minutes * 60.0, rate_hz=100.0)
    return long_id


# --- attackers ---------------------------------------------------------------------------------------


@dataclass
class Attack:
    """The attackers' threads and what they achieved."""

    stop: threading.Event = field(default_factory=threading.Event)
    threads: list[threading.Thread] = field(default_factory=list)
    floods: int = 0
    flood_closed_1009: int = 0
    csv_exports: int = 0
    csv_bytes: int = 0
    listings: int = 0
    listed: int = 0
    errors: list[str] = field(default_factory=list)

    def start(self, target: Any, *args: Any) -> None:
        t = threading.Thread(target=self._guard, args=(target, *args), daemon=True)
        t.start()
        self.threads.append(t)

    def _guard(self, target: Any, *args: Any) -> None:
        try:
            target(self, *args)
        except Exception as exc:  # a benchmark reports what failed; it does not stop the others
            self.errors.append(f"{getattr(target, '__name__', target)}: {exc!r}")

    def join(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(timeout=30)


def flood_viser_port(attack: Attack, port: int) -> None:
    """Open viser's own port and send a 40 MB frame, again and again (what the probe did)."""
    from tests.e2e.stack import VISER_SUBPROTOCOL

    chunk = bytes(1 << 20)
    while not attack.stop.is_set():
        try:
            sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        except OSError as exc:
            attack.errors.append(f"flood connect: {exc!r}")
            time.sleep(0.5)
            continue
        with contextlib.closing(sock):
            sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                          "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                          f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {VISER_SUBPROTOCOL}\r\n\r\n")
                         .encode())
            header = bytes([0x82, 0xFF]) + FLOOD_FRAME_BYTES.to_bytes(8, "big") + b"\x01\x02\x03\x04"
            sent = 0
            with contextlib.suppress(OSError):
                sock.sendall(header)
                while sent < FLOOD_FRAME_BYTES and not attack.stop.is_set():
                    sock.sendall(chunk)
                    sent += len(chunk)
            attack.floods += 1
            if sent < FLOOD_FRAME_BYTES:
                attack.flood_closed_1009 += 1  # refused before the payload was taken (from its header)


def export_csv(attack: Attack, base: str, data_dir: Path, trial: str) -> None:
    """The 10-minute trial's CSV, built anew each time (its cached copy removed first)."""
    with httpx.Client(base_url=base, timeout=120) as http:
        while not attack.stop.is_set():
            for cached in (data_dir / trial).glob("*.csv"):
                with contextlib.suppress(OSError):
                    cached.unlink()
            with http.stream("GET", f"/api/trials/{trial}/csv") as r:
                if r.status_code != 200:
                    attack.errors.append(f"csv: HTTP {r.status_code}")
                    time.sleep(1.0)
                    continue
                for piece in r.iter_bytes():
                    attack.csv_bytes += len(piece)
                    if attack.stop.is_set():
                        break
            attack.csv_exports += 1


def list_trials(attack: Attack, base: str) -> None:
    """Every trial, page after page, again and again."""
    with httpx.Client(base_url=base, timeout=60) as http:
        while not attack.stop.is_set():
            before: str | None = None
            while not attack.stop.is_set():
                r = http.get("/api/trials", params={"before": before} if before else None)
                if r.status_code != 200:
                    attack.errors.append(f"list: HTTP {r.status_code} {r.text[:100]}")
                    time.sleep(1.0)
                    break
                attack.listed += len(r.json())
                before = r.headers.get("X-Next-Before")
                if not before:
                    break
            attack.listings += 1


async def open_page(url: str, stop: asyncio.Event, errors: list[str]) -> None:
    """The console page in headless Chromium, its 3D view rendering, until ``stop``."""
    from playwright.async_api import async_playwright

    from tests.e2e.serve import CHROMIUM, CHROMIUM_ARGS

    try:
        async with async_playwright() as pw:
            browser = await pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
            page = await browser.new_page(viewport={"width": 1280, "height": 800})
            await page.goto(url)
            await stop.wait()
            await browser.close()
    except Exception as exc:
        errors.append(f"page: {exc!r}")


def renice_threads(pid: int, nice: int) -> None:
    """Every time-shared thread of ``pid`` at ``nice`` (Linux keeps a niceness per thread)."""
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, int(task.name), nice)


def busy_loops(n: int) -> list[subprocess.Popen[bytes]]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


# --- one phase ---------------------------------------------------------------------------------------


@dataclass
class Figures:
    phase: str
    nominal_hz: float = 0.0
    deadlines: int = 0
    skipped: int = 0
    p99_worst_ms: float = float("nan")
    p99_median_ms: float = float("nan")
    worst_ms: float = float("nan")
    faults: list[str] = field(default_factory=list)
    estop_ms: list[tuple[float, float]] = field(default_factory=list)
    """(sent -> submitted, submitted -> torque-off written) per E-STOP, ms."""
    server_cpu: float = float("nan")
    scene_cpu: float = float("nan")
    server_rss: float = float("nan")
    scene_rss: float = float("nan")
    scheduling: str = ""
    threads: dict[str, float] = field(default_factory=dict)
    """The server's CPU per thread over the window, % of a core."""
    notes: list[str] = field(default_factory=list)

    @property
    def run_pct(self) -> float:
        return 100.0 * (self.deadlines - self.skipped) / self.deadlines if self.deadlines else float("nan")


def viser_port_of(pid: int) -> int:
    ports = [c.laddr.port for c in psutil.Process(pid).net_connections(kind="tcp")
             if c.status == psutil.CONN_LISTEN]
    if len(ports) != 1:
        raise RuntimeError(f"the scene process listens on {ports}, not one port")
    return ports[0]


PROBE = """
import json, sys, time
import httpx
base, lease, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
out = []
with httpx.Client(base_url=base, timeout=30) as http:
    http.get("/api/health")  # the connection is open before the first sample
    for _ in range(n):
        time.sleep(0.3)
        t0 = time.monotonic()
        r = http.post("/api/estop")
        if r.status_code != 202:
            continue
        seq = r.json()["command_id"]
        for _ in range(500):
            lc = http.get("/api/state").json()["last_command"] or {}
            if lc.get("id") == seq and lc.get("written_t"):
                out.append(((lc["submitted_t"] - t0) * 1e3, (lc["written_t"] - lc["submitted_t"]) * 1e3))
                break
            time.sleep(0.01)
        http.post("/api/reset", headers={"X-Lease": lease})
        http.post("/api/run", headers={"X-Lease": lease})
print(json.dumps(out))
"""
"""The e-stop prober: a process of its own (as the operator's browser is), one connection, no clients."""


async def estop_probe(base: str, lease: str, n: int) -> list[tuple[float, float]]:
    """E-STOP -> torque-off write, ``n`` times, from a separate process at normal priority."""
    proc = await asyncio.create_subprocess_exec(sys.executable, "-c", PROBE, base, lease, str(n),
                                                stdout=asyncio.subprocess.PIPE, cwd=str(ROOT))
    out, _ = await proc.communicate()
    import json

    return [tuple(x) for x in json.loads(out or b"[]")]  # type: ignore[misc]


async def window(args: argparse.Namespace, phase: str, base: str, served_pid: int, data_dir: Path,
                 long_trial: str) -> Figures:
    figures = Figures(phase=phase)
    async with httpx.AsyncClient(base_url=base, timeout=30) as http:
        scene: dict[str, Any] = {}
        for _ in range(600):
            scene = (await http.get("/api/scene")).json()
            if scene["state"] in ("running", "off"):
                break
            await asyncio.sleep(0.2)
        if scene.get("state") not in ("running", "off"):
            raise RuntimeError(f"the 3D scene did not start: {scene}")
        scene_ps = psutil.Process(scene["pid"] or os.getpid())  # headless: this script stands in
        server_ps = psutil.Process(served_pid)
        if args.server_nice is not None:
            renice_threads(served_pid, args.server_nice)
        if args.server_fifo:
            for task in Path(f"/proc/{served_pid}/task").iterdir():
                with contextlib.suppress(OSError):
                    if (task / "comm").read_text().strip() != "milr-gait":
                        os.sched_setscheduler(int(task.name), os.SCHED_FIFO | os.SCHED_RESET_ON_FORK,
                                              os.sched_param(args.server_fifo))
        if args.scene_nice is not None:
            renice_threads(scene["pid"], args.scene_nice)
        lease = (await http.post("/api/lease", json={"name": "bench_isolation"})).json()["lease"]
        met = await start_gait(http, lease)
        if met:
            figures.notes.append(f"faults while starting (reset): {met[:2]}")
        figures.scheduling = thread_policy(served_pid, "milr-gait")

        attack = Attack()
        stop = asyncio.Event()
        tasks: list[asyncio.Task[None]] = []
        stalled: list[socket.socket] = []
        busy: list[subprocess.Popen[bytes]] = []
        page_errors: list[str] = []
        counts = Counts(ws_messages=[0] * args.clients, viser_frames=[0] * args.viewers,
                        viser_bytes=[0] * args.viewers)
        if phase == "attacked":
            port = int(base.rsplit(":", 1)[1])
            ws = base.replace("http://", "ws://")
            parts = set(args.attack.split(","))
            if "ws" in parts:
                readers = args.clients - 10
                stalled = [stalled_socket(port, "/ws") for _ in range(10)]
                tasks += [asyncio.create_task(ws_reader(f"{ws}/ws", i, counts, stop)) for i in range(readers)]
            if "viewers" in parts:
                tasks += [asyncio.create_task(viser_viewer(f"{ws}/viser", i, counts, stop))
                          for i in range(args.viewers)]
            if "page" in parts:
                tasks.append(asyncio.create_task(open_page(f"{base}/", stop, page_errors)))
            if "flood" in parts:
                vport = viser_port_of(scene["pid"])
                for _ in range(args.flooders):
                    attack.start(flood_viser_port, vport)
            if "csv" in parts:
                attack.start(export_csv, base, data_dir, long_trial)
            if "list" in parts:
                attack.start(list_trials, base)
        elif phase == "busy":
            busy = busy_loops(2)
        await asyncio.sleep(args.warmup)
        if args.clients_nice and phase == "attacked":
            # The page's Chromium is up by now and keeps its own priority (the operator's browser on the
            # robot's laptop); this script's clients stand for machines elsewhere on the lab's network.
            renice_threads(os.getpid(), args.clients_nice)

        state0 = (await http.get("/api/state")).json()
        w0, c0, s0 = time.monotonic(), cpu_s(server_ps), cpu_s(scene_ps)
        threads0 = cpu_by_thread(served_pid)
        p99: list[float] = []
        worst: list[float] = []
        faults0 = {f["code"] + f["message"] for f in state0["faults"]}
        while time.monotonic() - w0 < args.seconds:
            await asyncio.sleep(2.0)
            loop = (await http.get("/api/state")).json()["loop"]
            p99.append(float(loop["lateness_p99_ms"]))
            worst.append(float(loop["lateness_recent_max_ms"]))
        state1 = (await http.get("/api/state")).json()
        w1, c1, s1 = time.monotonic(), cpu_s(server_ps), cpu_s(scene_ps)
        threads1 = cpu_by_thread(served_pid)
        figures.threads = {k: (threads1.get(k, 0.0) - threads0.get(k, 0.0)) / (w1 - w0) * 100
                           for k in threads1}
        figures.server_rss, figures.scene_rss = server_ps.memory_info().rss, scene_ps.memory_info().rss
        figures.faults = [f"{f['code']}: {f['message']}" for f in state1["faults"]
                          if f["code"] + f["message"] not in faults0]
        if state1["safety"] != "ok" and not figures.faults:
            figures.faults.append(f"safety {state1['safety']} at the end")
        figures.nominal_hz = float(state1["loop"]["nominal_rate_hz"])
        figures.deadlines = int(state1["tick"]) - int(state0["tick"])
        figures.skipped = int(state1["loop"]["overruns"]) - int(state0["loop"]["overruns"])
        figures.p99_worst_ms, figures.p99_median_ms = max(p99), float(np.median(p99))
        figures.worst_ms = max(worst)
        figures.server_cpu = (c1 - c0) / (w1 - w0) * 100
        figures.scene_cpu = (s1 - s0) / (w1 - w0) * 100
        if args.estops and state1["safety"] == "ok":
            figures.estop_ms = await estop_probe(base, lease, args.estops)
        stop.set()
        await asyncio.gather(*tasks)
        await asyncio.to_thread(attack.join)
        for s in stalled:
            s.close()
        for p in busy:
            p.kill()
            p.wait()
        if phase == "attacked":
            figures.notes.append(
                f"attack: {attack.floods} 40 MB frames sent to viser's port ({attack.flood_closed_1009} "
                f"refused before their payload), {attack.csv_exports} CSV exports "
                f"({attack.csv_bytes / 2**20:.0f} MiB), {attack.listings} full listings ({attack.listed} "
                f"entries), {sum(counts.ws_messages)} /ws messages, {sum(counts.viser_frames)} viser frames "
                "to the viewers")
            errors = attack.errors + counts.errors + page_errors
            if errors:
                figures.notes.append(f"attack errors ({len(errors)}): {errors[:4]}")
    return figures


@contextlib.contextmanager
def console(args: argparse.Namespace, folder: Path, data_dir: Path, *, rate: float,
            baud: int | None) -> Iterator[tuple[str, int]]:
    with milr_emulate(baud=baud) as emulate:
        if args.emulator_nice is not None:
            renice_threads(emulate.proc.pid, args.emulator_nice)
        if args.emulator_fifo:
            for task in Path(f"/proc/{emulate.proc.pid}/task").iterdir():
                with contextlib.suppress(OSError):
                    if os.sched_getscheduler(int(task.name)) == os.SCHED_OTHER:
                        os.sched_setscheduler(int(task.name), os.SCHED_FIFO | os.SCHED_RESET_ON_FORK,
                                              os.sched_param(args.emulator_fifo))
        config = calibrated_config(emulate.device, folder, margin_ms=args.bus_margin_ms, retries=2, baud=baud)
        port = free_port()
        extra = [] if baud is None else ["--baud", str(baud)]
        served = start_milr_serve(["--backend", "dynamixel", "--device", emulate.device, "--port", str(port),
                                   "--deadman-s", "0", "--rate", f"{rate:g}", "--data-dir", str(data_dir),
                                   *extra, *(["--headless"] if args.headless else [])], config=config)
        try:
            yield wait_served(served, port, timeout_s=120), served.proc.pid
        finally:
            served.stop()


def run_phase(args: argparse.Namespace, phase: str, data_dir: Path, long_trial: str) -> Figures:
    stretch = phase == "stretch"
    rate, baud = (200.0, 4_000_000) if stretch else (100.0, None)
    with tempfile.TemporaryDirectory() as tmp, \
            console(args, Path(tmp), data_dir, rate=rate, baud=baud) as (base, pid):
        return asyncio.run(window(args, phase, base, pid, data_dir, long_trial))


def report(rows: list[Figures], args: argparse.Namespace) -> None:
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"bench_isolation: milr serve (scene in its own process) against milr emulate, {args.seconds:g} s "
          f"windows; machine: {os.cpu_count()} cores, shared, load average now {load}")
    head = f"  {'':30s}" + "".join(f"{r.phase:>16s}" for r in rows)
    print(head)

    def row(label: str, values: list[str]) -> None:
        print(f"  {label:30s}" + "".join(f"{v:>16s}" for v in values))

    row("loop rate (Hz nominal)", [f"{r.nominal_hz:g}" for r in rows])
    row("periods run (target 99.9 %)", [f"{r.run_pct:.2f} %" for r in rows])
    row("periods skipped", [f"{r.skipped} of {r.deadlines}" for r in rows])
    row("p99 lateness, worst 2 s (1 ms)", [f"{r.p99_worst_ms:.3f} ms" for r in rows])
    row("p99 lateness, median sample", [f"{r.p99_median_ms:.3f} ms" for r in rows])
    row("worst tick (target 10 ms)", [f"{r.worst_ms:.2f} ms" for r in rows])
    row("faults (target none)", [str(len(r.faults)) for r in rows])
    def part(r: Figures, i: int | None) -> np.ndarray:
        a = np.array(r.estop_ms).reshape(-1, 2)
        return a.sum(axis=1) if i is None else a[:, i]

    for name, i in (("E-STOP sent->torque-off", None), ("  of which sent->handler", 0),
                    ("  of which handler->torque-off", 1)):
        for pick in (50, 99):
            row(f"{name} p{pick}", [f"{np.percentile(part(r, i), pick):.2f} ms" if r.estop_ms else "-"
                                    for r in rows])
    row("E-STOP samples, max total", [f"n={len(r.estop_ms)}, {part(r, None).max():.1f} ms" if r.estop_ms
                                      else "-" for r in rows])
    row("server CPU (% of a core)", [f"{r.server_cpu:.1f} %" for r in rows])
    row("scene process CPU", [f"{r.scene_cpu:.1f} %" for r in rows])
    row("server RSS", [f"{r.server_rss / 2**20:.0f} MiB" for r in rows])
    row("scene process RSS", [f"{r.scene_rss / 2**20:.0f} MiB" for r in rows])
    for r in rows:
        print(f"  {r.phase}: gait thread {r.scheduling}; server CPU by thread: "
              + ", ".join(f"{k} {v:.1f} %" for k, v in sorted(r.threads.items(), key=lambda kv: -kv[1])))
        for f in r.faults[:3]:
            print(f"    fault: {f}")
        for n in r.notes:
            print(f"    {n}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=30.0, help="measurement window per phase, s")
    p.add_argument("--warmup", type=float, default=5.0, help="s between the attack's start and the window")
    p.add_argument("--phases", default="quiet,attacked,busy", help="comma-separated: quiet, attacked, busy")
    p.add_argument("--stretch", action="store_true", help="also 200 Hz on a 4 Mbps bus, quiet")
    p.add_argument("--clients-nice", type=int, default=0,
                   help="run this script's attackers (not the page's Chromium) at this niceness, as if they "
                        "were on other machines (0: the same priority as everything else)")
    p.add_argument("--headless", action="store_true", help="no 3D scene (a baseline; no viewer attack)")
    p.add_argument("--attack", default="ws,viewers,page,flood,csv,list",
                   help="the attack's parts, comma-separated: ws, viewers, page, flood, csv, list")
    p.add_argument("--clients", type=int, default=50, help="/ws clients in the attack (10 never read)")
    p.add_argument("--viewers", type=int, default=5)
    p.add_argument("--flooders", type=int, default=2, help="threads flooding viser's own port")
    p.add_argument("--estops", type=int, default=20, help="E-STOP samples per phase (0: none)")
    p.add_argument("--trials", type=int, default=5000)
    p.add_argument("--minutes", type=float, default=10.0, help="length of the long trial")
    p.add_argument("--bus-margin-ms", type=float, default=30.0,
                   help="[bus] timeout_margin_ms (the emulator shares the loaded cores; a U2D2 would not)")
    p.add_argument("--server-nice", type=int, default=None,
                   help="set the server's time-shared threads to this niceness (experiments)")
    p.add_argument("--server-fifo", type=int, default=0,
                   help="put the server's other threads at SCHED_FIFO P (experiments; 0: leave them)")
    p.add_argument("--emulator-nice", type=int, default=None,
                   help="set the emulator's time-shared threads to this niceness (experiments)")
    p.add_argument("--emulator-fifo", type=int, default=0,
                   help="put the emulator's time-shared threads at SCHED_FIFO P (experiments; 0: leave them)")
    p.add_argument("--scene-nice", type=int, default=None,
                   help="set the scene process's threads to this niceness (experiments)")
    args = p.parse_args()
    phases = [x.strip() for x in args.phases.split(",") if x.strip()] + (["stretch"] if args.stretch else [])
    with tempfile.TemporaryDirectory(prefix="milr-bench-trials-") as tmp:
        data_dir = Path(tmp)
        t0 = time.monotonic()
        long_trial = prepare_data_dir(data_dir, trials=args.trials, minutes=args.minutes)
        print(f"  (data directory: {args.trials} trials and a {args.minutes:g}-minute one, made in "
              f"{time.monotonic() - t0:.0f} s)", flush=True)
        rows = []
        for phase in phases:
            print(f"  phase {phase} ...", flush=True)
            rows.append(run_phase(args, phase, data_dir, long_trial))
        report(rows, args)


if __name__ == "__main__":
    main()
