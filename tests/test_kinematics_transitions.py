"""Morphology transitions (paper Sec. III-C): straighten, home, roll; at rest at both ends, within limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from kinematics import (
    MOTOR_MAX_SPEED_RAD_S,
    RobotGeometry,
    Transition,
    TransitionLimits,
    morphology_beta,
    plan_transition,
    relative_roll,
)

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
@given(bends, planes, planes)
def test_transition_respects_limits_and_lands_exactly(
    alpha: np.ndarray, beta: np.ndarray, target: np.ndarray
) -> None:
    tr = plan_transition(alpha, beta, target, LIMITS)
    a_end, b_end = tr.sample(tr.duration)
    np.testing.assert_array_equal(a_end, np.zeros(5))
    np.testing.assert_array_equal(b_end, target)  # exactly, not approximately
    a0, b0 = tr.sample(0.0)
    np.testing.assert_array_equal(a0, alpha)
    np.testing.assert_array_equal(b0, beta)
    if tr.duration == 0:
        return
    t, a, b = _dense(tr)
    # finite differences of the samples, not the planner's own velocity()
    bend_rate = np.abs(_finite_rates(t, a)).max()
    roll_rate = np.abs(_finite_rates(t, relative_roll(b))).max()
    assert bend_rate <= LIMITS.max_bend_rate_rad_s * (1 + 1e-6)
    assert roll_rate <= LIMITS.max_roll_rate_rad_s * (1 + 1e-6)


@given(bends, planes, planes)
def test_every_segment_starts_and_ends_at_rest(
    alpha: np.ndarray, beta: np.ndarray, target: np.ndarray
) -> None:
    tr = plan_transition(alpha, beta, target, LIMITS)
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
def test_shortest_roll_turns_each_base_at_most_half_a_turn(beta: np.ndarray, target: np.ndarray) -> None:
    tr = plan_transition(np.zeros(5), beta, target, LIMITS, shortest_roll=True)
    _, b_home = tr.sample(tr.phases[1].end_s)
    _, b_end = tr.sample(tr.duration)
    assert np.abs(relative_roll(b_home) - relative_roll(beta)).max() <= math.pi + 1e-9
    assert np.abs(relative_roll(b_end) - relative_roll(b_home)).max() <= math.pi + 1e-9
    np.testing.assert_allclose(np.cos(b_end), np.cos(target), atol=1e-9)  # on target modulo 2 pi
    np.testing.assert_allclose(np.sin(b_end), np.sin(target), atol=1e-9)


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
