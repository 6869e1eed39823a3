"""Servo speed facts shared by the transition planner and the server's feasibility check."""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType

RPM = 2.0 * math.pi / 60.0
"""One rev/min in rad/s."""

CABLE_MOTOR_MODEL = "2XL430-W250"
"""Dual-axis servo that spools both cables of one bending joint (paper, Bilateral Cable Actuation)."""
ROLL_MOTOR_MODEL = "XC330-T288"
"""Servo that turns a rolling base through the 1:13 worm gear (paper, Rolling Base Design)."""

# No-load output-shaft speeds at the robot's 12 V supply (paper Table I: 12 V), from the ROBOTIS e-manual:
#   2XL430-W250: 47 rpm @ 9 V, 57 rpm @ 11.1 V, 61 rpm @ 12 V
#     (https://emanual.robotis.com/docs/en/dxl/x/2xl430-w250/, "No Load Speed").
#   XC330-T288: 52 rpm @ 9 V, 65 rpm @ 11.1 V, 71 rpm @ 12 V; stall 0.92 N.m @ 11.1 V, matching the
#     paper's "0.92 Nm" (e-manual X330 comparison table, https://emanual.robotis.com/docs/en/dxl/x/xl330-m288/).
#     103 rpm is the XL330-M288 at 5 V, not the XC330-T288.
# No-load speed is an upper bound: under load a servo is slower, so callers apply a margin.
MOTOR_NO_LOAD_RPM: Mapping[str, float] = MappingProxyType({"2XL430-W250": 61.0, "XC330-T288": 71.0})
"""No-load speed at 12 V of each servo model's output shaft, rev/min (ROBOTIS e-manual)."""

MOTOR_MAX_SPEED_RAD_S: Mapping[str, float] = MappingProxyType(
    {name: rpm * RPM for name, rpm in MOTOR_NO_LOAD_RPM.items()}
)
"""No-load speed at 12 V of each servo model's output shaft, rad/s: about 6.39 (2XL430) and 7.44 (XC330)."""

DEFAULT_SPEED_MARGIN = 0.5
"""Fraction of no-load speed that planned motion may use by default: leaves headroom for load and tracking."""
