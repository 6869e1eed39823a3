"""Gait templates (paper Eqs. 4, 6, 7, 8, 9) and morphologies (Eqs. 3, 5) at hand-computed points."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from kinematics import (
    GAITS,
    MORPHOLOGIES,
    GaitParams,
    absolute_roll,
    common_frame_bends,
    fit_sinusoid,
    gait_amplitudes,
    gait_angles,
    gait_morphology,
    gait_rates,
    joint_angles,
    morphology_beta,
    plane_flip_signs,
    relative_roll,
)

pytestmark = pytest.mark.unit

D = math.pi / 180
# xi = 1.25 on N = 5 joints puts consecutive joints a quarter wave apart: 2 pi xi i / N = i pi / 2.
P = GaitParams(A=40 * D, xi=1.25, omega=0.5, G=0.0, A_h=50 * D, A_v=20 * D, roll_speed=10 * D)


def test_lateral_undulation_at_hand_computed_points() -> None:
    alpha, beta = joint_angles("lateral_undulation", 0.0, P)
    # sin(i pi / 2) = 0, 1, 0, -1, 0
    np.testing.assert_allclose(alpha, [0, 40 * D, 0, -40 * D, 0], atol=1e-12)
    np.testing.assert_array_equal(beta, np.zeros(5))
    # A quarter period later (t = 1/(4 omega) = 0.5 s) the phase has dropped by pi/2: sin(i pi/2 - pi/2).
    alpha, _ = joint_angles("lateral_undulation", 0.5, P)
    np.testing.assert_allclose(alpha, [-40 * D, 0, 40 * D, 0, -40 * D], atol=1e-12)


def test_sidewinding_at_hand_computed_points() -> None:
    alpha, beta = joint_angles("sidewinding", 0.0, P)
    # odd i: A_h sin(i pi/2) -> i=1: +A_h, i=3: -A_h; even i: A_v sin(i pi/2 - pi/2) -> -A_v, +A_v, -A_v
    np.testing.assert_allclose(alpha, [-20 * D, 50 * D, 20 * D, -50 * D, -20 * D], atol=1e-12)
    np.testing.assert_allclose(beta, np.radians([90, 0, -90, 0, 90]), atol=1e-15)


def test_rolling_uses_one_amplitude_and_the_sidewinding_morphology() -> None:
    alpha, beta = joint_angles("rolling", 0.0, P)
    np.testing.assert_allclose(alpha, [-40 * D, 40 * D, 40 * D, -40 * D, -40 * D], atol=1e-12)
    np.testing.assert_allclose(beta, np.radians(MORPHOLOGIES["sidewinding"]), atol=1e-15)


def test_twisting_keeps_joints_straight_and_plane_speeds_in_ratio_1_to_n() -> None:
    beta0 = np.radians([5, -3, 7, 0, 2])
    alpha0, b0 = joint_angles("twisting", 0.0, P, beta0=beta0)
    alpha1, b1 = joint_angles("twisting", 2.0, P, beta0=beta0)
    np.testing.assert_array_equal(alpha0, np.zeros(5))
    np.testing.assert_array_equal(alpha1, np.zeros(5))
    np.testing.assert_allclose(b0, beta0)
    speeds = (b1 - b0) / 2.0
    np.testing.assert_allclose(speeds / speeds[0], [1, 2, 3, 4, 5])
    assert speeds[0] == pytest.approx(10 * D)
    # ... so every rolling base turns at roll_speed relative to the module before it (Eq. 9).
    np.testing.assert_allclose(
        np.diff(relative_roll(np.stack([b0, b1])), axis=0)[0] / 2.0, np.full(5, 10 * D)
    )


@pytest.mark.parametrize("gait", ["lateral_undulation", "sidewinding", "rolling"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_sign_of_omega_sets_the_direction_of_the_travelling_wave(gait: str, sign: float) -> None:
    # One amplitude so joint shapes compare; xi = 0.8 so that a two-joint shift is not half a wave.
    p = dataclasses.replace(P, omega=sign * 0.5, A_h=P.A_v, xi=0.8)
    lag = p.xi / (5 * 0.5)  # time for the phase to move by one joint spacing, 2 pi xi / N
    now, _ = joint_angles(gait, 0.3, p)
    later, _ = joint_angles(gait, 0.3 + 2 * lag, p)  # two spacings keeps the even/odd pattern aligned
    if sign > 0:  # head to tail: what joint i did, joint i + 2 does later
        np.testing.assert_allclose(later[2:], now[:-2], atol=1e-12)
        assert not np.allclose(later[:-2], now[2:])
    else:  # tail to head
        np.testing.assert_allclose(later[:-2], now[2:], atol=1e-12)
        assert not np.allclose(later[2:], now[:-2])


@given(st.floats(-50.0, 50.0), st.sampled_from(GAITS))
def test_joint_angles_is_gait_angles_at_phase_two_pi_omega_t(t: float, gait: str) -> None:
    a1, b1 = joint_angles(gait, t, P)
    a2, b2 = gait_angles(gait, 2 * math.pi * P.omega * t, P, roll_angle=P.roll_speed * t)
    np.testing.assert_allclose(a1, a2, atol=1e-12)
    np.testing.assert_allclose(b1, b2, atol=1e-12)


def test_phase_accumulator_keeps_the_body_continuous_through_an_omega_change() -> None:
    dt, phase = 0.01, 0.0
    previous, _ = gait_angles("lateral_undulation", phase, P)
    worst = 0.0
    for k in range(400):
        omega = 0.5 if k < 200 else 2.0  # a 4x jump in frequency mid-run
        phase += 2 * math.pi * omega * dt
        alpha, _ = gait_angles("lateral_undulation", phase, P)
        worst = max(worst, float(np.max(np.abs(alpha - previous))))
        previous = alpha
    # |dalpha| <= A |dphase| per tick: no jump, even at the change.
    assert worst <= P.A * 2 * math.pi * 2.0 * dt + 1e-12


def test_gait_angles_vectorises_over_phase() -> None:
    phases = np.linspace(0, 2 * math.pi, 12).reshape(3, 4)
    for gait in GAITS:
        alpha, beta = gait_angles(gait, phases, P, roll_angle=phases)
        assert alpha.shape == beta.shape == (3, 4, 5)
        single, _ = gait_angles(gait, phases[1, 2], P, roll_angle=phases[1, 2])
        np.testing.assert_allclose(alpha[1, 2], single)


@given(st.floats(0.0, 2 * math.pi), st.sampled_from(GAITS))
def test_gait_rates_match_finite_differences(phase: float, gait: str) -> None:
    h = 1e-6
    dphase = 2 * math.pi * P.omega * h
    a_p, b_p = gait_angles(gait, phase + dphase, P, roll_angle=P.roll_speed * h)
    a_m, b_m = gait_angles(gait, phase - dphase, P, roll_angle=-P.roll_speed * h)
    da, db = gait_rates(gait, phase, P)
    np.testing.assert_allclose(da, (a_p - a_m) / (2 * h), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(db, (b_p - b_m) / (2 * h), rtol=1e-5, atol=1e-7)


def test_gait_morphologies_and_amplitudes() -> None:
    assert gait_morphology("lateral_undulation") == "planar"
    assert gait_morphology("sidewinding") == gait_morphology("rolling") == "sidewinding"
    assert gait_morphology("twisting") is None
    np.testing.assert_allclose(gait_amplitudes("sidewinding", P), [20 * D, 50 * D, 20 * D, 50 * D, 20 * D])
    np.testing.assert_array_equal(gait_amplitudes("twisting", P), np.zeros(5))
    with pytest.raises(ValueError, match="gait"):
        gait_morphology("slithering")


def test_morphologies_relative_and_absolute_roll() -> None:
    assert MORPHOLOGIES["planar"] == (0, 0, 0, 0, 0)
    assert MORPHOLOGIES["sidewinding"] == (90, 0, -90, 0, 90)
    rel = relative_roll(np.radians(MORPHOLOGIES["sidewinding"]))
    np.testing.assert_allclose(np.degrees(rel), [90, -90, -90, 90, 90])
    np.testing.assert_allclose(np.degrees(absolute_roll(rel)), [90, 0, -90, 0, 90])
    np.testing.assert_allclose(np.degrees(morphology_beta("sidewinding", 7)), [90, 0, -90, 0, 90, 0, -90])


@given(st.lists(st.floats(-10, 10), min_size=1, max_size=8))
def test_absolute_roll_inverts_relative_roll(beta: list[float]) -> None:
    np.testing.assert_allclose(absolute_roll(relative_roll(beta)), beta, atol=1e-12)


@given(st.integers(1, 8), st.integers(1, 3), st.integers(0, 2**32 - 1))
def test_relative_roll_of_a_batch_is_each_row_minus_its_left_neighbour(n: int, rows: int, seed: int) -> None:
    beta = np.random.default_rng(seed).uniform(-3, 3, size=(rows, n))
    rel = relative_roll(beta)
    assert rel.shape == (rows, n)
    np.testing.assert_array_equal(rel[:, 0], beta[:, 0])
    np.testing.assert_array_equal(rel[:, 1:], beta[:, 1:] - beta[:, :-1])
    np.testing.assert_array_equal(relative_roll(beta[0]), rel[0])


@pytest.mark.parametrize(("field", "value"), [("A", -0.1), ("omega", math.nan), ("G", -1.0)])
def test_gait_params_reject_bad_values_naming_the_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        GaitParams(**{field: value})


@pytest.mark.parametrize("gait", GAITS)
def test_every_gait_function_refuses_zero_joints_naming_the_field(gait: str) -> None:
    # gait_rates and gait_amplitudes used to divide by zero or return empty arrays instead.
    params = GaitParams()
    for call in (
        lambda: gait_angles(gait, 0.0, params, n_joints=0),
        lambda: gait_rates(gait, 0.0, params, n_joints=0),
        lambda: gait_amplitudes(gait, params, n_joints=0),
    ):
        with pytest.raises(ValueError, match="n_joints must be >= 1, got 0"):
            call()


def _vertical_phases(flip: bool) -> np.ndarray:
    """Phase of each vertical joint's (0, 2, 4) wave in the common frame (bends read in the reference plane
    of their kind, +90 deg), fitted over one period as A sin(2 pi f t + phase)."""
    p = GaitParams(name="sidewinding", A_h=60 * D, A_v=30 * D, xi=1.2, omega=0.2, flip_compensation=flip)
    t = np.linspace(0.0, 5.0, 501)
    alpha, beta = joint_angles("sidewinding", t, p)
    common = common_frame_bends(alpha, beta)
    return np.array([fit_sinusoid(t, common[:, i], frequency_hz=0.2).phase for i in (0, 2, 4)])


def test_flip_compensation_turns_the_vertical_arch_into_a_travelling_wave() -> None:
    np.testing.assert_array_equal(plane_flip_signs(morphology_beta("sidewinding")), [1, 1, -1, 1, 1])
    step = 2 * math.pi * 1.2 * 2 / 5  # 2 pi xi / N per joint, two joints apart
    wrap = lambda x: np.angle(np.exp(1j * np.asarray(x)))  # noqa: E731
    # Paper's pattern as written: joint 2's plane is turned by 180 deg, so its wave is shifted by pi. The
    # spatial step of 0.96 pi plus that pi leaves the three vertical joints within 0.08 pi: an arch.
    plain = _vertical_phases(False)
    np.testing.assert_allclose(wrap(np.diff(plain)), wrap(-step + math.pi * np.array([1, -1])), atol=1e-6)
    assert np.abs(wrap(plain - plain[0])).max() < 0.1 * math.pi
    # Compensated: the phase falls by 2 pi xi / N per joint (t enters as -2 pi omega t), a travelling wave.
    comp = _vertical_phases(True)
    np.testing.assert_allclose(wrap(np.diff(comp)), wrap(np.full(2, -step)), atol=1e-6)
    # the horizontal joints and every amplitude are untouched; only joint 2's sign changes
    p = GaitParams(name="sidewinding", xi=1.2)
    a0, _ = gait_angles("sidewinding", 0.7, p)
    a1, _ = gait_angles("sidewinding", 0.7, p, flip_compensation=True)
    np.testing.assert_allclose(a1, a0 * [1, 1, -1, 1, 1], atol=0)
    np.testing.assert_array_equal(gait_amplitudes("sidewinding", replace(p, flip_compensation=True)),
                                  gait_amplitudes("sidewinding", p))
    # lateral undulation runs in one plane: nothing to compensate
    lu0, _ = gait_angles("lateral_undulation", 0.7, P)
    lu1, _ = gait_angles("lateral_undulation", 0.7, P, flip_compensation=True)
    np.testing.assert_array_equal(lu0, lu1)


@given(st.floats(0.0, 2 * math.pi), st.sampled_from(["sidewinding", "rolling"]))
def test_gait_rates_follow_flip_compensation(phase: float, gait: str) -> None:
    p = replace(P, flip_compensation=True)
    h = 1e-6
    dphase = 2 * math.pi * p.omega * h
    a_p, _ = gait_angles(gait, phase + dphase, p)
    a_m, _ = gait_angles(gait, phase - dphase, p)
    da, _ = gait_rates(gait, phase, p)
    np.testing.assert_allclose(da, (a_p - a_m) / (2 * h), rtol=1e-5, atol=1e-7)


def test_plane_flip_signs_reads_each_kind_against_its_reference_plane() -> None:
    np.testing.assert_array_equal(plane_flip_signs(np.radians([0, 180, -180, 90, -90, 270, 360])),
                                  [1, -1, -1, 1, -1, -1, 1])
    with pytest.raises(ValueError, match="flip_compensation"):
        GaitParams(flip_compensation=1)  # type: ignore[arg-type]
