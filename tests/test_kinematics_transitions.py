"""Morphology transitions (paper Sec. III-C, IV-C): the home and compliant modes, rolling the short way;
at rest at both ends of every segment, within limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from kinematics import (
    MODE_PHASES,
    MOTOR_MAX_SPEED_RAD_S,
    RobotGeometry,
    Transition,
    TransitionLimits,
    joints_straight,
    morphology_beta,
    plan_transition,
    relative_roll,
)

pytestmark = pytest.mark.unit

GEOM = RobotGeometry()
LIMIT = GEOM.bend_limit_rad
LIMITS = TransitionLimits(max_bend_rate_rad_s=1.2, max_roll_rate_rad_s=0.4)
bends = arrays(np.float64, 5, elements=st.floats(-LIMIT, LIMIT))
planes = arrays(np.float64, 5, elements=st.floats(-3 * math.pi, 3 * math.pi))


def _dense(tr: Transition, n: int = 4001) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.linspace(0.0, tr.duration, n)
    alpha, beta = tr.sample(t)
    return t, alpha, beta


def _finite_rates(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.diff(x, axis=0) / np.diff(t)[:, None]


@settings(max_examples=40, deadline=None)
@given(bends, planes, planes, st.sampled_from(["home", "compliant"]), st.booleans())
def test_transition_respects_limits_and_lands_exactly(
    alpha: np.ndarray, beta: np.ndarray, target: np.ndarray, mode: str, unwind: bool
) -> None:
    tr = plan_transition(alpha, beta, target, LIMITS, mode=mode, unwind=unwind, comply_s=0.3)
    a_end, b_end = tr.sample(tr.duration)
    np.testing.assert_array_equal(a_end, np.zeros(5))
    # exactly, not approximately: on the target plus whole turns (none when unwinding)
    np.testing.assert_array_equal(b_end, target + 2 * math.pi * tr.turns)
    np.testing.assert_array_equal(tr.final[1], b_end)
    if unwind:
        np.testing.assert_array_equal(b_end, target)
    a0, b0 = tr.sample(0.0)
    np.testing.assert_array_equal(a0, alpha)
    np.testing.assert_array_equal(b0, beta)
    if tr.duration < 1e-9:
        # A move of a few subnormal radians (hypothesis finds 5e-324) lasts a subnormal time: 4001 samples
        # of it share their times, so finite differences are 0/0. It landed exactly, checked above.
        return
    t, a, b = _dense(tr)
    # finite differences of the samples, not the planner's own velocity()
    bend_rate = np.abs(_finite_rates(t, a)).max()
    roll_rate = np.abs(_finite_rates(t, relative_roll(b))).max()
    assert bend_rate <= LIMITS.max_bend_rate_rad_s * (1 + 1e-6)
    assert roll_rate <= LIMITS.max_roll_rate_rad_s * (1 + 1e-6)


@given(bends, planes, planes, st.sampled_from(["home", "compliant"]))
def test_every_segment_starts_and_ends_at_rest(
    alpha: np.ndarray, beta: np.ndarray, target: np.ndarray, mode: str
) -> None:
    tr = plan_transition(alpha, beta, target, LIMITS, mode=mode)
    for phase in tr.phases:
        T = phase.duration_s
        if T < 1e-6:
            continue
        a_s, b_s = tr.sample(phase.start_s)
        a_e, b_e = tr.sample(phase.end_s)
        span = max(np.abs(a_e - a_s).max(), np.abs(b_e - b_s).max())
        h = 1e-3 * T
        for t0 in (phase.start_s, phase.end_s - h):
            a0, b0 = tr.sample(t0)
            a1, b1 = tr.sample(t0 + h)
            moved = max(np.abs(a1 - a0).max(), np.abs(b1 - b0).max())
            # at rest: over the first/last 0.1 % a min-jerk move covers 10 (h/T)^3 of its span; a move
            # that started at its mean speed would cover 1e-3 of it
            assert moved <= 1.1e-8 * span + 1e-15
    va, vb = tr.velocity(0.0)
    assert np.abs(va).max() == 0 and np.abs(vb).max() == 0


def test_sequence_straightens_then_homes_then_rolls() -> None:
    alpha = np.radians([30, -50, 20, 60, -10])
    beta = morphology_beta("sidewinding")
    target = np.radians([45, 10, -20, 30, 0])
    tr = plan_transition(alpha, beta, target, LIMITS)
    names = [p.name for p in tr.phases]
    assert names == ["straighten", "home", "roll"]
    straighten, home, roll = tr.phases
    assert straighten.start_s == 0 and roll.end_s == pytest.approx(tr.duration)
    t = np.linspace(straighten.start_s, straighten.end_s, 50)
    _, b = tr.sample(t)
    np.testing.assert_array_equal(b, np.broadcast_to(beta, b.shape))  # planes held while straightening
    t = np.linspace(home.start_s, roll.end_s, 50)
    a, _ = tr.sample(t)
    np.testing.assert_array_equal(a, np.zeros_like(a))  # joints straight while rolling
    _, b_home = tr.sample(home.end_s)
    np.testing.assert_allclose(b_home, np.zeros(5), atol=1e-15)  # aligned planes at home
    assert tr.phase_at(0.5 * (home.start_s + home.end_s)) == "home"
    assert tr.phase_at(tr.duration + 1) == "done"


def test_durations_are_as_short_as_the_limits_allow() -> None:
    alpha = np.radians([30, -50, 20, 60, -10])
    tr = plan_transition(alpha, np.zeros(5), morphology_beta("sidewinding"), LIMITS)
    t, a, b = _dense(tr, 20001)
    # the slowest joint of each moving segment reaches its limit (min-jerk peak = 15/8 mean speed)
    assert np.abs(_finite_rates(t, a)).max() == pytest.approx(LIMITS.max_bend_rate_rad_s, rel=1e-3)
    assert np.abs(_finite_rates(t, relative_roll(b))).max() == pytest.approx(
        LIMITS.max_roll_rate_rad_s, rel=1e-3
    )
    # nothing to home from a planar body
    assert tr.phases[1].duration_s == 0
    assert tr.phases[0].duration_s == pytest.approx(15 / 8 * math.radians(60) / 1.2)


def test_acceleration_limit_is_respected() -> None:
    lim = TransitionLimits(
        max_bend_rate_rad_s=5.0, max_roll_rate_rad_s=5.0, max_bend_accel_rad_s2=2.0, max_roll_accel_rad_s2=1.0
    )
    tr = plan_transition(np.radians([40, -40, 0, 0, 10]), np.zeros(5), morphology_beta("sidewinding"), lim)
    t, a, b = _dense(tr, 20001)
    dt = t[1] - t[0]
    acc_a = np.abs(np.diff(a, 2, axis=0)).max() / dt**2
    acc_b = np.abs(np.diff(relative_roll(b), 2, axis=0)).max() / dt**2
    assert acc_a <= 2.0 * 1.001 and acc_b <= 1.0 * 1.001
    # the acceleration bounds, not the (generous) speed bounds, set the pace: both are reached
    assert acc_a == pytest.approx(2.0, rel=1e-2) and acc_b == pytest.approx(1.0, rel=1e-2)


def test_samples_are_clamped_outside_the_duration() -> None:
    alpha = np.radians([10, 0, 0, 0, 0])
    target = morphology_beta("sidewinding")
    tr = plan_transition(alpha, np.zeros(5), target, LIMITS)
    np.testing.assert_array_equal(tr.sample(-3.0)[0], alpha)
    np.testing.assert_array_equal(tr.sample(tr.duration + 10)[1], target)
    a, b = tr.sample(np.array([[-1.0, 0.5], [2.0, 1e9]]))
    assert a.shape == b.shape == (2, 2, 5)
    va, _ = tr.velocity(tr.duration + 1)
    np.testing.assert_array_equal(va, np.zeros(5))


def test_no_op_transition_has_zero_duration() -> None:
    target = morphology_beta("sidewinding")
    tr = plan_transition(np.zeros(5), target, target, LIMITS)
    # from sidewinding to sidewinding the paper still homes: planes go to 0 and back
    assert tr.phases[0].duration_s == 0 and tr.phases[1].duration_s > 0
    tr = plan_transition(np.zeros(5), np.zeros(5), np.zeros(5), LIMITS)
    assert tr.duration == 0
    np.testing.assert_array_equal(tr.sample(0.0)[1], np.zeros(5))


@given(planes, planes)
def test_each_base_rolls_the_short_way_and_beta_stays_continuous(
    beta: np.ndarray, target: np.ndarray
) -> None:
    tr = plan_transition(np.zeros(5), beta, target, LIMITS)
    _, b_home = tr.sample(tr.phase_end("home"))
    _, b_end = tr.sample(tr.duration)
    # each relative move wrapped into (-pi, pi]
    assert np.abs(relative_roll(b_home) - relative_roll(beta)).max() <= math.pi + 1e-9
    assert np.abs(relative_roll(b_end) - relative_roll(b_home)).max() <= math.pi + 1e-9
    np.testing.assert_allclose(np.cos(relative_roll(b_home)), 1.0, atol=1e-12)  # aligned: whole turns
    np.testing.assert_array_equal(b_end, target + 2 * math.pi * tr.turns)  # on target modulo 2 pi
    # the sampled absolute beta never jumps: per step, at most what the roll limit allows (N bases add up)
    if tr.duration > 1e-9:  # a move of a few ulps has no meaningful per-step rate
        t, _, b = _dense(tr)
        assert np.abs(np.diff(b, axis=0)).max() <= 5 * LIMITS.max_roll_rate_rad_s * (t[1] - t[0]) * (1 + 1e-6)


def test_after_a_minute_of_twisting_the_short_way_takes_24_s_not_79() -> None:
    # 60 s of twisting at 10 deg/s from planar: base i is 600 deg round relative to base i-1.
    lim = TransitionLimits()  # the motor-speed defaults: 16.4 deg/s per base
    wound = np.radians(600.0) * np.arange(1, 6)
    target = morphology_beta("sidewinding")
    short = plan_transition(np.zeros(5), wound, target, lim)
    long = plan_transition(np.zeros(5), wound, target, lim, unwind=True)
    assert short.duration == pytest.approx(24.0, abs=0.1)
    assert long.duration == pytest.approx(79.0, abs=0.1)
    np.testing.assert_array_equal(short.turns, [2, 4, 6, 8, 10])  # relative: 600 -> 720 -> 720 + 90 deg
    np.testing.assert_array_equal(short.final[1], target + 2 * math.pi * short.turns)
    np.testing.assert_array_equal(long.final[1], target)
    np.testing.assert_array_equal(long.turns, np.zeros(5))
    for tr in (short, long):
        va0, vb0 = tr.velocity(0.0)
        va1, vb1 = tr.velocity(tr.duration)
        assert not (va0.any() or vb0.any() or va1.any() or vb1.any())  # at rest at both ends
        t, _, b = _dense(tr, 40001)
        assert np.abs(_finite_rates(t, relative_roll(b))).max() <= lim.max_roll_rate_rad_s * (1 + 1e-6)


def test_home_mode_waits_for_straight_joints_after_straighten() -> None:
    alpha = np.radians([15.6, 26.7, -15.6, -26.7, 15.6])
    tr = plan_transition(alpha, np.zeros(5), morphology_beta("sidewinding"), LIMITS)
    assert tr.mode == "home" and [p.name for p in tr.phases] == list(MODE_PHASES["home"])
    assert tr.confirm_after == "straighten"
    hold = tr.phase_end("straighten")
    assert hold == tr.phase("straighten").end_s > 0
    a, b = tr.sample(hold)
    np.testing.assert_array_equal(a, np.zeros(5))  # straight, and no plane has moved yet
    np.testing.assert_array_equal(b, np.zeros(5))
    with pytest.raises(ValueError, match="comply"):
        tr.phase("comply")


def test_compliant_mode_raises_G_first_then_rolls_while_the_bends_ramp_to_zero() -> None:
    alpha = np.radians([30, -50, 20, 60, -10])
    beta = morphology_beta("sidewinding")
    target = np.zeros(5)
    tr = plan_transition(alpha, beta, target, LIMITS, mode="compliant", comply_s=0.5)
    assert tr.mode == "compliant" and tr.confirm_after is None
    assert [p.name for p in tr.phases] == ["comply", "roll"]
    comply, roll = tr.phases
    assert comply.duration_s == pytest.approx(0.5)
    t = np.linspace(0.0, comply.end_s, 20)
    a, b = tr.sample(t)
    np.testing.assert_array_equal(a, np.broadcast_to(alpha, a.shape))  # the pose holds while G rises
    np.testing.assert_array_equal(b, np.broadcast_to(beta, b.shape))
    assert tr.phase_at(0.25) == "comply" and tr.phase_at(roll.start_s + 0.1) == "roll"
    # one move: the bends fade to 0 while the bases roll, with no homing in between
    mid = 0.5 * (roll.start_s + roll.end_s)
    a_mid, b_mid = tr.sample(mid)
    assert np.all(np.abs(a_mid) < np.abs(alpha)) and np.all(np.abs(a_mid) > 0)
    assert not np.allclose(b_mid, beta) and not np.allclose(b_mid, target)
    home = plan_transition(alpha, beta, target, LIMITS)
    assert roll.duration_s < home.duration  # no straighten-then-home detour
    with pytest.raises(ValueError, match="mode"):
        plan_transition(alpha, beta, target, LIMITS, mode="fast")
    with pytest.raises(ValueError, match="comply_s"):
        plan_transition(alpha, beta, target, LIMITS, mode="compliant", comply_s=-1.0)


def test_joints_straight_needs_every_joint_observable_and_within_tolerance() -> None:
    assert joints_straight(np.radians([0.5, -1, 0, 1.9, 0]))
    assert not joints_straight(np.radians([0.5, -1, 0, 2.1, 0]))
    assert not joints_straight(np.zeros(5), observable=[True, True, False, True, True])
    assert not joints_straight([0, 0, math.nan, 0, 0])
    assert joints_straight(np.radians([4, 0, 0, 0, 0]), tol_rad=math.radians(5))


def test_default_limits_come_from_the_motor_speeds() -> None:
    lim = TransitionLimits()
    rpm = 2 * math.pi / 60
    assert MOTOR_MAX_SPEED_RAD_S["2XL430-W250"] == pytest.approx(61 * rpm)  # e-manual, 12 V
    assert MOTOR_MAX_SPEED_RAD_S["XC330-T288"] == pytest.approx(71 * rpm)  # e-manual, 12 V
    assert lim.max_roll_rate_rad_s == pytest.approx(0.5 * 71 * rpm / 13)
    # bend rate: half the spool's surface speed over the steepest cable slope (l0 > Eq. 1's slopes)
    assert lim.max_bend_rate_rad_s == pytest.approx(0.5 * 61 * rpm * 0.010 / GEOM.slack_m_per_rad)
    faster = TransitionLimits.from_motors(GEOM, margin=1.0)
    assert faster.max_roll_rate_rad_s == pytest.approx(2 * lim.max_roll_rate_rad_s)


@pytest.mark.parametrize(
    ("args", "field"),
    [
        ((np.zeros(5), np.zeros(4), np.zeros(5)), "beta_now"),
        ((np.zeros(5), np.zeros(5), np.zeros(6)), "beta_target"),
        ((np.full(5, np.nan), np.zeros(5), np.zeros(5)), "alpha_now"),
    ],
)
def test_bad_input_names_the_field(args: tuple[np.ndarray, ...], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        plan_transition(*args, LIMITS)


def test_limits_reject_non_positive_rates() -> None:
    with pytest.raises(ValueError, match="max_roll_rate_rad_s"):
        TransitionLimits(max_roll_rate_rad_s=0.0)
    with pytest.raises(ValueError, match="max_bend_accel_rad_s2"):
        TransitionLimits(max_bend_accel_rad_s2=-1.0)
