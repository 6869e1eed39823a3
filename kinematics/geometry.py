"""Robot geometry: the paper's dimensions plus the cable-model constants that must be calibrated."""

from __future__ import annotations

import math
from dataclasses import dataclass

DEG = math.pi / 180.0
"""One degree in radians (the paper and the UI speak degrees; the code speaks radians)."""


@dataclass(frozen=True)
class RobotGeometry:
    """Dimensions of Morphing MILR (paper Table I and Sec. II) and of its bilateral cable joints (Eq. 1).

    ``cable_offset_m``, ``joint_offset_m``, ``pulley_radius_m`` and ``slack_m_per_rad`` are not given in
    the paper: the defaults are placeholders for a 6.5 cm body. CALIBRATE them on the real robot.
    """

    n_joints: int = 5
    """Number of bending joints N (six modules, five joints)."""
    module_length_m: float = 0.70 / 6
    """Length of one module along the body, metres (70 cm body / 6 modules)."""
    diameter_m: float = 0.065
    """Body diameter, metres (paper Table I)."""
    cable_offset_m: float = 0.020
    """Lc of Eq. 1: lateral offset of each cable from the joint axis, metres. Placeholder: calibrate."""
    joint_offset_m: float = 0.020
    """Lj of Eq. 1: axial distance from the joint axis to each cable guide, metres. Placeholder: calibrate.
    At alpha = 0 both exact cable lengths equal 2 Lj."""
    pulley_radius_m: float = 0.010
    """Radius of the 2XL430 cable spools, metres: cable metres = spool radians x this. Placeholder:
    calibrate."""
    slack_m_per_rad: float = 0.032
    """l0 of Eq. 2: slack paid out per radian inside the compliant band, m/rad. Must exceed the largest
    slope of the exact lengths, sqrt(Lc^2 + Lj^2) (0.0283 m/rad for the defaults), so slack is never
    negative. Placeholder: calibrate."""
    bend_limit_rad: float = 70.0 * DEG
    """Largest bend either way before modules collide, radians (paper: 70 deg)."""
    roll_gear_ratio: float = 13.0
    """XC330 turns per rolling-base turn (paper: 1:13 worm gear, non-backdrivable)."""

    def __post_init__(self) -> None:
        if not isinstance(self.n_joints, int) or isinstance(self.n_joints, bool) or self.n_joints < 1:
            raise ValueError(f"n_joints must be an integer >= 1, got {self.n_joints!r}")
        for name in (
            "module_length_m",
            "diameter_m",
            "cable_offset_m",
            "joint_offset_m",
            "pulley_radius_m",
            "slack_m_per_rad",
            "bend_limit_rad",
            "roll_gear_ratio",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not (0 < self.bend_limit_rad < math.pi):
            raise ValueError(f"bend_limit_rad must be in (0, pi), got {self.bend_limit_rad!r}")
        # Eq. 1 is only invertible (and both lengths positive) while atan(Lc/Lj) +- alpha/2 stays in
        # (0, pi/2) over the whole bend range; otherwise a cable would cross the joint axis.
        lo, hi = self.bend_limit_rad / 2, math.pi / 2 - self.bend_limit_rad / 2
        if not (lo < self.cable_angle_rad < hi):
            raise ValueError(
                f"atan(cable_offset_m/joint_offset_m) must lie in ({math.degrees(lo):.1f}, "
                f"{math.degrees(hi):.1f}) deg for a +-{math.degrees(self.bend_limit_rad):.0f} deg bend "
                f"range, "
                f"got {math.degrees(self.cable_angle_rad):.2f} deg (Lc={self.cable_offset_m}, "
                f"Lj={self.joint_offset_m}): a cable length of Eq. 1 would reach zero inside the range"
            )
        if self.slack_m_per_rad <= self.cable_radius_m:
            raise ValueError(
                f"slack_m_per_rad must be > sqrt(Lc^2 + Lj^2) = {self.cable_radius_m:.5f} m/rad (the largest "
                f"slope of Eq. 1) so compliant slack is never negative, got {self.slack_m_per_rad!r}"
            )

    @property
    def cable_radius_m(self) -> float:
        """sqrt(Lc^2 + Lj^2): distance of each cable guide from the joint axis; bounds |dL/dalpha|."""
        return math.hypot(self.cable_offset_m, self.joint_offset_m)

    @property
    def cable_angle_rad(self) -> float:
        """atan(Lc / Lj), the phase offset inside the cosines of Eq. 1."""
        return math.atan2(self.cable_offset_m, self.joint_offset_m)

    @property
    def body_length_m(self) -> float:
        """Length of the straight body, (N + 1) modules, metres."""
        return (self.n_joints + 1) * self.module_length_m
