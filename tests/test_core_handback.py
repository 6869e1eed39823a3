"""A gait switched in at its highest feasible omega always gets there: the ramp bound is conservative
(with a bent rest pose or a raised G it takes the slack slope for the whole wave), and must never hold a
validated target's fade-in, or a compliant transition's hand-back, short of it for good. The planner is
ticked by hand (no thread, no clock)."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

import kinematics as kin
from server.core import motion
from server.core.bounds import default_gait
from server.core.commands import Run, SetGait
from server.core.config import ControllerConfig
from server.core.errors import Rejected
from server.core.validate import check_gait

pytestmark = pytest.mark.unit

DEG = math.pi / 180
DT = 0.01
CFG = ControllerConfig()  # the shipped speed margin and ramp time
CTX = motion.PlanContext(config=CFG, geometry=kin.RobotGeometry())


def _highest_omega(gait: kin.GaitParams) -> float:
    """The largest omega the core accepts for ``gait`` (bisection over check_gait)."""
    lo, hi = 0.01, 2.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        try:
            check_gait(replace(gait, omega=mid), geometry=CTX.geometry, speed_margin=CFG.speed_margin)
            lo = mid
        except Rejected:
            hi = mid
    return lo


def _run(plan: motion.Plan, seconds: float) -> tuple[motion.Plan, list[motion.Plan]]:
    seen = []
    for _ in range(round(seconds / DT)):
        plan, _ = motion.step(plan, DT, ctx=CTX)
        seen.append(plan)
    return plan, seen


def _running(gait: kin.GaitParams) -> motion.Plan:
    plan = motion.apply(motion.initial(gait, alpha=np.zeros(5), beta=np.zeros(5), ctx=CTX), Run(), ctx=CTX)
    return _run(plan, 5.0)[0]


def _spool_share(seen: list[motion.Plan]) -> float:
    """Fastest cable-motor speed between ticks, as a share of the 2XL430's no-load speed."""
    worst = max(float(np.abs(np.concatenate([b.cable_left - a.cable_left,
                                             b.cable_right - a.cable_right])).max())
                for a, b in itertools.pairwise(seen))
    r = CTX.geometry.pulley_radius_m
    return worst / DT / r / kin.MOTOR_MAX_SPEED_RAD_S[kin.CABLE_MOTOR_MODEL]


@pytest.mark.parametrize("mode", ["compliant", "home"])
def test_rolling_at_its_highest_omega_fades_in_fully_after_a_transition_from_compliant_undulation(
    mode: str,
) -> None:
    lu = replace(default_gait(), A=60 * DEG, xi=1.2, G=1.0)
    lu = replace(lu, omega=_highest_omega(lu))
    rolling = replace(default_gait(), name="rolling", A=60 * DEG, xi=1.2, G=0.0)
    rolling = replace(rolling, omega=_highest_omega(rolling))
    plan = motion.apply(_running(lu), SetGait(rolling, transition=mode), ctx=CTX)
    assert plan.transition is not None
    plan, seen = _run(plan, plan.transition.duration + 40.0)
    assert plan.motion == "running" and plan.eff.name == "rolling" and plan.morph_name == "sidewinding"
    assert plan.envelope == 1.0, f"the fade-in stalled at e = {plan.envelope:.3f}"
    assert plan.eff == plan.target and plan.hold_G is None, (plan.eff.G, plan.hold_G)
    # Never beyond what the servos can do (the margin may be dipped into while the bound is loose).
    assert _spool_share(seen) < 1.0


def test_sidewinding_at_its_highest_omega_fades_in_fully_from_running_rolling() -> None:
    rolling = replace(default_gait(), name="rolling", A=60 * DEG, xi=1.2, G=0.0)
    rolling = replace(rolling, omega=_highest_omega(rolling))
    side = replace(default_gait(), name="sidewinding", A_v=30 * DEG, A_h=60 * DEG, xi=1.2, G=0.0)
    side = replace(side, omega=_highest_omega(side))
    planes = kin.morphology_beta("sidewinding", 5)  # rolling runs in the sidewinding planes too
    start = motion.initial(rolling, alpha=np.zeros(5), beta=planes, ctx=CTX)
    assert start.morph_name == "sidewinding"
    plan = _run(motion.apply(start, Run(), ctx=CTX), 5.0)[0]
    plan = motion.apply(plan, SetGait(side), ctx=CTX)
    plan, seen = _run(plan, (plan.transition.duration if plan.transition else 0.0) + 40.0)
    assert plan.motion == "running" and plan.eff.name == "sidewinding"
    assert plan.envelope == 1.0, f"the fade-in stalled at e = {plan.envelope:.3f}"
    assert plan.eff == plan.target
    assert _spool_share(seen) < 1.0
