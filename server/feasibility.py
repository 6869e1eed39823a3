"""Motor-speed feasibility: refuse a gait that asks a servo for more speed than it has.

Policy (documented in docs/api.md): REFUSE, never clamp. ``PUT``/``PATCH /api/gait`` answer 422
naming the field, the bound and the value, and the bound is the largest omega_hz (or roll
speed) the motors can follow at the other requested parameters. The robot keeps doing what it
did. Example: the paper's sidewinding "4 Hz" at A_V = 30 deg needs the spool far faster than
the 2XL430's no-load speed, so it is refused with the feasible omega in the message.
"""

from __future__ import annotations

import math
from dataclasses import replace

import kinematics as kin
from server.commands import GaitSetting

CABLE_MODEL = "2XL430-W250"
ROLL_MODEL = "XC330-T288"


def _peaks(g: GaitSetting, geometry: kin.RobotGeometry) -> tuple[float, float]:
    from server.controller import to_params

    cable, roll = kin.peak_motor_speeds(g.name, to_params(g), geometry)
    return float(cable), float(roll)


def max_speeds(margin: float) -> tuple[float, float]:
    """Usable speed of the cable and roll motors, rad/s (``margin`` x no-load speed)."""
    table = kin.MOTOR_MAX_SPEED_RAD_S
    return margin * float(table[CABLE_MODEL]), margin * float(table[ROLL_MODEL])


def check_feasible(
    g: GaitSetting, *, geometry: kin.RobotGeometry, margin: float
) -> str | None:
    """None if every motor can follow ``g``; else the 422 message (field, bound, value)."""
    cable_max, roll_max = max_speeds(margin)
    cable, roll = _peaks(g, geometry)
    if cable > cable_max * (1 + 1e-9) and g.omega != 0.0:
        # Cable speed scales with |omega| at a fixed wave shape.
        probe = replace(g, omega=1.0)
        per_hz, _ = _peaks(probe, geometry)
        bound = cable_max / per_hz if per_hz > 0 else 0.0
        bound = math.floor(bound * 1000) / 1000
        amp = _amp_text(g)
        return (
            f"omega_hz must be <= {bound:g} for {g.name} at {amp} (cable motor {CABLE_MODEL} "
            f"peak {cable:.2f} rad/s > usable {cable_max:.2f} rad/s = {margin:g} x no-load speed), "
            f"got {abs(g.omega):g}"
        )
    if cable > cable_max * (1 + 1e-9):
        return f"gait {g.name} needs cable motor speed {cable:.2f} rad/s > usable {cable_max:.2f} rad/s"
    if roll > roll_max * (1 + 1e-9):
        if g.roll_speed != 0.0:
            probe = replace(g, roll_speed=math.radians(1.0))
            _, per_deg = _peaks(probe, geometry)
            bound = roll_max / per_deg if per_deg > 0 else 0.0
            bound = math.floor(bound * 100) / 100
            return (
                f"roll_speed_deg_s must be <= {bound:g} for {g.name} (rolling-base motor {ROLL_MODEL} "
                f"peak {roll:.2f} rad/s > usable {roll_max:.2f} rad/s = {margin:g} x no-load speed), "
                f"got {abs(math.degrees(g.roll_speed)):g}"
            )
        return f"gait {g.name} needs rolling motor speed {roll:.2f} rad/s > usable {roll_max:.2f} rad/s"
    return None


def _amp_text(g: GaitSetting) -> str:
    if g.name == "sidewinding":
        return f"A_h_deg={math.degrees(g.A_h):g}, A_v_deg={math.degrees(g.A_v):g}, xi={g.xi:g}"
    return f"A_deg={math.degrees(g.A):g}, xi={g.xi:g}"
