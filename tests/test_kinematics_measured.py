"""The measured bend (kinematics/measured.py): paper Eq. 1 inverted on a cable known to be taut, and
"not observable" (NaN, with the interval the readings allow) when no cable is known taut."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import kinematics as kin
from kinematics import DEG, MeasurementThresholds, RobotGeometry, estimate_alpha

pytestmark = pytest.mark.unit

G = RobotGeometry()
TH = MeasurementThresholds()
N = G.n_joints
# The emulator's tension -> Present Load model (hardware/emulator/plant.py): 0.1 % units of the
# 1.5 N m stall torque, tension x the 10 mm spool radius, rounded to a count.
STALL_NM = 1.5
PRETENSION_N = 0.5


def load_pct(tension_n: float) -> float:
    """Present Load in percent, as the bus reports a cable carrying ``tension_n``."""
    return min(round(1000.0 * tension_n * G.pulley_radius_m / STALL_NM), 1000) / 10.0


def readings(alpha_lo: np.ndarray, alpha_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cable lengths that allow exactly [alpha_lo, alpha_hi]: left exact at hi, right exact at lo."""
    left, _ = kin.cable_lengths(alpha_hi, G)
    _, right = kin.cable_lengths(alpha_lo, G)
    return np.asarray(left), np.asarray(right)


def test_both_taut_is_observable_and_exact() -> None:
    alpha = np.radians([30.0, -20.0, 10.0, 0.0, 60.0])
    left, right = kin.cable_lengths(alpha, G)
    e = estimate_alpha(left, right, np.zeros(N), np.zeros(N), geometry=G)
    assert e.observable.all() and e.taut_side == ("both",) * N
    assert np.allclose(e.alpha, alpha, atol=1e-9)
    assert np.allclose(e.lo, alpha, atol=1e-9) and np.allclose(e.hi, alpha, atol=1e-9)


def test_slack_joint_inside_the_band_is_not_observable() -> None:
    # G = 1 at A = 60 deg: both cables slack over the whole wave (Eq. 2), no cable carries a load.
    A = 60 * DEG
    cmd = np.radians([20.0, -35.0, 0.0, 45.0, -10.0])
    left, right = kin.compliant_cable_lengths(cmd, A, 1.0, G)
    e = estimate_alpha(left, right, np.zeros(N), np.zeros(N), cmd, geometry=G)
    assert not e.observable.any()
    assert e.taut_side == ("none",) * N
    assert np.isnan(e.alpha).all()
    # The single-cable inverses of Eq. 1, clipped to the +-70 deg module stops.
    stop = G.bend_limit_rad
    assert np.allclose(e.lo, np.clip(kin.alpha_from_cable(right, "right", G), -stop, stop))
    assert np.allclose(e.hi, np.clip(kin.alpha_from_cable(left, "left", G), -stop, stop))
    assert np.all(e.lo < cmd) and np.all(cmd < e.hi)  # the commanded pose is one of the allowed ones
    # The command never enters the measurement: any other command, the same answer.
    e2 = estimate_alpha(left, right, np.zeros(N), np.zeros(N), cmd + 0.3, geometry=G)
    assert np.array_equal(e2.lo, e.lo) and np.array_equal(e2.hi, e.hi) and np.isnan(e2.alpha).all()


def test_emulator_pretension_identifies_the_taut_cable() -> None:
    # Right cable on its edge with only the 0.5 N pretension: 0.3 %, the smallest taut reading.
    alpha = np.radians([10.0, -30.0, 0.0, 50.0, -60.0])
    left, right = readings(alpha, alpha + 15 * DEG)  # the left cable 15 deg of slack away
    assert load_pct(PRETENSION_N) == pytest.approx(0.3)
    e = estimate_alpha(left, right, np.zeros(N), np.full(N, load_pct(PRETENSION_N)), geometry=G)
    assert e.observable.all() and e.taut_side == ("right",) * N
    assert np.allclose(e.alpha, alpha, atol=1e-12)
    assert np.array_equal(e.lo, e.alpha) and np.array_equal(e.hi, e.alpha)
    # The mirror: the left cable on its edge.
    left, right = readings(alpha - 15 * DEG, alpha)
    e = estimate_alpha(left, right, np.full(N, load_pct(PRETENSION_N)), np.zeros(N), geometry=G)
    assert e.taut_side == ("left",) * N and np.allclose(e.alpha, alpha, atol=1e-12)


