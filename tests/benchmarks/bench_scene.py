"""Cost of the live 3D scene: draw time per frame, and its effect on the gait loop on the emulator.

    .venv/bin/python tests/benchmarks/bench_scene.py [seconds-per-phase]

Phases (each running lateral undulation at 100 Hz on the in-process emulator):
  1. no scene (baseline), 2. scene with no viewer, 3. scene + one viser client through the proxy.
Prints the gait loop's achieved rate, lateness p50/p99, overruns, process CPU, frames drawn per second
and the bytes per second one viewer receives.
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import viser

import kinematics as kin
from server.app import build
from server.core import Controller, Run
from server.core.state import LoopState
from server.scene import RobotPose, RobotView
from server.settings import load_settings
from tests.conftest import wait_until
from tests.e2e.serve import write_test_config
from tests.e2e.stack import ViserWireClient, running_stack


def draw_cost(n: int = 400) -> None:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        geom = kin.RobotGeometry()
        view = RobotView(server, geom)
        beta = np.radians(kin.MORPHOLOGIES["sidewinding"])
        times = []
        for k in range(n):
            a = np.radians(30.0) * np.sin(np.arange(5) * 1.3 - k * 0.05)
            left, right = kin.cable_lengths(a, geom)
            pose = RobotPose(alpha_cmd=a, beta_cmd=beta, alpha_meas=0.95 * a, beta_meas=beta,
                             cable_left_m=left + 0.001, cable_right_m=right, load_left=np.full(5, 10.0),
                             load_right=np.full(5, 20.0))
            t0 = time.perf_counter()
            view.draw(pose)
            times.append(time.perf_counter() - t0)
        ms = np.array(times[20:]) * 1e3
        print(f"draw (FK, body frame, cables; 10 joint rotations, root pose, cable buffer; no viewer): "
              f"p50 {np.percentile(ms, 50):.2f} ms, p99 {np.percentile(ms, 99):.2f} ms "
              f"-> {np.percentile(ms, 50) * 30 / 10:.1f} % of one core at 30 Hz")
    finally:
        server.stop()


@dataclass(frozen=True)
class Window:
    """The gait loop over one measurement window."""

    dt: float
    """Window length, s."""
    cpu_pct: float
    """Process CPU (user + system) over the window, % of one core."""
    loop: LoopState
    """The loop statistics at the end of the window."""
    lateness_p50_ms: float
    """Median over the window of the loop's lateness p50, ms."""
    lateness_p99_ms: float
    """Median over the window of the loop's lateness p99, ms."""
    overruns_per_s: float
    """Skipped periods per second during the window."""


def start_gait(c: Controller) -> None:
    """Lateral undulation, then past the start ramp (and the initial scene download)."""
    lease = c.acquire_lease("bench")
    c.submit(Run(), source="bench", lease_id=lease.lease_id)
    time.sleep(1.5)


def measure_loop(c: Controller, seconds: float) -> Window:
    proc = psutil.Process(os.getpid())
    p50s: list[float] = []
    p99s: list[float] = []
    overruns0 = c.snapshot().loop.overruns
    cpu0, t0 = proc.cpu_times(), time.monotonic()
    while time.monotonic() - t0 < seconds:
        time.sleep(0.5)
        loop = c.snapshot().loop
        p50s.append(loop.lateness_p50 * 1e3)
        p99s.append(loop.lateness_p99 * 1e3)
    dt = time.monotonic() - t0
    cpu1 = proc.cpu_times()
    loop = c.snapshot().loop
    cpu = ((cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)) / dt * 100
    return Window(dt=dt, cpu_pct=cpu, loop=loop, lateness_p50_ms=statistics.median(p50s),
                  lateness_p99_ms=statistics.median(p99s), overruns_per_s=(loop.overruns - overruns0) / dt)


def run_phase(label: str, seconds: float, *, scene: bool, viewer: bool) -> None:
    fps = rx = 0.0
    if scene:
        with running_stack() as stack:
            client = ViserWireClient(f"{stack.ws_url}/viser") if viewer else None
            try:
                if client is not None:
                    wait_until(lambda: len(stack.scene.server.get_clients()) == 1, what="the viewer")
                start_gait(stack.controller)
                frames0 = stack.scene.frames_drawn
                bytes0 = client.bytes_received if client else 0
                w = measure_loop(stack.controller, seconds)
                fps = (stack.scene.frames_drawn - frames0) / w.dt
                rx = ((client.bytes_received if client else 0) - bytes0) / w.dt
            finally:
                if client is not None:
                    client.close()
    else:
        # The same bus settings as running_stack, so only the scene differs between the phases.
        with tempfile.TemporaryDirectory() as tmp:
            settings = load_settings(config_path=write_test_config(Path(tmp)),
                                     overrides={"rate_hz": 100.0, "deadman_s": 0.0})
            console = build(settings, scene=False)
        console.start()
        try:
            start_gait(console.controller)
            w = measure_loop(console.controller, seconds)
        finally:
            console.stop()
    print(f"{label:<34} loop {w.loop.rate_hz:6.1f} Hz  lateness p50 {w.lateness_p50_ms:5.2f} ms "
          f"p99 {w.lateness_p99_ms:6.2f} ms  overruns {w.overruns_per_s:5.2f}/s  "
          f"CPU {w.cpu_pct:5.1f} %  frames {fps:5.1f}/s  viewer rx {rx / 1024:7.1f} KiB/s")


def main() -> int:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 6.0
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start")
    draw_cost()
    run_phase("no scene (baseline)", seconds, scene=False, viewer=False)
    run_phase("scene, no viewer", seconds, scene=True, viewer=False)
    run_phase("scene + 1 viewer via the proxy", seconds, scene=True, viewer=True)
    print(f"load average {os.getloadavg()[0]:.2f} at end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
