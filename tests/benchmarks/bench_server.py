"""Benchmark: the gait loop under WebSocket load, server CPU, and command-to-bus latency.

Method. ``milr serve --headless`` runs as a subprocess exactly as a user starts it: the emulator in
its own child process (the default backend, as a U2D2 would be), paced at 1 Mbps, the loop at 100 Hz.
This script connects 10 WebSocket clients (one reads only every 0.5 s), runs lateral undulation, and then:

- loop figures: the server's own statistics from ``/api/state`` (``loop``: achieved rate and
  lateness p50/p99 over the last 1000 ticks, max since start, skipped periods);
- CPU: psutil on the server process (user+system time over wall time, one core = 100 %), and on its
  emulator child apart (on hardware the servos cost no host CPU);
- command latency: for each ``PATCH /api/gait`` the client notes time.monotonic() just before
  sending; the controller stamps ``last_command.written_t`` with time.monotonic() right after the
  first goal-position Sync Write that carries the change. CLOCK_MONOTONIC is system-wide on
  Linux, so the two are comparable across processes. The stamp is read from the WS stream.
- oversize input (after the main window, gait still running): 10 MB and 50 MB ``PUT
  /api/morphology`` bodies (sent by the client until the server's 413, answered from the headers, ends
  the connection) and 16 MB ``/ws`` frames (refused from the frame header, close 1009), all at once; the
  loop's skipped periods during that burst against a control window as long just after it, summed over
  ``--bursts`` (5) bursts (target: oversize input costs the loop no tick), then one more burst with an
  e-stop sent meanwhile, and its answer and wire times. Each burst is also sent to a decoy process
  (``decoy_server.py``: uvicorn with the same limits, no robot) while the loop's skipped periods are
  counted: that is what the same bytes cost the loop when none of their handling is the server's.

- recording (``--recording``, instead of the windows above): the same server, gait and clients, in
  alternating windows of ``--recording-seconds`` (default 12 s, so the loop's last-1000-tick statistics
  cover one window only) without and with a trial recording (``POST /api/trials``, stopped between
  windows and given 2 s to compute its report); loop rate, p99 lateness and skipped periods per window,
  their means per side and the ratio with/without (target: within noise, the ratio ~1).

Figures are printed, not asserted (targets: rate >= 99.5 % of nominal, p99 lateness <= 2 ms,
CPU < 30 % of one core, command latency p95 < 20 ms).

- the twin (``--backend sim``): the same windows with the MuJoCo twin in real time instead of the
  emulator (no bus, so no baseline; the physics runs inside the server process, on the gait thread).

Run: ``.venv/bin/python tests/benchmarks/bench_server.py [--seconds 20] [--commands 60] [--backend sim]``,
``... bench_server.py --recording [--rounds 2] [--recording-seconds 12]``
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import psutil
import websockets

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from tests.serve_process import ServeProcess, free_port, start_milr_serve  # noqa: E402 (needs the path above)


def start_server(port: int, rate: float, backend: str = "emulator") -> ServeProcess:
    tmp = Path(tempfile.mkdtemp())
    cfg = tmp / "robot.toml"
    # 1 Mbps, paced emulator. The emulated servos share the server process and a noisy 2-core
    # machine, so (as in the tests) their replies get a wider timeout than a real bus needs.
    cfg.write_text("[bus]\ntimeout_margin_ms = 30.0\nretries = 2\n")
    args = ["--headless", "--port", str(port), "--rate", str(rate), "--deadman-s", "0",
            "--data-dir", str(tmp / "trials"), "--backend", backend]
    return start_milr_serve(args, config=cfg)


async def recording_windows(http: httpx.AsyncClient, hdr: dict[str, str], *, seconds: float,
                            rounds: int) -> dict[str, list[dict[str, float]]]:
    """Alternating windows without and with a trial recording; the loop's figures at each window's end."""
    out: dict[str, list[dict[str, float]]] = {"without": [], "with": []}
    for k in range(rounds):
        for side in ("without", "with"):
            if side == "with":
                r = await http.post("/api/trials", json={"name": f"bench {k}"}, headers=hdr)
                if r.status_code != 201:
                    raise SystemExit(f"could not start a recording: {r.status_code} {r.text}")
            before = (await http.get("/api/state")).json()["loop"]
            await asyncio.sleep(seconds)
            loop = (await http.get("/api/state")).json()["loop"]
            figures = {"rate_hz": loop["rate_hz"], "p99_ms": loop["lateness_p99_ms"],
                       "skipped": loop["overruns"] - before["overruns"], "dropped": 0.0}
            if side == "with":
                r = await http.post("/api/trials/current/stop", headers=hdr, timeout=60)
                figures["dropped"] = float(r.json()["dropped"]) if r.status_code == 200 else float("nan")
                await asyncio.sleep(2.0)  # the report is computed at stop: settle before the next window
            out[side].append(figures)
    return out


async def recording_run(http: httpx.AsyncClient, hdr: dict[str, str], args: argparse.Namespace) -> None:
    windows = await recording_windows(http, hdr, seconds=args.recording_seconds, rounds=args.rounds)
    final = (await http.get("/api/state")).json()
    nominal = final["loop"]["nominal_rate_hz"]
    load = os.getloadavg()
    print(f"bench_server --recording: milr serve --headless, emulator paced at 1 Mbps, {nominal:g} Hz loop, "
          f"{args.clients} WS clients; machine: {os.cpu_count()} cores, shared, load average "
          f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print_recording(windows, seconds=args.recording_seconds, nominal=nominal)
    if final["mode"] != "running":
        print(f"  NOTE: mode at end {final['mode']}; faults {final['faults']}")


def print_recording(windows: dict[str, list[dict[str, float]]], *, seconds: float, nominal: float) -> None:
    print(f"  recording on/off, alternating {seconds:g} s windows ({len(windows['with'])} of each):")
    means: dict[str, dict[str, float]] = {}
    for side in ("without", "with"):
        rows = windows[side]
        for i, w in enumerate(rows):
            print(f"    {side:7s} #{i}: rate {w['rate_hz']:7.2f} Hz  p99 {w['p99_ms']:6.3f} ms  skipped "
                  f"{w['skipped']:3.0f}" + (f"  dropped {w['dropped']:.0f}" if side == "with" else ""))
        means[side] = {k: float(np.mean([w[k] for w in rows])) for k in ("rate_hz", "p99_ms", "skipped")}
    off, on = means["without"], means["with"]
    print(f"    mean without: rate {off['rate_hz']:7.2f} Hz ({off['rate_hz'] / nominal * 100:6.2f} %)  "
          f"p99 {off['p99_ms']:6.3f} ms  skipped {off['skipped']:.1f}")
    print(f"    mean with:    rate {on['rate_hz']:7.2f} Hz ({on['rate_hz'] / nominal * 100:6.2f} %)  "
          f"p99 {on['p99_ms']:6.3f} ms  skipped {on['skipped']:.1f}")
    print(f"    ratio with/without: rate {on['rate_hz'] / off['rate_hz']:.4f}  "
          f"p99 {on['p99_ms'] / off['p99_ms']:.3f}")


async def ws_client(url: str, *, delay_s: float, counts: list[int], idx: int, stop: asyncio.Event,
                    commands: dict[int, float] | None = None) -> None:
    async with websockets.connect(url, max_size=2**22) as ws:
        while not stop.is_set():
            try:
                msg = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except TimeoutError:
                continue
            counts[idx] += 1
            if commands is not None:
                lc = json.loads(msg).get("last_command")
                if lc and lc.get("written_t") is not None:
                    commands.setdefault(lc["id"], lc["written_t"])
            if delay_s:
                await asyncio.sleep(delay_s)


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds per thread group of the server: the gait thread (named milr-gait), the main
    thread (uvicorn's event loop) and everything else (the trial recorder, pools; the emulator is a child)."""
    out = {"gait thread (host bus I/O + kinematics)": 0.0, "event loop (HTTP, WS)": 0.0,
           "other (pools, recorder, ...)": 0.0}
    tick = os.sysconf("SC_CLK_TCK")
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            comm = (task / "comm").read_text().strip()
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        secs = (int(fields[11]) + int(fields[12])) / tick
        if comm == "milr-gait":
            out["gait thread (host bus I/O + kinematics)"] += secs
        elif task.name == str(pid):
            out["event loop (HTTP, WS)"] += secs
        else:
            out["other (pools, recorder, ...)"] += secs
    return out


