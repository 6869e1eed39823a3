"""Peak motor speeds of a gait (paper Eqs. 1, 2, 4, 6, 7, 9) against the servos' no-load speeds."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from kinematics import (
    GAITS,
    MOTOR_MAX_SPEED_RAD_S,
    GaitParams,
    RobotGeometry,
    compliant_cable_lengths,
    gait_amplitudes,
    joint_angles,
    max_gait_frequency_hz,
    max_roll_speed,
    peak_motor_speeds,
)

pytestmark = pytest.mark.unit

GEOM = RobotGeometry()
D = math.pi / 180


def _brute_force_cable_speed(gait: str, params: GaitParams) -> float:
    """Independent estimate: finite differences in time of the commanded cable lengths over one period."""
    period = 1.0 / abs(params.omega)
    t = np.linspace(0.0, period, 40001)
    alpha, _ = joint_angles(gait, t, params)
    left, right = compliant_cable_lengths(alpha, gait_amplitudes(gait, params), params.G, GEOM)
    dt = t[1] - t[0]
    rate = max(np.abs(np.diff(left, axis=0)).max(), np.abs(np.diff(right, axis=0)).max()) / dt
    return float(rate / GEOM.pulley_radius_m)


@pytest.mark.parametrize("gait", ["lateral_undulation", "sidewinding", "rolling"])
@pytest.mark.parametrize("G", [0.0, 0.5, 1.0])
def test_peak_cable_speed_matches_finite_differences(gait: str, G: float) -> None:
    params = GaitParams(A=60 * D, xi=1.1, omega=0.3, G=G, A_h=60 * D, A_v=30 * D)
    cable, roll = peak_motor_speeds(gait, params, GEOM)
    assert cable == pytest.approx(_brute_force_cable_speed(gait, params), rel=2e-3)
    assert roll == 0.0  # rolling bases hold still outside twisting


def test_compliance_raises_the_cable_speed() -> None:
    params = GaitParams(A=60 * D, omega=0.3)
    stiff, _ = peak_motor_speeds("lateral_undulation", params, GEOM)
    soft, _ = peak_motor_speeds("lateral_undulation", dataclasses.replace(params, G=1.0), GEOM)
    assert soft > stiff  # slack bands pay out at l0, steeper than Eq. 1


def test_papers_rolling_trial_is_beyond_the_2xl430() -> None:
    # Paper Sec. IV-A: rolling with A = 60 deg, xi = 1.2, "4 Hz".
    params = GaitParams(A=60 * D, xi=1.2, omega=4.0)
    cable, _ = peak_motor_speeds("rolling", params, GEOM)
    assert cable > 5 * MOTOR_MAX_SPEED_RAD_S["2XL430-W250"]
    f_max = max_gait_frequency_hz("rolling", params, GEOM)
    assert f_max < 1.0
    at_limit, _ = peak_motor_speeds("rolling", dataclasses.replace(params, omega=f_max), GEOM)
    assert at_limit == pytest.approx(MOTOR_MAX_SPEED_RAD_S["2XL430-W250"], rel=1e-9)


def test_peak_speed_scales_with_frequency_and_ignores_its_sign() -> None:
    params = GaitParams(omega=0.2)
    base, _ = peak_motor_speeds("sidewinding", params, GEOM)
    double, _ = peak_motor_speeds("sidewinding", dataclasses.replace(params, omega=-0.4), GEOM)
    assert double == pytest.approx(2 * base, rel=1e-6)


def test_twisting_needs_roll_speed_times_the_gear() -> None:
    params = GaitParams(roll_speed=22.5 * D)  # the paper's fastest twisting trial
    cable, roll = peak_motor_speeds("twisting", params, GEOM)
    assert cable == 0.0
    assert roll == pytest.approx(13 * 22.5 * D)
    assert roll < MOTOR_MAX_SPEED_RAD_S["XC330-T288"]  # feasible, as the paper's trials were
    assert max_roll_speed(GEOM) == pytest.approx(MOTOR_MAX_SPEED_RAD_S["XC330-T288"] / 13)
    assert max_gait_frequency_hz("twisting", params, GEOM) == math.inf


def test_default_gait_params_are_feasible() -> None:
    params = GaitParams()
    for gait in GAITS:
        cable, roll = peak_motor_speeds(gait, params, GEOM)
        assert cable < MOTOR_MAX_SPEED_RAD_S["2XL430-W250"]
        assert roll < MOTOR_MAX_SPEED_RAD_S["XC330-T288"]


@pytest.mark.parametrize("gait", ["sidewinding", "rolling"])
def test_flip_compensation_needs_the_same_motor_speeds(gait: str) -> None:
    # Negating one joint's bend mirrors its cables (Eq. 1: L_l(alpha) = L_r(-alpha)): same peak speeds.
    params = GaitParams(A=60 * D, A_h=60 * D, A_v=30 * D, xi=1.2, omega=0.3, G=0.5)
    flipped = dataclasses.replace(params, flip_compensation=True)
    assert peak_motor_speeds(gait, flipped, GEOM) == pytest.approx(peak_motor_speeds(gait, params, GEOM))
