"""The slew limiter and the ramp blend: one tick's move of the gait parameters toward their target.

Pure functions of numbers and ``kinematics.GaitParams`` (a per-joint G is a tuple, a number stands for
every joint); the motion planner (``server.core.motion``) calls them every tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import kinematics as kin
from server.core.bounds import PARAM_BOUNDS
from server.core.config import ControllerConfig


def per_joint(f: Callable[[float, float], float], a: Any, b: Any) -> Any:
    """``f(a, b)``, joint by joint when either is a per-joint tuple (a number stands for every joint)."""
    if not (isinstance(a, tuple) or isinstance(b, tuple)):
        return f(a, b)
    n = len(a) if isinstance(a, tuple) else len(b)
    xs = a if isinstance(a, tuple) else (a,) * n
    ys = b if isinstance(b, tuple) else (b,) * n
    return tuple(f(x, y) for x, y in zip(xs, ys, strict=True))


def _slew(cur: Any, target: Any, max_step: float) -> Any:
    """Move ``cur`` toward ``target`` by at most ``max_step`` (per joint when either is a tuple)."""
    def one(c: float, t: float) -> float:
        d = t - c
        return t if abs(d) <= max_step else c + math.copysign(max_step, d)

    return per_joint(one, cur, target)


def slew_gait(cur: kin.GaitParams, target: kin.GaitParams, *, dt: float, config: ControllerConfig,
              G_target: float | tuple[float, ...] | None = None) -> kin.GaitParams:
    """One tick of the slew limiter: every parameter with a ``slew`` in the bounds table ramps at that rate
    (A, A_H, A_V and the offset in deg/s, xi and G per second, the roll speed in deg/s^2); the name follows
    at once, and omega too (the phase accumulator keeps an omega change continuous) except that a faster
    omega waits until the ramps are done. ``G_target`` overrides the target's G (transitions).

    Why the wait: feasibility passed the old and the new parameter sets, and spool speed grows with both
    |omega| and the amplitudes. Raising omega at once while a large amplitude is still ramping down would
    pass through (new omega, old amplitude), which may be infeasible; keeping the old omega until then, or
    lowering omega at once, never exceeds either checked set.
    """
    goal = target if G_target is None else replace(target, G=G_target)
    if isinstance(cur.G, tuple) and not isinstance(goal.G, tuple):
        goal = replace(goal, G=(goal.G,) * len(cur.G))  # one G for every joint, in the per-joint shape
    ramped = {
        b.attr: _slew(getattr(cur, b.attr), getattr(goal, b.attr), getattr(config, b.slew) * b.scale * dt)
        for b in PARAM_BOUNDS.values() if b.slew is not None
    }
    # At the target (most ticks) nothing moves: keep the validated goal rather than rebuild it.
    moved = {a: v for a, v in ramped.items() if v != getattr(goal, a)}
    nxt = replace(goal, **moved) if moved else goal
    if nxt != goal and abs(target.omega) > abs(cur.omega):
        nxt = replace(nxt, omega=cur.omega)
    return nxt



BLEND_SNAP = 1e-9
"""A scaled ramp step closer than this to its goal lands on it (rad, or the unit of xi and G): a blend
c + k (x - c) with k < 1 only ever approaches x, and a gait left 1e-16 off its target never counts as
arrived (its ramp would be bounded again every tick, for good)."""


def blend(cur: Any, nxt: Any, k: float) -> Any:
    return per_joint(lambda c, x: x if abs(x - c) <= BLEND_SNAP else c + k * (x - c), cur, nxt)
