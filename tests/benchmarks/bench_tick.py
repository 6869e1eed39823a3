"""Benchmark: where the gait thread's CPU goes in one tick, phase by phase.

    .venv/bin/python tests/benchmarks/bench_tick.py [--seconds 10]

Method. The console runs without the scene on the emulator backend (the emulator in its own process,
as ``make serve`` runs it), lateral undulation at 100 Hz. Each phase of the tick is wrapped in a timer of
the gait thread's own CPU time (``time.thread_time_ns``: waiting for the bus, for the GIL or for the next
deadline is not counted), and the sums are printed per tick, with the thread's whole CPU from the kernel
beside them. The timers add a few microseconds per phase. Indented phases are parts of the one above.

This is the figure to watch when trimming the loop: the bus's wire time (about 4.2 ms a tick at 1 Mbps)
is fixed, so CPU per tick is what decides how much of the 10 ms period is left for the other threads'
GIL turns before a tick overruns.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from hardware.os_thread import thread_cpu_s, thread_named
from server.app import build
from server.core import loop as loop_module
from server.settings import load_settings
from tests.benchmarks.bench_scene import start_gait
from tests.e2e.serve import write_test_config

PHASES: tuple[tuple[str, str], ...] = (
    ("tick", "the tick: operator check, commands, plan, goal write, read"),
    ("  motion.step", "the planner: slew, feasibility ramp, gait angles, cable lengths (Eqs. 1, 2)"),
    ("  robot.command", "cable lengths -> goal ticks, one Sync Write"),
    ("    bus.write_goals", "the Sync Write (dynamixel-sdk)"),
    ("  robot.read", "every motor read back, decoded to cable lengths and loads"),
    ("    bus.read_state", "the (Fast) Sync Reads (dynamixel-sdk's packet parsing)"),
    ("  estimate_alpha", "the taut-cable estimate (Eq. 1 inverted)"),
    ("  check_tracking", "is every motor following its goal"),
    ("state", "the State snapshot"),
    ("publish", "the subscribers (telemetry, trials; no scene here)"),
)


def timed(f: Callable[..., Any], label: str, acc: Counter[str]) -> Callable[..., Any]:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = time.thread_time_ns()
        try:
            return f(*args, **kwargs)
        finally:
            acc[label] += time.thread_time_ns() - t0

    return wrapper


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=10.0, help="measurement window, s")
    args = p.parse_args()
    if args.seconds <= 0:
        p.error(f"--seconds must be > 0, got {args.seconds:g}")
    with tempfile.TemporaryDirectory() as tmp:
        settings = load_settings(config_path=write_test_config(Path(tmp)),
                                 overrides={"rate_hz": 100.0, "deadman_s": 0.0})
        console = build(settings, scene=False)
    acc: Counter[str] = Counter()
    console.start()
    try:
        start_gait(console.controller)
        loop = console.controller.loop
        robot = loop.robot
        # Wrapped on the instances the gait thread uses; the module functions where loop.py calls them.
        loop._tick = timed(loop._tick, "tick", acc)  # type: ignore[method-assign]
        loop._build_state = timed(loop._build_state, "state", acc)  # type: ignore[method-assign]
        loop._publish = timed(loop._publish, "publish", acc)
        loop._check_tracking = timed(loop._check_tracking, "  check_tracking", acc)  # type: ignore[method-assign]
        robot.command = timed(robot.command, "  robot.command", acc)
        robot.read = timed(robot.read, "  robot.read", acc)
        bus = getattr(robot, "bus", None)
        if bus is not None:
            bus.write_goals = timed(bus.write_goals, "    bus.write_goals", acc)
            bus.read_state = timed(bus.read_state, "    bus.read_state", acc)
        step, estimate = loop_module.motion.step, loop_module.kin.estimate_alpha
        loop_module.motion.step = timed(step, "  motion.step", acc)  # type: ignore[assignment]
        loop_module.kin.estimate_alpha = timed(estimate, "  estimate_alpha", acc)  # type: ignore[assignment]
        pid = os.getpid()
        tid = thread_named(pid, "milr-gait")
        time.sleep(0.5)
        acc.clear()
        s0 = console.controller.snapshot()
        cpu0, w0 = (thread_cpu_s(pid, tid)[1] if tid else 0.0), time.monotonic()
        time.sleep(args.seconds)
        s1 = console.controller.snapshot()
        cpu1, w1 = (thread_cpu_s(pid, tid)[1] if tid else 0.0), time.monotonic()
        sums = dict(acc)
    finally:
        loop_module.motion.step, loop_module.kin.estimate_alpha = step, estimate  # type: ignore[assignment]
        console.stop()
    deadlines = s1.tick - s0.tick
    ran = deadlines - (s1.loop.overruns - s0.loop.overruns)
    wall = w1 - w0
    print(f"bench_tick: lateral undulation at 100 Hz on the emulator (its own process), no scene; "
          f"{wall:.1f} s, {ran} ticks run of {deadlines} deadlines; load average {os.getloadavg()[0]:.2f}")
    if tid is not None:
        print(f"  gait thread (kernel)  {(cpu1 - cpu0) / wall * 100:5.1f} % of one core = "
              f"{(cpu1 - cpu0) / max(ran, 1) * 1e6:7.1f} us CPU a tick")
    tick_us = sums.get("tick", 0) / max(ran, 1) / 1e3
    for label, what in PHASES:
        us = sums.get(label, 0) / max(ran, 1) / 1e3
        share = f"{us / tick_us * 100:5.1f} % of the tick" if label.startswith(" ") and tick_us else " " * 18
        print(f"  {label:<21} {us:7.1f} us  {share}  {what}")


if __name__ == "__main__":
    main()
