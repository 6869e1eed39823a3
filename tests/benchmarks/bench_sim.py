"""Benchmark of the physics twin (prints figures; not a pass/fail test).

1. Real-time factor of the physics stepping alone (SimRobot.read in lockstep, 10 ms of physics per call,
   an open-loop lateral-undulation wave commanded each call), on flat ground and in the post lattice, one
   core. Target: >= 5x real time (well under 2 ms of physics per 10 ms tick). mj_step alone is timed too.
2. The physics questions' tables with more cycles and several seeds, driving the real core
   (tests/test_sim_physics.py): the sidewinding planes (Q2) and G in the lattice (Q3).

    .venv/bin/python tests/benchmarks/bench_sim.py [--seconds 20] [--seeds 3] [--cycles 6]
        [--lattice-cycles 20]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import kinematics as kin
from hardware.arenas import FLAT, Arena
from hardware.config import default_config
from hardware.sim import SimRobot, require_mujoco
from tests.test_sim_physics import (
    BODY_M,
    LATTICE,
    LATTICE_OMEGA,
    SIDEWINDING,
    UNDULATION,
    Trial,
    drive,
)

TARGET_RTF = 5.0
TICK_S = 0.01


def stepping(arena: Arena, seconds: float) -> tuple[float, float, float]:
    """(real-time factor of SimRobot.read, ms of wall per 10 ms tick, real-time factor of mj_step alone)."""
    mj = require_mujoco()
    cfg = default_config()
    g = cfg.geometry
    robot = SimRobot(cfg, arena=arena, lockstep_s=TICK_S)
    robot.connect()
    gait = replace(UNDULATION, omega=0.3)
    amps = kin.gait_peak_bends(gait.name, gait, n_joints=g.n_joints)
    ticks = round(seconds / TICK_S)
    goals = []
    for k in range(ticks):
        phase = 2 * math.pi * gait.omega * k * TICK_S
        alpha, _ = kin.gait_angles(gait.name, phase, gait, n_joints=g.n_joints)
        goals.append(kin.compliant_cable_lengths(alpha, amps, 0.0, g))
    roll = np.zeros(g.n_joints)
    t0 = time.perf_counter()
    for left, right in goals:
        robot.command(left, right, roll)
        robot.read()
    wall = time.perf_counter() - t0
    model, data = robot.model, robot.data
    steps = round(seconds / model.opt.timestep)
    t0 = time.perf_counter()
    for _ in range(steps):
        mj.mj_step(model, data)
    raw = time.perf_counter() - t0
    return seconds / wall, 1e3 * wall / ticks, seconds / raw


def ensemble(label: str, runs: list[Trial]) -> str:
    """One table row: mean and spread over seeds."""
    def ms(values: list[float], fmt: str) -> str:
        m = statistics.fmean(values)
        sd = statistics.stdev(values) if len(values) > 1 else 0.0
        return f"{m:{fmt}} +- {sd:{fmt}}"

    per = [r.per_cycle_bl for r in runs]
    ang = [r.axis_deg for r in runs]
    turn = [r.heading_change_deg / r.cycles for r in runs]
    return f"{label:<32}{ms(per, '.3f'):>18}{ms(ang, '.0f'):>14}{ms(turn, '.1f'):>16}"


def timed(fn: Callable[[], Trial]) -> tuple[Trial, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="physics seconds per stepping benchmark")
    parser.add_argument("--seeds", type=int, default=3, help="seeds per question run")
    parser.add_argument("--cycles", type=float, default=6.0, help="sidewinding cycles per run")
    parser.add_argument("--lattice-cycles", type=float, default=20.0, help="lattice cycles per run")
    args = parser.parse_args()
    mj = require_mujoco()
    print(f"python {platform.python_version()}, mujoco {mj.__version__}, {os.cpu_count()} cpus, "
          f"{platform.machine()}")

    print(f"\n1. physics stepping alone ({args.seconds:g} s of physics, 2 ms steps, one core)")
    print(f"{'arena':<10}{'RTF read()':>12}{'ms / 10 ms tick':>17}{'RTF mj_step':>13}{'target':>9}")
    for name, arena in (("flat", FLAT), ("lattice", LATTICE)):
        rtf, ms_tick, raw = stepping(arena, args.seconds)
        verdict = "ok" if rtf >= TARGET_RTF else "MISSED"
        print(f"{name:<10}{rtf:>11.1f}x{ms_tick:>17.2f}{raw:>12.1f}x{f'>= {TARGET_RTF:g}x':>9}  {verdict}")

    seeds = range(args.seeds)
    print(f"\n2. sidewinding planes {{90, 0, -90, 0, 90}}, A_H 60, A_V 30, xi 1.2, {args.cycles:g} cycles, "
          f"seeds {list(seeds)} (mean +- sd), flat ground")
    print(f"{'pattern':<32}{'BL / cycle':>18}{'to axis deg':>14}{'turn deg/cycle':>16}")
    t_all = 0.0
    for label, gait in (("literal", replace(SIDEWINDING, flip_compensation=False)),
                        ("flip_compensation on", replace(SIDEWINDING, flip_compensation=True)),
                        ("planar lateral undulation", UNDULATION)):
        runs = []
        for seed in seeds:
            trial, wall = timed(lambda g=gait, s=seed: drive(g, cycles=args.cycles, seed=s))
            t_all += wall
            runs.append(trial)
        print(ensemble(label, runs) + f"   omega {runs[0].gait.omega:.3f} Hz")

    print(f"\n3. lateral undulation A 60 deg, xi 1.1, omega {LATTICE_OMEGA:g} Hz, {args.lattice_cycles:g} "
          f"cycles in the lattice (start_m {LATTICE.start_m:g}, {LATTICE.rows} x {LATTICE.columns} posts "
          f"{LATTICE.spacing_m:g} m apart, far edge {LATTICE.lattice_end_m:.3f} m), seeds {list(seeds)}")
    print(f"{'G':>5}{'through':>9}{'head x max m':>16}{'BL / cycle':>18}{'along m / cycle':>18}"
          f"{'on posts':>10}")
    for G in (0.0, 0.5, 1.0, 1.5):
        runs = []
        for seed in seeds:
            trial, wall = timed(lambda G=G, s=seed: drive(replace(UNDULATION, G=G, omega=LATTICE_OMEGA),
                                                          arena=LATTICE, cycles=args.lattice_cycles, seed=s))
            t_all += wall
            runs.append(trial)
        through = sum(r.through for r in runs)
        head = statistics.fmean(float(r.head_x.max()) for r in runs)
        per = [r.per_cycle_bl for r in runs]
        along = statistics.fmean(r.displacement.along_m / r.cycles for r in runs)
        sd = statistics.stdev(per) if len(per) > 1 else 0.0
        contact = statistics.fmean(float(r.post_contact.mean()) for r in runs)
        print(f"{G:>5.1f}{f'{through}/{len(runs)}':>9}{head:>16.3f}{statistics.fmean(per):>10.3f} +- {sd:.3f}"
              f"{along:>18.4f}{contact:>10.0%}")
    print(f"\n(question runs: {t_all:.0f} s wall; body length {BODY_M:g} m)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
