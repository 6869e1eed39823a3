"""What the spool encoders and loads say about the bend angles: paper Eq. 1 inverted on a taut cable,
and nothing when no cable is known to be taut.

Per joint, each cable's reading inverted through Eq. 1 (``alpha_from_cable``) bounds the angle: cables
only pull, a slack cable is longer than Eq. 1 wants, so the left reading alpha_l is an upper bound and
the right reading alpha_r a lower bound, and the true angle lies in [alpha_r, alpha_l]. The angle is
known only where a cable is known to be taut (the joint rests on that cable's edge of the interval).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinematics.cables import alpha_from_cable
from kinematics.geometry import DEG, RobotGeometry

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

TAUT_SIDES = ("left", "right", "both", "none")
"""The values of :attr:`AlphaEstimate.taut_side`."""


@dataclass(frozen=True)
class MeasurementThresholds:
    """When a joint's angle counts as measured (see :func:`estimate_alpha`). CALIBRATE on the robot.

    The defaults are set against the emulator's tension -> Present Load model
    (``hardware/emulator/plant.py``): load % = 100 x tension x spool radius / stall torque, i.e.
    0.667 % per newton with the 10 mm spool and the 2XL430's 1.5 N m. A taut cable always carries
    the 0.5 N pretension, 0.33 % (it reads 0.3 %: Present Load counts in 0.1 %), plus what it holds
    against the joint's passive stiffness and any external torque; a slack cable reads 0. The old 2 %
    margin (3 N of tension) therefore never identified a cable taut on pretension alone.
    """

    band_tol_deg: float = 0.5
    """Both readings within this of each other: both cables taut. Covers the tick quantization of two
    cables (one tick is 15 um of cable: 0.12 deg per cable at 60 deg of bend, 0.18 deg at 70 deg) and
    the small following lag of the two spools; a real gap between the cables is wider."""
    taut_load_pct: float = 0.2
    """A cable is taut only if its reel-in Present Load is at least this (percent of stall torque).
    Two counts of 0.1 %: above one count of quantization, below the 0.3 % the emulator's 0.5 N
    pretension reads. On the robot: set it above the largest load a slack cable reads (at rest and
    with its spool moving), and check the real pretension reads above it."""
    load_margin_pct: float = 0.2
    """... and its load exceeds the other cable's by at least this (percent), so that two cables
    reading alike (noise, or a spool's own friction while it moves) never name one of them taut. With
    the readings apart by more than ``band_tol_deg`` only one cable can be on its edge, and the other
    reads 0 in the emulator."""

    def __post_init__(self) -> None:
        for name in ("band_tol_deg", "taut_load_pct", "load_margin_pct"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
                    and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.load_margin_pct <= 0:
            raise ValueError(
                f"load_margin_pct must be > 0 (otherwise both cables could be named taut), "
                f"got {self.load_margin_pct!r}"
            )

    @property
    def band_tol_rad(self) -> float:
        """``band_tol_deg`` in radians."""
        return self.band_tol_deg * DEG


DEFAULT_THRESHOLDS = MeasurementThresholds()


@dataclass(frozen=True)
class AlphaEstimate:
    """Per-joint bend angles as the cable readings and loads allow (all arrays have one entry per joint)."""

    alpha: FloatArray
    """The measured bend, radians; NaN where the joint is not observable (publish it as null)."""
    lo: FloatArray
    """Lower end of the interval the readings allow, radians. Where observable it is the estimate
    (one cable taut) or the smaller of the two readings, which lie within ``band_tol_deg`` (both)."""
    hi: FloatArray
    """Upper end of that interval, radians. Unobservable: the left cable's inverse of Eq. 1."""
    observable: BoolArray
    """True where the angle is known: both readings agree, or one cable is known taut from its load."""
    taut_side: tuple[str, ...]
    """Which cable the estimate came from: ``"left"``, ``"right"``, ``"both"``, or ``"none"`` (not
    observable: the joint is somewhere in [lo, hi])."""

    def nearest_allowed(self, reference: npt.ArrayLike) -> FloatArray:
        """The estimate where observable, elsewhere ``reference`` clipped into [lo, hi].

        For uses that need some angle the readings allow (a hold pose that must not snap the body).
        It is NOT a measurement: never publish it as one.
        """
        ref = np.broadcast_to(np.asarray(reference, dtype=np.float64), self.alpha.shape)
        return np.where(self.observable, self.alpha, np.clip(ref, self.lo, self.hi))


def _shaped(a: FloatArray, shape: tuple[int, ...]) -> FloatArray:
    return a if a.shape == shape else np.broadcast_to(a, shape)


def estimate_alpha(
    left_m: npt.ArrayLike,
    right_m: npt.ArrayLike,
    load_left: npt.ArrayLike,
    load_right: npt.ArrayLike,
    alpha_cmd: npt.ArrayLike | None = None,
    *,
    geometry: RobotGeometry,
    thresholds: MeasurementThresholds = DEFAULT_THRESHOLDS,
) -> AlphaEstimate:
    """Bend angle from the taut cable (paper Eq. 1 inverted), or not observable.

    ``left_m``, ``right_m``: measured cable lengths across each joint, metres. ``load_left``,
    ``load_right``: Present Load in percent of stall torque, signed so that + is reel-in torque
    (tension), as ``hardware.robot.MilrRobot.read`` reports them; a negative load is no tension.
    ``alpha_cmd`` is ignored: the command never enters the measurement (the parameter stays so that
    positional callers keep working).

    Per joint, with alpha_l = Eq. 1^-1(left) and alpha_r = Eq. 1^-1(right) (``alpha_from_cable``)
    and the reel-in loads p_l, p_r (negative read as 0):

    1. alpha_l - alpha_r <= ``band_tol_deg``: both cables taut ("both"), alpha = their mean, [lo, hi]
       the two readings. This includes crossed readings (alpha_l < alpha_r), which inextensible
       cables allow only when both are stretched over-tight.
    2. Otherwise at most one cable can be on its edge. The left one is taut if p_l >=
       ``taut_load_pct`` and p_l - p_r >= ``load_margin_pct``: alpha = lo = hi = alpha_l ("left");
       the right likewise with alpha_r ("right").
    3. Otherwise: not observable ("none"), alpha NaN, [lo, hi] = [alpha_r, alpha_l].

    The module stops bound the angle too: alpha, lo and hi are clipped to +-``geometry.bend_limit_rad``.
    A NaN length gives "none" with a NaN interval. At G = 0 (Eq. 2 gives Eq. 1's exact lengths) both
    readings agree and every joint is observable.
    """
    del alpha_cmd  # kept in the signature only
    th = thresholds
    a_l = np.atleast_1d(alpha_from_cable(np.asarray(left_m, dtype=np.float64), "left", geometry))
    a_r = np.atleast_1d(alpha_from_cable(np.asarray(right_m, dtype=np.float64), "right", geometry))
    # Broadcasting is only needed for mixed shapes (a scalar load, say); it costs more than the
    # arithmetic for one robot's joints, which the gait loop estimates every tick.
    if a_l.shape != a_r.shape:
        a_l, a_r = np.broadcast_arrays(a_l, a_r)
    p_l = _shaped(np.maximum(np.asarray(load_left, dtype=np.float64), 0.0), a_l.shape)
    p_r = _shaped(np.maximum(np.asarray(load_right, dtype=np.float64), 0.0), a_l.shape)
    width = a_l - a_r
    both = width <= th.band_tol_rad
    left = ~both & (p_l >= th.taut_load_pct) & (p_l - p_r >= th.load_margin_pct) & np.isfinite(width)
    right = ~both & ~left & (p_r >= th.taut_load_pct) & (p_r - p_l >= th.load_margin_pct) & np.isfinite(width)
    nan = np.full(a_l.shape, np.nan)
    # The module stops bound the angle too: whatever the cables say, it lies within +-bend_limit.
    limit = geometry.bend_limit_rad
    alpha = np.clip(np.where(both, 0.5 * (a_l + a_r), np.where(left, a_l, np.where(right, a_r, nan))),
                    -limit, limit)
    lo = np.where(left | right, alpha, np.clip(np.minimum(a_l, a_r), -limit, limit))
    hi = np.where(left | right, alpha, np.clip(np.maximum(a_l, a_r), -limit, limit))
    observable = both | left | right
    sides = ["both" if b else "left" if lt else "right" if rt else "none"
             for b, lt, rt in zip(both.ravel().tolist(), left.ravel().tolist(), right.ravel().tolist(),
                                  strict=True)]
    return AlphaEstimate(
        alpha=alpha.astype(np.float64),
        lo=lo.astype(np.float64),
        hi=hi.astype(np.float64),
        observable=np.asarray(observable, dtype=np.bool_),
        taut_side=tuple(sides),
    )
