"""Paper Eq. 1 (exact cable lengths), its inverse, and Eq. 2 (generalized compliance), as properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kinematics import (
    RobotGeometry,
    alpha_from_cable,
    alpha_from_cables,
    cable_length_slopes,
    cable_lengths,
    compliant_cable_lengths,
    compliant_cable_slopes,
)

pytestmark = pytest.mark.unit

GEOM = RobotGeometry()
LIMIT = GEOM.bend_limit_rad
# A 3-4-5 joint (Lc = 3 cm, Lj = 4 cm) makes hand computation easy: sqrt(Lc^2 + Lj^2) = 5 cm.
G345 = RobotGeometry(cable_offset_m=0.03, joint_offset_m=0.04, slack_m_per_rad=0.06)

angles = st.floats(-LIMIT, LIMIT, allow_nan=False)
amplitudes = st.floats(0.0, LIMIT, allow_nan=False)
compliances = st.floats(0.0, 3.0, allow_nan=False)


def test_exact_lengths_at_hand_computed_points() -> None:
    left, right = cable_lengths(0.0, G345)
    assert left == pytest.approx(0.08) and right == pytest.approx(0.08)  # 2 Lj when straight
    phi = math.atan2(3, 4)
    left, right = cable_lengths(2 * phi, G345)
    assert left == pytest.approx(0.10)  # cos(0): the left guides line up with the joint axis
    assert right == pytest.approx(0.10 * (0.8**2 - 0.6**2))  # 2R cos(2 phi)


def test_positive_alpha_shortens_the_right_cable() -> None:
    left, right = cable_lengths(0.3, GEOM)
    assert right < 2 * GEOM.joint_offset_m < left


@given(angles)
def test_left_and_right_mirror(alpha: float) -> None:
    left, right = cable_lengths(alpha, GEOM)
    left_m, right_m = cable_lengths(-alpha, GEOM)
    assert left == pytest.approx(right_m, abs=1e-15)
    assert right == pytest.approx(left_m, abs=1e-15)


@given(angles)
def test_lengths_positive_and_monotonic_over_bend_range(alpha: float) -> None:
    left, right = cable_lengths(alpha, GEOM)
    slope_l, slope_r = cable_length_slopes(alpha, GEOM)
    assert left > 0 and right > 0
    assert slope_l > 0 > slope_r  # strictly monotonic, so Eq. 1 can be inverted on each side
    assert max(abs(slope_l), abs(slope_r)) <= GEOM.cable_radius_m < GEOM.slack_m_per_rad


@given(angles)
def test_slopes_match_finite_differences(alpha: float) -> None:
    h = 1e-6
    lp, rp = cable_lengths(alpha + h, GEOM)
    lm, rm = cable_lengths(alpha - h, GEOM)
    slope_l, slope_r = cable_length_slopes(alpha, GEOM)
    assert slope_l == pytest.approx((lp - lm) / (2 * h), rel=1e-6)
    assert slope_r == pytest.approx((rp - rm) / (2 * h), rel=1e-6)


@given(angles)
def test_alpha_from_cable_inverts_each_side(alpha: float) -> None:
    left, right = cable_lengths(alpha, GEOM)
    assert alpha_from_cable(left, "left", GEOM) == pytest.approx(alpha, abs=1e-9)
    assert alpha_from_cable(right, "right", GEOM) == pytest.approx(alpha, abs=1e-9)


def test_alpha_from_cable_is_vectorised_and_rejects_bad_side() -> None:
    alpha = np.linspace(-LIMIT, LIMIT, 12).reshape(3, 4)
    left, _ = cable_lengths(alpha, GEOM)
    out = alpha_from_cable(left, "left", GEOM)
    assert out.shape == (3, 4)
    np.testing.assert_allclose(out, alpha, atol=1e-9)
    with pytest.raises(ValueError, match="side"):
        alpha_from_cable(left, "up", GEOM)  # type: ignore[arg-type]


@given(amplitudes, st.floats(-1.0, 1.0))
def test_zero_compliance_is_the_exact_model_inside_the_amplitude(amplitude: float, frac: float) -> None:
    alpha = frac * amplitude
    exact = cable_lengths(alpha, GEOM)
    compliant = compliant_cable_lengths(alpha, amplitude, 0.0, GEOM)
    assert compliant[0] == pytest.approx(exact[0], abs=1e-15)
    assert compliant[1] == pytest.approx(exact[1], abs=1e-15)


def test_half_compliance_by_hand() -> None:
    # G = 0.5: gamma = 0. The left cable is exact for alpha <= 0 and pays out l0 per radian beyond.
    left, right = compliant_cable_lengths(0.5, 1.0, 0.5, G345)
    assert left == pytest.approx(0.08 + 0.5 * 0.06)
    assert right == pytest.approx(cable_lengths(0.5, G345)[1])
    left, right = compliant_cable_lengths(-0.5, 1.0, 0.5, G345)
    assert left == pytest.approx(cable_lengths(-0.5, G345)[0])
    assert right == pytest.approx(0.08 + 0.5 * 0.06)


@settings(max_examples=200)
@given(angles, amplitudes, compliances)
def test_compliant_lengths_never_shorter_than_exact(alpha: float, amplitude: float, G: float) -> None:
    exact_l, exact_r = cable_lengths(alpha, GEOM)
    left, right = compliant_cable_lengths(alpha, amplitude, G, GEOM)
    assert left >= exact_l - 1e-15  # slack = compliant - exact is never negative
    assert right >= exact_r - 1e-15


@given(angles, amplitudes, compliances)
def test_compliant_left_and_right_mirror(alpha: float, amplitude: float, G: float) -> None:
    left, right = compliant_cable_lengths(alpha, amplitude, G, GEOM)
    left_m, right_m = compliant_cable_lengths(-alpha, amplitude, G, GEOM)
    assert left == pytest.approx(right_m, abs=1e-15)
    assert right == pytest.approx(left_m, abs=1e-15)


@given(st.floats(0.01, LIMIT), st.floats(0.0, 1.0))
def test_compliant_lengths_continuous_at_plus_minus_gamma(amplitude: float, G: float) -> None:
    gamma = (2 * G - 1) * amplitude
    eps = 1e-9
    for edge, side in ((-gamma, 0), (gamma, 1)):
        below = compliant_cable_lengths(edge - eps, amplitude, G, GEOM)[side]
        above = compliant_cable_lengths(edge + eps, amplitude, G, GEOM)[side]
        assert abs(above - below) < 1e-9  # slopes are bounded, so only a jump could exceed this


@given(angles, amplitudes, compliances)
def test_compliant_slopes_match_finite_differences(alpha: float, amplitude: float, G: float) -> None:
    gamma = (2 * G - 1) * amplitude
    h = 1e-7
    if min(abs(alpha - gamma), abs(alpha + gamma)) < 10 * h:
        return  # a kink of Eq. 2: the one-sided slopes differ there by design
    lp, rp = compliant_cable_lengths(alpha + h, amplitude, G, GEOM)
    lm, rm = compliant_cable_lengths(alpha - h, amplitude, G, GEOM)
    slope_l, slope_r = compliant_cable_slopes(alpha, amplitude, G, GEOM)
    assert slope_l == pytest.approx((lp - lm) / (2 * h), rel=1e-5, abs=1e-9)
    assert slope_r == pytest.approx((rp - rm) / (2 * h), rel=1e-5, abs=1e-9)


def test_full_compliance_slackens_both_cables_over_the_whole_wave() -> None:
    amplitude = math.radians(60)
    alpha = np.linspace(-amplitude, amplitude, 101)
    exact_l, exact_r = cable_lengths(alpha, GEOM)
    left, right = compliant_cable_lengths(alpha, amplitude, 1.0, GEOM)
    assert np.all(left[1:] > exact_l[1:]) and np.all(right[:-1] > exact_r[:-1])
    # ... and the slack reaches zero only at the wave's extremes, where the pulling cable is taut.
    assert left[0] == pytest.approx(exact_l[0]) and right[-1] == pytest.approx(exact_r[-1])


def test_compliant_lengths_broadcast_per_joint_amplitudes() -> None:
    alpha = np.zeros((7, 5))
    amps = np.linspace(0.1, 0.5, 5)
    left, right = compliant_cable_lengths(alpha, amps, 1.0, GEOM)
    assert left.shape == right.shape == (7, 5)
    # At alpha = 0 with G = 1 the slack grows with the amplitude.
    assert np.all(np.diff(left[0]) > 0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"cable_offset_m": 0.025, "joint_offset_m": 0.015}, "atan"),  # a cable would reach zero at 62 deg
        ({"slack_m_per_rad": 0.02}, "slack_m_per_rad"),  # below sqrt(Lc^2 + Lj^2): negative slack
        ({"pulley_radius_m": 0.0}, "pulley_radius_m"),
        ({"n_joints": 0}, "n_joints"),
        ({"bend_limit_rad": 4.0}, "bend_limit_rad"),
        ({"bend_limit_rad": "1.2"}, "bend_limit_rad"),  # a TOML string: named, not a bare TypeError
    ],
)
def test_geometry_rejects_bad_values_naming_the_field(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        RobotGeometry(**kwargs)  # type: ignore[arg-type]


def test_default_geometry_gives_real_slack() -> None:
    assert GEOM.slack_m_per_rad > GEOM.cable_radius_m
    assert cable_lengths(0.0, GEOM)[0] == pytest.approx(2 * GEOM.joint_offset_m)
    assert GEOM.body_length_m == pytest.approx(0.70)


@given(st.floats(-0.9 * LIMIT, 0.9 * LIMIT), st.floats(0.05, 0.9 * LIMIT))
def test_alpha_from_cables_reads_the_taut_cable(alpha: float, amplitude: float) -> None:
    # G = 0.5 (gamma = 0): the cable on the outside of the bend is slack, the inside one is exact.
    left, right = compliant_cable_lengths(alpha, amplitude, 0.5, GEOM)
    taut = "right" if alpha >= 0 else "left"
    assert alpha_from_cables(left, right, GEOM, taut=taut) == pytest.approx(alpha, abs=1e-9)
    slack = "left" if taut == "right" else "right"
    if abs(alpha) > 1e-3:
        assert alpha_from_cables(left, right, GEOM, taut=slack) != pytest.approx(alpha, abs=1e-6)
    # both taut (G = 0): the midpoint is exact
    exact_l, exact_r = cable_lengths(alpha, GEOM)
    assert alpha_from_cables(exact_l, exact_r, GEOM) == pytest.approx(alpha, abs=1e-9)
