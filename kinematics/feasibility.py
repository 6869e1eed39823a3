"""Can the servos follow a gait? Peak motor speeds of a gait (paper Eqs. 1, 2, 4, 6, 7, 9) vs servo limits.

Cable spool speed = |dL/dalpha| |dalpha/dt| / pulley radius, with dL/dalpha from the compliant policy
(Eq. 2, so slack bands count at l0). Rolling motor speed = relative base speed x 13 (gear). Compare with
MOTOR_MAX_SPEED_RAD_S: about 6.39 rad/s for the 2XL430-W250 and 7.44 rad/s for the XC330-T288 at 12 V.
Example: the paper's rolling trial, A = 60 deg at "4 Hz", needs roughly 8x the 2XL430's no-load speed with
the default geometry.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from kinematics.cables import compliant_cable_slopes
from kinematics.gaits import GaitParams, gait_angles, gait_peak_bends, gait_rates
from kinematics.geometry import RobotGeometry
from kinematics.motors import CABLE_MOTOR_MODEL, MOTOR_MAX_SPEED_RAD_S, ROLL_MOTOR_MODEL

_DEFAULT = RobotGeometry()
_SAMPLES = 2048


def peak_motor_speeds(
    gait: str, params: GaitParams, geometry: RobotGeometry = _DEFAULT
) -> tuple[float, float]:
    """Peak speeds (cable_motor_rad_s, roll_motor_rad_s) at the motor shafts over one gait cycle.

    Cable: max over joints, both cables and one wave period of |dL/dalpha (Eq. 2)| |dalpha/dt (Eqs. 4, 6, 7)|
    / pulley radius, sampled at 2048 phases. Roll: |roll_speed| x gear ratio for twisting (Eq. 9: every base
    turns at roll_speed relative to its predecessor), else 0 (the bases hold still). Compare with
    ``MOTOR_MAX_SPEED_RAD_S["2XL430-W250"]`` and ``["XC330-T288"]``.
    """
    n = geometry.n_joints
    roll = abs(params.roll_speed) * geometry.roll_gear_ratio if gait == "twisting" else 0.0
    phase = np.linspace(0.0, 2.0 * math.pi, _SAMPLES, endpoint=False)
    alpha, _ = gait_angles(gait, phase, params, n_joints=n)
    dalpha, _ = gait_rates(gait, phase, params, n_joints=n)
    amps = gait_peak_bends(gait, params, n_joints=n)
    slope_l, slope_r = compliant_cable_slopes(alpha, amps, params.G, geometry)
    speed = np.maximum(np.abs(slope_l * dalpha), np.abs(slope_r * dalpha)) / geometry.pulley_radius_m
    return float(speed.max(initial=0.0)), float(roll)


def max_gait_frequency_hz(
    gait: str,
    params: GaitParams,
    geometry: RobotGeometry = _DEFAULT,
    *,
    cable_limit_rad_s: float | None = None,
) -> float:
    """Largest |omega| (Hz) at which the cable spools keep within ``cable_limit_rad_s`` (default: the 2XL430's
    no-load speed) for this gait's amplitudes and G. Spool speed is proportional to |omega| (Eqs. 4, 6, 7),
    so one evaluation at omega = 1 Hz suffices. Infinite when the joints do not move (twisting, A = 0)."""
    limit = MOTOR_MAX_SPEED_RAD_S[CABLE_MOTOR_MODEL] if cable_limit_rad_s is None else cable_limit_rad_s
    per_hz, _ = peak_motor_speeds(gait, replace(params, omega=1.0), geometry)
    return math.inf if per_hz == 0.0 else limit / per_hz


def max_roll_speed(geometry: RobotGeometry = _DEFAULT, *, roll_limit_rad_s: float | None = None) -> float:
    """Largest twisting roll_speed (Eq. 9's omega, rad/s relative per base) the XC330 allows: motor limit over
    the 1:13 gear (paper Sec. II-B)."""
    limit = MOTOR_MAX_SPEED_RAD_S[ROLL_MOTOR_MODEL] if roll_limit_rad_s is None else roll_limit_rad_s
    return limit / geometry.roll_gear_ratio
