"""Benchmark of the kinematics hot paths (prints figures; not a pass/fail test).

One gait tick for N = 5 (gait phase -> compliant cable lengths -> forward kinematics), as the controller's
gait thread runs it, timed per call (p50/p99). Then 10,000 configurations in one vectorised call.
Targets from the issue: one tick < 50 us, 10,000 configurations < 50 ms.

    .venv/bin/python tests/benchmarks/bench_kinematics.py [--ticks 20000]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from kinematics import (
    GaitParams,
    RobotGeometry,
    body_frame,
    compliant_cable_lengths,
    forward_kinematics,
    gait_amplitudes,
    gait_angles,
    plan_transition,
)

TICK_TARGET_US = 50.0
BATCH_TARGET_MS = 50.0


def _percentiles_us(samples_ns: list[int]) -> tuple[float, float, float]:
    arr = np.asarray(samples_ns, dtype=np.float64) / 1e3
    return float(np.percentile(arr, 50)), float(np.percentile(arr, 99)), float(arr.max())


def _time_calls(fn, n: int) -> list[int]:  # type: ignore[no-untyped-def]
    for _ in range(min(500, n)):
        fn()
    out = []
    clock = time.perf_counter_ns
    for _ in range(n):
        t0 = clock()
        fn()
        out.append(clock() - t0)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=20000, help="timed single ticks per gait")
    parser.add_argument("--batch", type=int, default=10000, help="configurations in the vectorised call")
    args = parser.parse_args()

    geometry = RobotGeometry()
    params = GaitParams(G=1.0)
    print(
        f"machine: {platform.machine()} {platform.processor() or ''} cpus={os.cpu_count()} "
        f"python {platform.python_version()} numpy {np.__version__}"
    )
    print(f"load average: {', '.join(f'{x:.2f}' for x in os.getloadavg())}  (shared box: figures are noisy)")
    print()
    print(f"one tick, N = {geometry.n_joints}: gait_angles -> compliant_cable_lengths -> forward_kinematics")
    print(f"{'gait':<20} {'p50 us':>8} {'p99 us':>8} {'max us':>9}   target p50 < {TICK_TARGET_US:.0f} us")
    for gait in ("lateral_undulation", "sidewinding", "rolling", "twisting"):
        amps = gait_amplitudes(gait, params, n_joints=geometry.n_joints)
        state = {"phase": 0.0}

        def tick(gait: str = gait, amps: np.ndarray = amps, state: dict[str, float] = state) -> None:
            state["phase"] += 2 * math.pi * params.omega * 0.01
            alpha, beta = gait_angles(gait, state["phase"], params, roll_angle=state["phase"])
            compliant_cable_lengths(alpha, amps, params.G, geometry)
            forward_kinematics(alpha, beta, geometry)

        p50, p99, mx = _percentiles_us(_time_calls(tick, args.ticks))
        verdict = "ok" if p50 < TICK_TARGET_US else "OVER"
        print(f"{gait:<20} {p50:8.1f} {p99:8.1f} {mx:9.1f}   {verdict}")

    alpha0, beta0 = gait_angles("sidewinding", 0.4, params)
    frames0 = forward_kinematics(alpha0, beta0, geometry)
    stages = {
        "forward_kinematics (float path)": lambda: forward_kinematics(alpha0, beta0, geometry),
        "forward_kinematics (numpy batch of 1)": lambda: forward_kinematics(
            alpha0[None], beta0[None], geometry
        ),
        "body_frame (display, <= 60 Hz)": lambda: body_frame(frames0, geometry=geometry),
        "plan_transition": lambda: plan_transition(alpha0, beta0, np.zeros(5)),
    }
    print()
    print(f"{'single-call stage':<40} {'p50 us':>8} {'p99 us':>8}")
    results = {}
    for name, fn in stages.items():
        p50, p99, _ = _percentiles_us(_time_calls(fn, max(2000, args.ticks // 5)))
        results[name] = p50
        print(f"{name:<40} {p50:8.1f} {p99:8.1f}")
    ratio = results["forward_kinematics (numpy batch of 1)"] / results["forward_kinematics (float path)"]
    print(f"float path vs numpy path for one configuration: {ratio:.1f}x faster")

    n = args.batch
    phases = np.linspace(0.0, 2 * math.pi * 50, n)
    amps = gait_amplitudes("sidewinding", params)

    def batch() -> None:
        alpha, beta = gait_angles("sidewinding", phases, params)
        compliant_cable_lengths(alpha, amps, params.G, geometry)
        forward_kinematics(alpha, beta, geometry)

    runs = []
    for _ in range(3):
        batch()
    for _ in range(15):
        t0 = time.perf_counter_ns()
        batch()
        runs.append((time.perf_counter_ns() - t0) / 1e6)
    best, med = min(runs), float(np.median(runs))
    verdict = "ok" if med < BATCH_TARGET_MS else "OVER"
    print()
    print(f"{n} configurations in one vectorised call (gait -> cables -> FK, shape ({n}, 6, 4, 4)):")
    print(
        f"  median {med:.1f} ms, best {best:.1f} ms over {len(runs)} runs"
        f"   target < {BATCH_TARGET_MS:.0f} ms  {verdict}"
    )
    print(f"  = {med * 1e3 / n:.2f} us per configuration")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
