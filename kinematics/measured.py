"""What the spool encoders say about the bend angles: the inverse of paper Eq. 1 on the taut cable."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinematics.cables import alpha_from_cable
from kinematics.geometry import DEG, RobotGeometry

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class AlphaEstimate:
    """Per-joint bend estimate from one read of the cable encoders and loads."""

    alpha: FloatArray
    """Estimated bend per joint, radians."""
    lo: FloatArray
    """Smallest bend the cable readings allow (the right cable's inverse of Eq. 1), radians."""
    hi: FloatArray
    """Largest bend the cable readings allow (the left cable's inverse of Eq. 1), radians."""
    taut_side: tuple[str, ...]
    """Which cable the estimate came from: ``"left"``, ``"right"``, ``"both"``, or ``"band"`` (neither)."""


def estimate_alpha(
    left_m: npt.ArrayLike,
    right_m: npt.ArrayLike,
    load_left: npt.ArrayLike,
    load_right: npt.ArrayLike,
    alpha_cmd: npt.ArrayLike,
    *,
    geometry: RobotGeometry,
    tol_rad: float = 0.5 * DEG,
    load_margin: float = 2.0,
) -> AlphaEstimate:
    """Bend angle from the taut cable (inverse of Eq. 1), and which cable it came from.

    A slack cable is longer than Eq. 1 wants, so the left cable's reading over-estimates alpha and the
    right one's under-estimates it: the true angle lies in [alpha_r, alpha_l]. If both readings agree
    (both cables taut) their mean is used ("both"). Otherwise the cable pulling harder (reel-in Present
    Load larger by ``load_margin`` percent) is the taut one. With no load difference the joint is free
    between the two readings and the command clipped into that interval is reported ("band").
    """
    a_l = alpha_from_cable(np.asarray(left_m, dtype=np.float64), "left", geometry)
    a_r = alpha_from_cable(np.asarray(right_m, dtype=np.float64), "right", geometry)
    lo, hi = np.minimum(a_l, a_r), np.maximum(a_l, a_r)
    # Loads are signed with positive = reel-in torque, i.e. tension on that cable.
    dl = np.maximum(np.asarray(load_left, dtype=np.float64), 0.0) - np.maximum(
        np.asarray(load_right, dtype=np.float64), 0.0
    )
    cmd = np.asarray(alpha_cmd, dtype=np.float64)
    out = np.empty_like(a_l)
    sides: list[str] = []
    for i in range(len(a_l)):
        if hi[i] - lo[i] <= tol_rad:
            out[i], side = 0.5 * (a_l[i] + a_r[i]), "both"
        elif dl[i] > load_margin:
            out[i], side = a_l[i], "left"
        elif dl[i] < -load_margin:
            out[i], side = a_r[i], "right"
        else:
            out[i], side = min(max(cmd[i], lo[i]), hi[i]), "band"
        sides.append(side)
    return AlphaEstimate(alpha=out, lo=lo, hi=hi, taut_side=tuple(sides))