def test_load_rule_needs_threshold_and_margin() -> None:
    alpha = np.zeros(N)
    left, right = readings(alpha - 10 * DEG, alpha + 10 * DEG)
    # Below the threshold, or both alike: nobody is named taut.
    for pl, pr in ((0.1, 0.0), (0.0, 0.1), (0.5, 0.4), (3.0, 3.0)):
        e = estimate_alpha(left, right, np.full(N, pl), np.full(N, pr), geometry=G)
        assert e.taut_side == ("none",) * N, (pl, pr)
    # A negative (push-out) load is no tension.
    e = estimate_alpha(left, right, np.full(N, -5.0), np.full(N, 0.3), geometry=G)
    assert e.taut_side == ("right",) * N
    # The thresholds are parameters.
    loose = replace(TH, taut_load_pct=0.05, load_margin_pct=0.05)
    e = estimate_alpha(left, right, np.full(N, 0.1), np.zeros(N), geometry=G, thresholds=loose)
    assert e.taut_side == ("left",) * N and np.allclose(e.alpha, 10 * DEG)


def test_band_tolerance_and_crossed_readings() -> None:
    alpha = np.full(N, 0.2)
    # Apart by less than band_tol: both, the mean; the interval is the two readings.
    left, right = readings(alpha - 0.2 * DEG, alpha + 0.2 * DEG)
    e = estimate_alpha(left, right, np.zeros(N), np.zeros(N), geometry=G)
    assert e.taut_side == ("both",) * N and np.allclose(e.alpha, alpha)
    assert np.allclose(e.hi - e.lo, 0.4 * DEG)
    # Readings crossed (both over-tight: only stretched cables can do that): both, the mean.
    left, right = readings(alpha + 2 * DEG, alpha - 2 * DEG)
    e = estimate_alpha(left, right, np.full(N, 40.0), np.full(N, 40.0), geometry=G)
    assert e.taut_side == ("both",) * N and np.allclose(e.alpha, alpha)
    assert np.all(e.lo <= alpha) and np.all(alpha <= e.hi)


def test_module_stops_bound_the_interval_and_nan_is_unobservable() -> None:
    limit = G.bend_limit_rad
    left, right = readings(np.full(N, 0.0), np.full(N, 85 * DEG))  # a lot of left slack
    e = estimate_alpha(left, right, np.zeros(N), np.zeros(N), geometry=G)
    assert np.allclose(e.hi, limit) and np.allclose(e.lo, 0.0, atol=1e-12)
    nan = np.full(N, np.nan)
    e = estimate_alpha(nan, right, np.zeros(N), np.zeros(N), geometry=G)
    assert not e.observable.any() and np.isnan(e.alpha).all() and e.taut_side == ("none",) * N


def test_loop_call_shape_and_nearest_allowed() -> None:
    # server/core/loop.py passes the command positionally; it is accepted and ignored.
    left, right = readings(np.full(N, -0.1), np.full(N, 0.3))
    e = estimate_alpha(tuple(left), tuple(right), (0.0,) * N, (0.0,) * N, (0.5,) * N, geometry=G)
    assert e.observable.dtype == np.bool_ and e.observable.shape == (N,) and len(e.taut_side) == N
    assert np.allclose(e.nearest_allowed(np.full(N, 0.5)), 0.3)
    assert np.allclose(e.nearest_allowed(0.0), 0.0)
    left, right = kin.cable_lengths(np.full(N, 0.25), G)
    e = estimate_alpha(left, right, (0.0,) * N, (0.0,) * N, geometry=G)
    assert np.allclose(e.nearest_allowed(np.full(N, -1.0)), 0.25)


