"""Every commanded trajectory is feasible by construction: over random gaits and parameter changes, the
spool and roll speeds that the planner commands, finite-differenced over its ticks, never exceed the
speed margin x the motors' no-load speed. The planner is ticked by hand (no thread, no clock)."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import kinematics as kin
from server.core import motion
from server.core.bounds import default_gait
from server.core.commands import PatchGait, Run, Stop
from server.core.config import ControllerConfig
from server.core.errors import Rejected
from server.core.validate import check_gait

pytestmark = pytest.mark.unit

DEG = math.pi / 180
DT = 0.01
MARGIN = 0.5
GEOMETRY = kin.RobotGeometry()
CTX = motion.PlanContext(config=ControllerConfig(speed_margin=MARGIN, ramp_s=0.3), geometry=GEOMETRY)
# The derivation is exact for the sensitivities, but the wave's own peak is sampled at 2048 phases and a
# finite difference over 10 ms sees the chord, not the tangent: allow 1 %.
TOL = 1.01


def _spool_speed(a: motion.Plan, b: motion.Plan) -> float:
    """Fastest cable-motor shaft speed between two ticks, rad/s."""
    dl = np.concatenate([b.cable_left - a.cable_left, b.cable_right - a.cable_right])
    return float(np.abs(dl).max() / DT / GEOMETRY.pulley_radius_m)


gaits = st.fixed_dictionaries({
    "A": st.floats(0.0, 60.0), "xi": st.floats(0.2, 2.0), "omega": st.floats(-0.2, 0.2),
    "G": st.floats(0.0, 1.5), "offset": st.floats(-10.0, 10.0),
})


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(start=gaits, change=gaits)
def test_ramps_never_ask_a_spool_for_more_than_the_margin(
    start: dict[str, float], change: dict[str, float]
) -> None:
    first = replace(default_gait(), A=start["A"] * DEG, xi=start["xi"], omega=start["omega"], G=start["G"],
                    offset=max(-70 + start["A"], min(70 - start["A"], start["offset"])) * DEG)
    second = replace(first, A=change["A"] * DEG, G=change["G"], xi=change["xi"],
                     offset=max(-70 + change["A"], min(70 - change["A"], change["offset"])) * DEG)
    for g in (first, second):
        try:
            check_gait(g, geometry=GEOMETRY, speed_margin=MARGIN)
        except Rejected:
            return  # the core refuses an infeasible gait outright; only accepted ones are ramped
    plan = motion.initial(first, alpha=np.zeros(5), beta=np.zeros(5), ctx=CTX)
    plan = motion.apply(plan, Run(), ctx=CTX)
    seen = [plan]
    for k in range(900):
        if k == 300:
            changes = tuple((a, getattr(second, a)) for a in ("A", "G", "xi", "offset"))
            plan = motion.apply(plan, PatchGait(changes), ctx=CTX)
        if k == 600:
            plan = motion.apply(plan, Stop(), ctx=CTX)
        plan, _ = motion.step(plan, DT, ctx=CTX)
        seen.append(plan)
    limit = MARGIN * kin.MOTOR_MAX_SPEED_RAD_S[kin.CABLE_MOTOR_MODEL] * TOL
    worst = max(_spool_speed(a, b) for a, b in itertools.pairwise(seen))
    assert worst <= limit, f"spool at {worst:.2f} rad/s > {limit:.2f} rad/s"


def test_the_papers_G_ramp_at_60_deg_is_slowed_to_the_margin() -> None:
    """At A = 60 deg a G ramp at the configured 2 per second alone needs 1.6 to 2.1 times the 2XL430's
    no-load speed; the planner slows it so the spools stay within the margin."""
    g = replace(default_gait(), A=60 * DEG, omega=0.02, G=0.0)
    plan = motion.apply(motion.initial(g, alpha=np.zeros(5), beta=np.zeros(5), ctx=CTX), Run(), ctx=CTX)
    for _ in range(300):
        plan, _ = motion.step(plan, DT, ctx=CTX)
    plan = motion.apply(plan, PatchGait((("G", 1.5),)), ctx=CTX)
    seen = [plan]
    for _ in range(2000):
        plan, _ = motion.step(plan, DT, ctx=CTX)
        seen.append(plan)
    assert plan.eff.G == 1.5  # it gets there
    limit = MARGIN * kin.MOTOR_MAX_SPEED_RAD_S[kin.CABLE_MOTOR_MODEL] * TOL
    assert max(_spool_speed(a, b) for a, b in itertools.pairwise(seen)) <= limit
    # ... and the ramp took longer than the configured slew alone would have (1.5 / 2 per second).
    reached = next(i for i, p in enumerate(seen) if p.eff.G == 1.5)
    assert reached * DT > 1.5 / CTX.config.G_slew_per_s
