"""Motor-speed feasibility: refuse a gait that asks a servo for more speed than it has.

Policy: refuse, never clamp. The message names the field, the bound and the value, and the bound is
the largest omega_hz (or roll speed) the motors can follow at the other requested parameters. Example:
the paper's sidewinding "4 Hz" at A_V = 30 deg needs the spool far faster than the 2XL430's no-load
speed, so it is refused with the feasible omega in the message.
"""

from __future__ import annotations

import math
from dataclasses import replace

import kinematics as kin

CABLE_MODEL = kin.CABLE_MOTOR_MODEL
ROLL_MODEL = kin.ROLL_MOTOR_MODEL


def max_speeds(margin: float) -> tuple[float, float]:
    """Usable speed of the cable and roll motors, rad/s (``margin`` x no-load speed)."""
    table = kin.MOTOR_MAX_SPEED_RAD_S
    return margin * float(table[CABLE_MODEL]), margin * float(table[ROLL_MODEL])


def _peaks(g: kin.GaitParams, geometry: kin.RobotGeometry) -> tuple[float, float]:
    cable, roll = kin.peak_motor_speeds(g.name, g, geometry)
    return float(cable), float(roll)


def feasibility_problem(
    g: kin.GaitParams, *, geometry: kin.RobotGeometry, margin: float
) -> tuple[str, str] | None:
    """None if every motor can follow ``g``; else (field, message naming field, bound, value)."""
    cable_max, roll_max = max_speeds(margin)
    cable, roll = _peaks(g, geometry)
    if cable > cable_max * (1 + 1e-9) and g.omega != 0.0:
        # Cable speed scales with |omega| at a fixed wave shape.
        per_hz, _ = _peaks(replace(g, omega=1.0), geometry)
        bound = math.floor((cable_max / per_hz if per_hz > 0 else 0.0) * 1000) / 1000
        return "omega_hz", (
            f"omega_hz must be <= {bound:g} for {g.name} at {_amp_text(g)} (cable motor {CABLE_MODEL} "
            f"peak {cable:.2f} rad/s > usable {cable_max:.2f} rad/s = {margin:g} x no-load speed), "
            f"got {abs(g.omega):g}"
        )
    if cable > cable_max * (1 + 1e-9):
        return (
            "gait",
            f"gait {g.name} needs cable motor speed {cable:.2f} rad/s > usable {cable_max:.2f} rad/s",
        )
    if roll > roll_max * (1 + 1e-9):
        if g.roll_speed != 0.0:
            _, per_deg = _peaks(replace(g, roll_speed=math.radians(1.0)), geometry)
            bound = math.floor((roll_max / per_deg if per_deg > 0 else 0.0) * 100) / 100
            return "roll_speed_deg_s", (
                f"roll_speed_deg_s must be <= {bound:g} for {g.name} (rolling-base motor {ROLL_MODEL} "
                f"peak {roll:.2f} rad/s > usable {roll_max:.2f} rad/s = {margin:g} x no-load speed), "
                f"got {abs(math.degrees(g.roll_speed)):g}"
            )
        return (
            "gait",
            f"gait {g.name} needs rolling motor speed {roll:.2f} rad/s > usable {roll_max:.2f} rad/s",
        )
    return None


_SHAPE_PARAMS = (
    ("A", "A_deg"), ("A_h", "A_h_deg"), ("A_v", "A_v_deg"), ("xi", "xi"), ("offset", "offset_deg"),
)
"""The wave-shape parameters a feasibility message quotes (those the gait uses), with their API names."""


def _amp_text(g: kin.GaitParams) -> str:
    """The gait's wave shape in user units, e.g. ``A_deg=60, xi=1.1`` (its own ``Gait.params``; the
    offset only when set)."""
    used = {r.attr for r in kin.get_gait(g.name).params}
    parts = []
    for attr, field in _SHAPE_PARAMS:
        value = getattr(g, attr)
        if attr in used and not (attr == "offset" and value == 0.0):
            parts.append(f"{field}={math.degrees(value) if field.endswith('_deg') else value:g}")
    return ", ".join(parts)