def test_thresholds_are_checked() -> None:
    assert TH.band_tol_rad == pytest.approx(0.5 * DEG)
    for bad in ({"band_tol_deg": -1.0}, {"taut_load_pct": math.nan}, {"load_margin_pct": 0.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            MeasurementThresholds(**bad)  # type: ignore[arg-type]


def test_g0_gait_every_joint_observable_from_exact_lengths() -> None:
    p = kin.GaitParams(A=60 * DEG, xi=1.1, omega=0.2, G=0.0)
    phase = np.linspace(0.0, 2 * math.pi, 400)
    alpha, _ = kin.gait_angles("lateral_undulation", phase, p)
    left, right = kin.compliant_cable_lengths(alpha, kin.gait_peak_bends("lateral_undulation", p), 0.0, G)
    # Both cables exact; each on its edge carries at least the pretension.
    for k in range(len(phase)):
        load = np.full(N, load_pct(PRETENSION_N))
        e = estimate_alpha(left[k], right[k], load, load, geometry=G)
        assert e.observable.all() and np.allclose(e.alpha, alpha[k], atol=1e-9)


_angle = st.floats(-70 * DEG, 70 * DEG, allow_nan=False)
_gap = st.one_of(st.just(0.0), st.floats(1e-4, 60 * DEG))


@settings(max_examples=400, deadline=None)
@given(alpha=_angle, gap_lo=_gap, gap_hi=_gap, net_nm=st.floats(-0.3, 0.3), overtight=st.floats(0, 3 * DEG),
       crossed=st.booleans())
def test_true_angle_is_always_inside_the_interval(alpha: float, gap_lo: float, gap_hi: float,
                                                  net_nm: float, overtight: float, crossed: bool) -> None:
    """A joint configuration as the emulator's plant makes it: the joint in its cable interval (on an
    edge when a gap is 0), the cable on an edge taut with the pretension plus the net torque pushing
    into that edge over its lever arm, a slack cable reading 0; or both cables over-tight with the
    joint between them. The estimate's interval always holds the true angle, and an observable
    estimate is the true angle (to within half of band_tol when both readings agree)."""
    if crossed:
        lo_p, hi_p = alpha + overtight, alpha - overtight  # both over-tight: joint at the midpoint
        tension = (PRETENSION_N + 20_000.0 * overtight * G.cable_radius_m,) * 2
        taut = (True, True)
    else:
        # Eq. 1 is one-to-one only within +-2 atan(Lc/Lj) = +-90 deg: slack beyond that reads as 90.
        lo_p, hi_p = max(alpha - gap_lo, -89 * DEG), min(alpha + gap_hi, 89 * DEG)
        taut = (gap_hi == 0.0, gap_lo == 0.0)  # (left, right)
        arm_l, arm_r = (abs(float(s)) for s in kin.cable_length_slopes(alpha, G))
        tension = (PRETENSION_N + max(net_nm, 0.0) / arm_l, PRETENSION_N + max(-net_nm, 0.0) / arm_r)
    left, right = readings(np.array([lo_p]), np.array([hi_p]))
    pl = load_pct(tension[0]) if taut[0] else 0.0
    pr = load_pct(tension[1]) if taut[1] else 0.0
    e = estimate_alpha(left, right, [pl], [pr], geometry=G)
    truth = min(max(alpha, -G.bend_limit_rad), G.bend_limit_rad)
    assert e.lo[0] - 1e-9 <= truth <= e.hi[0] + 1e-9
    if e.observable[0]:
        tol = 0.5 * TH.band_tol_rad if e.taut_side[0] == "both" else 0.0
        assert abs(e.alpha[0] - truth) <= tol + 1e-9
    else:
        assert math.isnan(e.alpha[0]) and e.taut_side[0] == "none"
        assert not (taut[0] or taut[1])  # a taut cable on its edge is always identified
