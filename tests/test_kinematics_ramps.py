"""Every ramp is feasible: slew limits of A, the offset, xi, G and the envelope from the motor-speed model.

The simulator below does what the planner does each tick (server/core/motion.py): it slews the parameters
toward the target, scaled together by ``RampLimits.scale``, advances the phase, blends the wave with the
rest pose by the envelope and commands Eq. 2's cable lengths. The spool speed is the finite difference of
those commanded lengths over pulley radius, tick to tick on a 100 Hz grid, independent of the model's own
derivatives.

Tolerance: a finite difference over one tick is the mean of the true derivative over that tick, so it can
never exceed the derivative's supremum, which the limits bound analytically, except for one term: the wave's
own speed W, which ``peak_motor_speeds`` takes as the largest of 2048 phase samples. Between samples the true
peak is higher by at most the change over one sample: about (pi/2048)^2 / 2 = 1e-6 of W on a smooth peak,
and up to about 2 pi / 2048 = 0.3 % of W where Eq. 2 switches from the exact to the slack branch (a kink).
So the check allows 0.5 % over margin x no-load speed.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from kinematics import (
    MOTOR_MAX_SPEED_RAD_S,
    RAMP_RESERVE,
    GaitParams,
    RobotGeometry,
    compliant_cable_lengths,
    gait_angles,
    gait_peak_bends,
    peak_motor_speeds,
    ramp_limits,
    relative_roll,
)

pytestmark = pytest.mark.unit

GEOM = RobotGeometry()
D = math.pi / 180
DT = 0.01  # the 100 Hz grid of the gait loop
TOL = 5e-3  # see the module docstring
CABLE_MAX = MOTOR_MAX_SPEED_RAD_S["2XL430-W250"]
ROLL_MAX = MOTOR_MAX_SPEED_RAD_S["XC330-T288"]
# The planner's configured slew caps today (server/core/config.py): the derived limits cut them down.
CAPS = {"A": 60 * D, "offset": 60 * D, "xi": 1.0, "G": 2.0, "envelope": 1.0}
_AMPS = ("A", "A_h", "A_v")


def _toward(cur: float, goal: float, step: float) -> float:
    d = goal - cur
    return goal if abs(d) <= step else cur + math.copysign(step, d)


def simulate(
    gait: str,
    p0: GaitParams,
    p1: GaitParams,
    *,
    e0: float,
    e1: float,
    rest: np.ndarray,
    margin: float,
    rates: dict[str, float] | None = None,
    max_ticks: int = 1500,
) -> tuple[float, float, bool]:
    """Ramp p0 -> p1 and the envelope e0 -> e1; returns (peak spool rad/s, peak roll motor rad/s, done).

    ``rates`` overrides the per-channel rates (no scaling): used to show what the old fixed slews did."""
    lim = ramp_limits(gait, p0, GEOM, margin=margin, toward=p1, rest=rest)
    eff, e, phase, roll = p0, e0, 0.0, 0.0
    prev_l = prev_r = prev_roll = None
    spool = roll_peak = 0.0
    done = False
    for _ in range(max_ticks):
        caps = CAPS if rates is None else rates
        want = {a: _toward(getattr(eff, a), getattr(p1, a), caps["A"] * DT) for a in _AMPS}
        want["offset"] = _toward(eff.offset, p1.offset, caps["offset"] * DT)
        want["xi"] = _toward(eff.xi, p1.xi, caps["xi"] * DT)
        want["G"] = _toward(eff.G, p1.G, caps["G"] * DT)
        e_want = _toward(e, e1, caps["envelope"] * DT)
        steps = {
            "A": max(abs(want[a] - getattr(eff, a)) for a in _AMPS),
            "offset": abs(want["offset"] - eff.offset),
            "xi": abs(want["xi"] - eff.xi),
            "G": abs(want["G"] - eff.G),
            "envelope": abs(e_want - e),
        }
        f = 1.0 if rates is not None else lim.scale(steps, DT, envelope=max(e, e_want))
        nxt = {k: getattr(eff, k) + f * (v - getattr(eff, k)) for k, v in want.items()}
        e = e + f * (e_want - e)
        ramped = replace(eff, **nxt)
        # The planner's omega rule: a slower omega at once, a faster one once the ramps are done.
        settled = all(getattr(ramped, k) == getattr(p1, k) for k in nxt)
        omega = p1.omega if settled or abs(p1.omega) <= abs(eff.omega) else eff.omega
        eff = replace(ramped, omega=omega, roll_speed=p1.roll_speed)
        phase += 2 * math.pi * eff.omega * DT
        roll += e * eff.roll_speed * DT
        alpha_w, beta = gait_angles(gait, phase, eff, roll_angle=roll)
        alpha = e * alpha_w + (1 - e) * rest
        left, right = compliant_cable_lengths(alpha, gait_peak_bends(gait, eff), eff.G, GEOM)
        rel = relative_roll(beta)
        if prev_l is not None:
            dl = max(np.abs(left - prev_l).max(), np.abs(right - prev_r).max())
            spool = max(spool, float(dl) / DT / GEOM.pulley_radius_m)
            roll_peak = max(roll_peak, float(np.abs(rel - prev_roll).max()) / DT * GEOM.roll_gear_ratio)
        prev_l, prev_r, prev_roll = left, right, rel
        if e == e1 and eff == replace(p1, omega=eff.omega) and eff.omega == p1.omega:
            done = True
            break
    return spool, roll_peak, done


def test_the_old_G_slew_needs_more_than_the_2xl430_has_and_the_derived_one_does_not() -> None:
    # A = 60 deg: today's 2 per second of G needs 10.3 rad/s at the spool below G = 1, 13.4 above.
    slow = GaitParams(A=60 * D, omega=0.05, G=0.0)
    below = ramp_limits("lateral_undulation", slow, GEOM, margin=0.5, toward=replace(slow, G=0.99))
    above = ramp_limits("lateral_undulation", replace(slow, G=1.0), GEOM, margin=0.5,
                        toward=replace(slow, G=3.0))
    r = GEOM.pulley_radius_m
    assert below.sensitivity["G"] * 2.0 / r == pytest.approx(10.3, abs=0.05)
    assert above.sensitivity["G"] * 2.0 / r == pytest.approx(13.4, abs=0.05)
    assert below.sensitivity["G"] * 2.0 / r > 1.6 * CABLE_MAX
    assert above.sensitivity["G"] * 2.0 / r > 2.0 * CABLE_MAX
    for lim in (below, above):
        assert lim.feasible
        assert (lim.wave_m_s + lim.sensitivity["G"] * lim.G_per_s) / r <= 0.5 * CABLE_MAX * (1 + 1e-12)
        assert lim.G_per_s < 2.0
    # Simulated at 100 Hz: the old rate breaks the budget, the derived one keeps it.
    p0, p1 = replace(slow, G=0.0), replace(slow, G=3.0)
    old, _, _ = simulate("lateral_undulation", p0, p1, e0=1, e1=1, rest=np.zeros(5), margin=0.5,
                         rates={**CAPS, "envelope": 0.0})
    new, _, done = simulate("lateral_undulation", p0, p1, e0=1, e1=1, rest=np.zeros(5), margin=0.5,
                            max_ticks=3000)
    assert old > CABLE_MAX  # beyond the no-load speed itself, not just the margin
    assert new <= 0.5 * CABLE_MAX * (1 + TOL) and done


def test_scale_shares_the_headroom_between_ramps_in_the_same_tick() -> None:
    lim = ramp_limits("lateral_undulation", GaitParams(A=40 * D, omega=0.1, G=0.5), GEOM,
                      toward=GaitParams(A=20 * D, omega=0.1, G=1.0))
    one = {"A": lim.A_rad_s * DT}
    assert lim.scale(one, DT) == pytest.approx(1.0)
    both = {"A": lim.A_rad_s * DT, "G": lim.G_per_s * DT}
    assert lim.scale(both, DT) == pytest.approx(0.5)
    # below full envelope the wave needs less, so the envelope may ramp faster than envelope_per_s
    assert lim.scale({"envelope": 1.5 * lim.envelope_per_s * DT}, DT, envelope=0.2) == 1.0
    with pytest.raises(ValueError, match="channels"):
        lim.scale({"omega": 1.0}, DT)


def test_a_wave_that_fills_the_margin_leaves_nothing_to_ramp_and_is_called_infeasible() -> None:
    p = GaitParams(A=60 * D, G=1.0, omega=1.0)
    per_hz, _ = peak_motor_speeds("lateral_undulation", p, GEOM)
    full = replace(p, omega=0.5 * CABLE_MAX / per_hz)  # the steady check alone would accept this
    lim = ramp_limits("lateral_undulation", full, GEOM, margin=0.5)
    assert not lim.feasible and lim.A_rad_s == pytest.approx(0.0, abs=1e-9)
    assert lim.omega_max_hz == pytest.approx((1 - RAMP_RESERVE) * full.omega)
    ok = ramp_limits("lateral_undulation", replace(full, omega=lim.omega_max_hz), GEOM, margin=0.5)
    assert ok.feasible
    # the floor: RAMP_RESERVE of the budget, shared by the ramps that move
    assert ok.envelope_per_s == pytest.approx(RAMP_RESERVE * ok.budget_m_s / ok.sensitivity["envelope"])


def test_a_bent_rest_pose_beyond_the_band_at_high_G_is_flagged() -> None:
    p = GaitParams(A=20 * D, G=1.5, omega=0.1)
    lim = ramp_limits("lateral_undulation", p, GEOM, rest=np.radians([50, 0, 0, 0, 0]))
    assert not lim.feasible and lim.problem is not None and "jump" in lim.problem


amp = st.floats(0.0, 70.0).map(lambda d: d * D)


@st.composite
def ramps(draw: st.DrawFn) -> tuple[str, GaitParams, GaitParams, float, float, float, np.ndarray]:
    gait = draw(st.sampled_from(["lateral_undulation", "sidewinding", "rolling", "twisting"]))

    def params() -> GaitParams:
        a = draw(amp)
        off = draw(st.floats(-1.0, 1.0)) * (70 * D - a) if gait == "lateral_undulation" else 0.0
        return GaitParams(
            name=gait, A=a, A_h=draw(amp), A_v=draw(amp), offset=off, xi=draw(st.floats(0.0, 2.5)),
            G=draw(st.sampled_from([0.0, 0.5, 1.0, 3.0]) | st.floats(0.0, 3.0)),
            omega=1.0, roll_speed=draw(st.floats(-1.0, 1.0)) * 0.5 * ROLL_MAX / 13,
        )

    p0, p1 = params(), params()
    margin = draw(st.sampled_from([0.5, 1.0]))
    kind = draw(st.sampled_from(["start", "change", "stop", "rest"]))
    e0, e1 = {"start": (0.0, 1.0), "change": (1.0, 1.0), "stop": (1.0, 0.0), "rest": (0.0, 1.0)}[kind]
    rest = np.zeros(5)
    if kind == "rest":  # fade in from a bent pose (at G <= 1: beyond it Eq. 2 jumps, see the test above)
        rest = np.array(draw(st.lists(st.floats(-70, 70), min_size=5, max_size=5))) * D
        p0, p1 = replace(p0, G=min(p0.G, 1.0)), replace(p1, G=min(p1.G, 1.0))
    # omega: a share of the fastest the pair allows with the reserve kept free
    top = ramp_limits(gait, p0, GEOM, margin=margin, toward=p1, rest=rest).omega_max_hz
    top = min(top, 5.0)
    sign = draw(st.sampled_from([1.0, -1.0]))
    p0 = replace(p0, omega=sign * draw(st.floats(0.05, 1.0)) * top)
    p1 = replace(p1, omega=sign * draw(st.floats(0.05, 1.0)) * top)
    return gait, p0, p1, e0, e1, margin, rest


@settings(max_examples=60, deadline=None)
@given(ramps())
def test_every_ramp_at_the_derived_rates_stays_within_the_margin(
    case: tuple[str, GaitParams, GaitParams, float, float, float, np.ndarray],
) -> None:
    gait, p0, p1, e0, e1, margin, rest = case
    lim = ramp_limits(gait, p0, GEOM, margin=margin, toward=p1, rest=rest)
    assume(lim.feasible)
    spool, roll, _ = simulate(gait, p0, p1, e0=e0, e1=e1, rest=rest, margin=margin, max_ticks=600)
    assert spool <= margin * CABLE_MAX * (1 + TOL)
    assert roll <= margin * ROLL_MAX * (1 + 1e-9)