def bus_io_baseline(n: int = 300) -> tuple[float, float]:
    """Time robot.command + robot.read on the paced emulator in this process, without any server."""
    from hardware.config import config_from_dict
    from hardware.factory import make_robot

    cfg = config_from_dict({"bus": {"timeout_margin_ms": 30.0, "retries": 2}})
    robot = make_robot(backend="emulator", config=cfg)
    robot.connect()
    try:
        m = robot.read()
        left, right = np.asarray(m.cable_left_m), np.asarray(m.cable_right_m)
        times = []
        for _ in range(n):
            t0 = time.monotonic()
            robot.command(left, right, np.zeros(robot.n_joints))
            robot.read()
            times.append(time.monotonic() - t0)
            time.sleep(0.004)
    finally:
        robot.close()
    p50, p99 = np.percentile(times, [50, 99]) * 1e3
    return float(p50), float(p99)


async def oversize_put(port: int, size: int) -> str:
    """Send a ``size``-byte PUT /api/morphology (headers, then the body in 1 MiB writes); the outcome."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    sent = 0
    try:
        writer.write(f"PUT /api/morphology HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: "
                     f"application/json\r\nContent-Length: {size}\r\n\r\n".encode())
        chunk = b"[" * (1 << 20)
        while sent < size:
            writer.write(chunk[: size - sent])
            sent += min(len(chunk), size - sent)
            await writer.drain()
    except (ConnectionError, OSError):
        pass  # the server answered and closed: the rest was never read
    try:
        status = (await asyncio.wait_for(reader.readline(), 5.0)).decode().strip()
    except (TimeoutError, ConnectionError, OSError):
        status = "(no answer read)"
    writer.close()
    return f"{size // 10**6} MB: {status or '(closed)'} after {sent / 1e6:.1f} MB sent"


async def oversize_frame(url: str, size: int) -> str:
    """Send one ``size``-byte text frame on /ws; the close code the server gave."""
    try:
        async with websockets.connect(url, max_size=None, open_timeout=5) as ws:
            await ws.send("x" * size)
            while True:
                await asyncio.wait_for(ws.recv(), 10.0)
    except websockets.ConnectionClosed as exc:
        return f"{size // 2**20} MiB frame: close {exc.rcvd.code if exc.rcvd else None}"
    except (TimeoutError, OSError) as exc:
        return f"{size // 2**20} MiB frame: {exc!r}"


async def _oversize_burst(port: int) -> list[str]:
    url = f"ws://127.0.0.1:{port}/ws"
    sizes = (10 * 10**6, 50 * 10**6, 10 * 10**6, 50 * 10**6, 10 * 10**6)
    tasks = [asyncio.create_task(oversize_put(port, n)) for n in sizes]
    tasks += [asyncio.create_task(oversize_frame(url, 16 * 2**20)) for _ in range(3)]
    return list(await asyncio.gather(*tasks))


async def oversize_window(http: httpx.AsyncClient, port: int, hdr: dict[str, str], *,
                          bursts: int, decoy_port: int | None = None) -> dict[str, object]:
    """Oversize bodies and frames against the running gait: the periods the loop skips during each of
    ``bursts`` bursts against a control window of the same length 1 s after each (no e-stop in either:
    an e-stop's own torque-off and read-back are not the input's cost), and during the same burst sent
    to the decoy (``decoy_server.py``: the machine's share), then one more burst with an e-stop sent
    meanwhile for its latency."""
    await http.post("/api/reset", headers=hdr)
    await http.post("/api/run", headers=hdr)
    await asyncio.sleep(3.0)  # the gait back at full amplitude after the e-stop series
    per_burst: list[tuple[float, int, int, int]] = []
    outcomes: list[str] = []
    first = (await http.get("/api/state")).json()["loop"]
    for _ in range(bursts):
        start = (await http.get("/api/state")).json()["loop"]
        t0 = time.monotonic()
        outcomes = await _oversize_burst(port)
        burst_s = time.monotonic() - t0
        after = (await http.get("/api/state")).json()["loop"]
        await asyncio.sleep(1.0)
        control0 = (await http.get("/api/state")).json()["loop"]
        await asyncio.sleep(burst_s)
        control1 = (await http.get("/api/state")).json()["loop"]
        decoy = -1
        if decoy_port is not None:
            await asyncio.sleep(1.0)
            decoy0 = (await http.get("/api/state")).json()["loop"]
            await _oversize_burst(decoy_port)
            decoy = (await http.get("/api/state")).json()["loop"]["overruns"] - decoy0["overruns"]
        per_burst.append((burst_s, after["overruns"] - start["overruns"],
                          control1["overruns"] - control0["overruns"], decoy))
    last = (await http.get("/api/state")).json()["loop"]
    # The e-stop during one more burst.
    second = asyncio.create_task(_oversize_burst(port))
    await asyncio.sleep(0.5)  # the bodies are streaming in
    t1 = time.monotonic()
    r = await http.post("/api/estop")
    answer_ms = (time.monotonic() - t1) * 1e3
    await second
    await asyncio.sleep(1.0)
    state = (await http.get("/api/state")).json()
    lc = state["last_command"] or {}
    wire_ms = (lc["written_t"] - t1) * 1e3 if lc.get("kind") == "EStop" and lc.get("written_t") else None
    return {"per_burst": per_burst, "max_before": first["lateness_max_ms"],
            "max_after": last["lateness_max_ms"], "estop_status": r.status_code, "answer_ms": answer_ms,
            "wire_ms": wire_ms, "outcomes": outcomes, "mode": state["mode"]}


async def estop_series(http: httpx.AsyncClient, hdr: dict[str, str], n: int) -> list[tuple[float, float]]:
    """E-stop -> torque-off write latencies, ms: POST /api/estop while running, read the EStop's
    ``last_command`` stamps, reset, run, repeat. Each sample is (sent -> submitted by the handler,
    submitted -> torque-off written): the server's HTTP share and the gait thread's share."""
    out: list[tuple[float, float]] = []
    for _ in range(n):
        await asyncio.sleep(0.3)  # a fresh tick phase each time
        t0 = time.monotonic()
        r = await http.post("/api/estop")
        if r.status_code != 202:
            continue
        seq = r.json()["command_id"]
        for _ in range(100):
            lc = (await http.get("/api/state")).json()["last_command"] or {}
            if lc.get("id") == seq and lc.get("written_t"):
                sub = lc["submitted_t"]
                out.append(((sub - t0) * 1e3, (lc["written_t"] - sub) * 1e3))
                break
            await asyncio.sleep(0.01)
        await http.post("/api/reset", headers=hdr)
        await http.post("/api/run", headers=hdr)
    return out


async def run(args: argparse.Namespace) -> None:
    io = bus_io_baseline() if args.baseline and not args.recording and args.backend == "emulator" else None
    port = free_port()
    served = start_server(port, args.rate, args.backend)
    decoy_port = free_port() if args.oversize and args.decoy else None
    decoy_script = str(Path(__file__).with_name("decoy_server.py"))
    decoy = None if decoy_port is None else subprocess.Popen([sys.executable, decoy_script, str(decoy_port)])
    if args.nice:
        os.nice(args.nice)  # only this process (the clients): the server and its emulator started before
    proc, lines = served.proc, served.output
    base = f"http://127.0.0.1:{port}"
    try:
        async with httpx.AsyncClient(base_url=base, timeout=5) as http:
            for _ in range(300):
                try:
                    if (await http.get("/api/health")).status_code == 200:
                        break
                except httpx.TransportError:
                    pass
                await asyncio.sleep(0.1)
            else:
                raise SystemExit("server did not start:\n" + "\n".join(lines))
            ps = psutil.Process(proc.pid)
            lease = (await http.post("/api/lease", json={"name": "bench"})).json()["lease"]
            hdr = {"X-Lease": lease}
            await http.put("/api/gait", json={"name": "lateral_undulation", "A_deg": 30, "omega_hz": 0.2},
                           headers=hdr)
            await http.post("/api/run", headers=hdr)

            stop = asyncio.Event()
            counts = [0] * args.clients
            written: dict[int, float] = {}
            url = f"ws://127.0.0.1:{port}/ws"
            tasks = [asyncio.create_task(ws_client(url, delay_s=0.5 if i == 0 else 0.0, counts=counts, idx=i,
                                                   stop=stop, commands=written if i == 1 else None))
                     for i in range(args.clients)]
            await asyncio.sleep(3.0)  # settle: ramp done, clients connected
            if args.recording:
                await recording_run(http, hdr, args)
                stop.set()
                await asyncio.gather(*tasks, return_exceptions=True)
                return
            before = (await http.get("/api/state")).json()["loop"]
            cpu0 = ps.cpu_times()
            kids = ps.children(recursive=True)
            kids0 = [k.cpu_times() for k in kids]
            threads0 = thread_cpu(proc.pid)
            wall0 = time.monotonic()
            counts0 = list(counts)

            # Commands spread over the measurement window.
            sent: dict[int, float] = {}
            faults: list[str] = []
            n = args.commands
            gap = args.seconds / max(n, 1)
            for k in range(n):
                a = 25.0 if k % 2 else 35.0
                t0 = time.monotonic()
                r = await http.patch("/api/gait", json={"A_deg": a}, headers=hdr)
                if r.status_code != 202:
                    st = (await http.get("/api/state")).json()
                    faults.append(f"{st['mode']}: {st['faults']}")
                    if st["mode"] == "fault":  # recover and go on; the fault is reported below
                        await http.post("/api/reset", headers=hdr)
                        await http.post("/api/run", headers=hdr)
                    continue
                sent[r.json()["command_id"]] = t0
                await asyncio.sleep(gap)
            await asyncio.sleep(max(0.0, args.seconds - n * gap) + 0.5)

            wall = time.monotonic() - wall0
            cpu1 = ps.cpu_times()
            kids1 = [k.cpu_times() for k in kids]
            threads1 = thread_cpu(proc.pid)
            state = (await http.get("/api/state")).json()
            loop = state["loop"]
            received = [c - c0 for c, c0 in zip(counts, counts0, strict=True)]
            estops = await estop_series(http, hdr, args.estops)
            oversize = (await oversize_window(http, port, hdr, bursts=args.bursts, decoy_port=decoy_port)
                        if args.oversize else None)
            stop.set()
            await asyncio.gather(*tasks, return_exceptions=True)
    finally:
        served.stop(sig=signal.SIGINT, timeout_s=20.0)
        if decoy is not None:
            decoy.terminate()
            decoy.wait(timeout=10)

    load = os.getloadavg()
    cpu = (cpu1.user - cpu0.user + cpu1.system - cpu0.system) / wall * 100.0
    emu_cpu = sum(b.user - a.user + b.system - a.system
                  for a, b in zip(kids0, kids1, strict=True)) / wall * 100.0
    lat = np.array([(written[i] - t0) * 1e3 for i, t0 in sent.items() if i in written])
    overruns = loop["overruns"] - before["overruns"]
    nominal = loop["nominal_rate_hz"]
    robot = ("the MuJoCo twin in real time, in the server's process" if args.backend == "sim" else
             f"emulator in {len(kids)} child process(es) paced at 1 Mbps")
    print(f"bench_server: milr serve --headless, {robot}, "
          f"clients at niceness {os.nice(0)}, "
          f"{nominal:g} Hz loop, {args.clients} WS clients (1 slow, reads every 0.5 s), "
          f"{wall:.1f} s window; machine: {os.cpu_count()} cores, shared, load average "
          f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if io is not None:
        print(f"  baseline: bus I/O alone per tick (write + read, same emulator, no server) "
              f"p50 {io[0]:.2f} ms  p99 {io[1]:.2f} ms  -> at most {1000 / io[0]:.0f} Hz at p50")
    share = loop["rate_hz"] / nominal * 100
    print(f"  loop rate          {loop['rate_hz']:8.2f} Hz  ({share:6.2f} % of nominal; target >= 99.5 %)")
    print(f"  lateness p50       {loop['lateness_p50_ms']:8.3f} ms")
    print(f"  lateness p99       {loop['lateness_p99_ms']:8.3f} ms  (target <= 2 ms)")
    print(f"  lateness max       {loop['lateness_max_ms']:8.3f} ms  (since server start)")
    print(f"  skipped periods    {overruns:8d}     (in the window)")
    print(f"  server CPU         {cpu:8.1f} %  of one core (target < 30 %; the emulator child apart)")
    print(f"  emulator child CPU {emu_cpu:8.1f} %  of one core (the servos' stand-in)")
    split = {name: (threads1.get(name, 0.0) - threads0.get(name, 0.0)) / wall * 100 for name in threads1}
    ranked = sorted(split.items(), key=lambda kv: -kv[1])
    print("    by thread: " + ", ".join(f"{k} {v:.1f} %" for k, v in ranked))
    if lat.size:
        p50, p95 = np.percentile(lat, [50, 95])
        print(f"  PATCH->bus latency p50 {p50:6.2f} ms  p95 {p95:6.2f} ms  max {lat.max():6.2f} ms  "
              f"(n={lat.size}/{len(sent)}; target p95 < 20 ms)")
    else:
        print("  PATCH->bus latency: no command stamps seen")
    if estops:
        parts = np.array(estops)
        total = parts.sum(axis=1)
        e50, e99 = np.percentile(total, [50, 99])
        print(f"  E-STOP->torque-off write p50 {e50:6.2f} ms  p99 {e99:6.2f} ms  max {total.max():6.2f} ms  "
              f"(n={len(total)}/{args.estops}, while running; target p99 <= 15 ms)")
        for name, col in (("sent->handler", parts[:, 0]), ("handler->wire", parts[:, 1])):
            q50, q99 = np.percentile(col, [50, 99])
            print(f"    {name:14s} p50 {q50:6.2f} ms  p99 {q99:6.2f} ms  max {col.max():6.2f} ms")
    fast = received[1:]
    print(f"  WS msgs/s: fast clients {min(fast) / wall:.1f}..{max(fast) / wall:.1f}, slow client "
          f"{received[0] / wall:.1f} (stream rate 20 Hz)")
    if oversize is not None:
        print("  oversize input (gait running): 3 x 10 MB and 2 x 50 MB PUT /api/morphology, 3 x 16 MiB /ws "
              "frames at once")
        for line in oversize["outcomes"]:  # type: ignore[attr-defined]
            print(f"    {line}")
        per_burst: list[tuple[float, int, int, int]] = oversize["per_burst"]  # type: ignore[assignment]
        during = sum(b[1] for b in per_burst)
        control = sum(b[2] for b in per_burst)
        print(f"    skipped periods during {len(per_burst)} bursts of {min(b[0] for b in per_burst):.2f}-"
              f"{max(b[0] for b in per_burst):.2f} s: {during} ({', '.join(str(b[1]) for b in per_burst)}) "
              f"against {control} in control windows as long (target: no more); lateness max since start "
              f"{oversize['max_before']:.3f} -> {oversize['max_after']:.3f} ms")
        if all(b[3] >= 0 for b in per_burst):
            skips = sum(b[3] for b in per_burst)
            print(f"    the same bursts sent to a decoy process (same uvicorn limits, no robot): {skips} "
                  f"skipped ({', '.join(str(b[3]) for b in per_burst)}): the machine's share, which no "
                  f"handling in the server can save")
            # The literal figure mixes the server's handling with the machine's cost of moving the bytes;
            # the decoy takes the same bytes in another process, so the excess over it is the server's own.
            print(f"    the console's own cost: {max(0, during - skips)} tick(s) beyond the decoy's "
                  f"(target 0; {'ok' if during <= skips else 'MISSED'})")
        wire = oversize["wire_ms"]
        shown = f"{wire:.1f} ms" if isinstance(wire, float) else "not stamped"
        print(f"    one more burst with an e-stop: answered {oversize['estop_status']} in "
              f"{oversize['answer_ms']:.1f} ms; torque-off on the wire {shown} after sending; "
              f"mode then {oversize['mode']}")
    if faults or state["mode"] != "running":
        print(f"  NOTE: {len(faults)} PATCH(es) refused by a fault (reset, continued): {faults[:3]}")
        print(f"  NOTE: mode at end {state['mode']}; faults {state['faults']}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--commands", type=int, default=60)
    p.add_argument("--estops", type=int, default=40, help="e-stop latency samples (0: none)")
    p.add_argument("--clients", type=int, default=10)
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--no-oversize", dest="oversize", action="store_false",
                   help="skip the oversize-input window after the main one")
    p.add_argument("--bursts", type=int, default=5, help="oversize bursts, each against its control window")
    p.add_argument("--no-decoy", dest="decoy", action="store_false",
                   help="skip sending each burst to the decoy process too (decoy_server.py)")
    p.add_argument("--no-baseline", dest="baseline", action="store_false",
                   help="skip timing the bus I/O alone before the server run")
    p.add_argument("--nice", type=int, default=0,
                   help="lower this script's priority by N once the server runs (as if the clients and the "
                        "oversize sender were on other machines); 0 keeps it equal")
    p.add_argument("--backend", choices=("emulator", "sim"), default="emulator",
                   help="the robot behind the server: the paced emulator (default) or the MuJoCo twin in "
                        "real time (its physics then runs on the gait thread, in the server's CPU)")
    p.add_argument("--recording", action="store_true",
                   help="compare the loop without and with a trial recording (instead of the main windows)")
    p.add_argument("--recording-seconds", type=float, default=12.0, help="length of each recording window, s")
    p.add_argument("--rounds", type=int, default=2, help="pairs of windows (without, with) for --recording")
    args = p.parse_args()
    if args.bursts < 1:
        p.error(f"--bursts must be >= 1, got {args.bursts}")
    asyncio.run(run(args))


if __name__ == "__main__":
    main()
