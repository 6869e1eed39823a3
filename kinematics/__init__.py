"""kinematics: the Morphing MILR paper's equations in numpy (no I/O, threads or clocks).

Radians and metres throughout; array functions broadcast. Beta is the ABSOLUTE bending-plane angle in the
head frame; rolling bases are commanded relative (beta_rel_i = beta_i - beta_(i-1)). See docs/kinematics.md.
"""

from __future__ import annotations

from kinematics.analysis import (
    FrequencyEstimate,
    PhaseDrift,
    SineFit,
    SpatialFit,
    WaveFit,
    estimate_frequency,
    fit_gait_wave,
    fit_roll_speeds,
    fit_sinusoid,
    fit_spatial_frequency,
    phase_drift,
)
from kinematics.cables import (
    alpha_from_cable,
    alpha_from_cables,
    cable_length_slopes,
    cable_lengths,
    compliant_cable_lengths,
    compliant_cable_slopes,
)
from kinematics.feasibility import (
    RAMP_CHANNELS,
    RAMP_RESERVE,
    RampLimits,
    max_gait_frequency_hz,
    max_roll_speed,
    peak_motor_speeds,
    ramp_limits,
)
from kinematics.forward import body_frame, body_points, forward_kinematics, module_centres
from kinematics.gaits import (
    GAITS,
    GaitName,
    GaitParams,
    gait_amplitudes,
    gait_angles,
    gait_morphology,
    gait_peak_bends,
    gait_rates,
    joint_angles,
)
from kinematics.geometry import DEG, RobotGeometry
from kinematics.measured import (
    DEFAULT_THRESHOLDS,
    TAUT_SIDES,
    AlphaEstimate,
    MeasurementThresholds,
    estimate_alpha,
)
from kinematics.morphology import (
    MORPHOLOGIES,
    absolute_roll,
    common_frame_bends,
    morphology_beta,
    plane_flip_signs,
    relative_roll,
)
from kinematics.motors import (
    CABLE_MOTOR_MODEL,
    DEFAULT_SPEED_MARGIN,
    MOTOR_MAX_SPEED_RAD_S,
    MOTOR_NO_LOAD_RPM,
    ROLL_MOTOR_MODEL,
)
from kinematics.transitions import (
    MODE_PHASES,
    PHASE_NAMES,
    STRAIGHT_TOL_RAD,
    TRANSITION_MODES,
    Transition,
    TransitionLimits,
    TransitionPhase,
    joints_straight,
    max_bend_rate,
    max_roll_rate,
    plan_transition,
)

virtual_chassis = body_frame
"""Alias: the body frame is the snake-robotics "virtual chassis"."""

__all__ = [
    "CABLE_MOTOR_MODEL",
    "DEFAULT_SPEED_MARGIN",
    "DEFAULT_THRESHOLDS",
    "DEG",
    "GAITS",
    "MODE_PHASES",
    "MORPHOLOGIES",
    "MOTOR_MAX_SPEED_RAD_S",
    "MOTOR_NO_LOAD_RPM",
    "PHASE_NAMES",
    "RAMP_CHANNELS",
    "RAMP_RESERVE",
    "ROLL_MOTOR_MODEL",
    "STRAIGHT_TOL_RAD",
    "TAUT_SIDES",
    "TRANSITION_MODES",
    "AlphaEstimate",
    "FrequencyEstimate",
    "GaitName",
    "GaitParams",
    "MeasurementThresholds",
    "PhaseDrift",
    "RampLimits",
    "RobotGeometry",
    "SineFit",
    "SpatialFit",
    "Transition",
    "TransitionLimits",
    "TransitionPhase",
    "WaveFit",
    "absolute_roll",
    "alpha_from_cable",
    "alpha_from_cables",
    "body_frame",
    "body_points",
    "cable_length_slopes",
    "cable_lengths",
    "common_frame_bends",
    "compliant_cable_lengths",
    "compliant_cable_slopes",
    "estimate_alpha",
    "estimate_frequency",
    "fit_gait_wave",
    "fit_roll_speeds",
    "fit_sinusoid",
    "fit_spatial_frequency",
    "forward_kinematics",
    "gait_amplitudes",
    "gait_angles",
    "gait_morphology",
    "gait_peak_bends",
    "gait_rates",
    "joint_angles",
    "joints_straight",
    "max_bend_rate",
    "max_gait_frequency_hz",
    "max_roll_rate",
    "max_roll_speed",
    "module_centres",
    "morphology_beta",
    "peak_motor_speeds",
    "phase_drift",
    "plan_transition",
    "plane_flip_signs",
    "ramp_limits",
    "relative_roll",
    "virtual_chassis",
]
