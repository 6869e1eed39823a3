"""Joint space <-> motor ticks: the one place the cable and roll conversions live.

Cable motor (pulley radius r, sign s, calibration zero z, straight-body length L0 = L_exact(0)):
    length_m = L0 - s * (ticks - z) * RAD_PER_TICK * r
so, with s = +1, increasing ticks reels the cable in (shortens it).
Rolling-base motor (worm gear ratio g):
    roll_rel_rad = s * (ticks - z) * RAD_PER_TICK / g

Used by MilrRobot and importable by the emulator's plant, so both sides agree on the convention.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from hardware.config import RobotConfig
from hardware.control_table import EXTENDED_POSITION_LIMIT, RAD_PER_TICK
from kinematics import RobotGeometry, cable_lengths

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def straight_cable_length_m(geometry: RobotGeometry) -> float:
    """Cable length across one joint with the body straight (alpha = 0), metres."""
    left, _right = cable_lengths(np.zeros(geometry.n_joints), geometry)
    return float(np.asarray(left, dtype=float)[0])


def cable_ticks(length_m: FloatArray | float, *, zero: npt.ArrayLike, sign: npt.ArrayLike,
                geometry: RobotGeometry, straight_m: float | None = None) -> IntArray:
    """Goal Position (rounded ticks) that makes each cable ``length_m`` long."""
    l0 = straight_cable_length_m(geometry) if straight_m is None else straight_m
    turns = (l0 - np.asarray(length_m, dtype=float)) / (RAD_PER_TICK * geometry.pulley_radius_m)
    return np.asarray(np.rint(np.asarray(zero) + np.asarray(sign) * turns), dtype=np.int64)


def cable_length_m(ticks: npt.ArrayLike, *, zero: npt.ArrayLike, sign: npt.ArrayLike,
                   geometry: RobotGeometry, straight_m: float | None = None) -> FloatArray:
    """Cable length from Present Position ticks, metres."""
    l0 = straight_cable_length_m(geometry) if straight_m is None else straight_m
    delta = (np.asarray(ticks) - np.asarray(zero)) * np.asarray(sign)
    return l0 - delta * RAD_PER_TICK * geometry.pulley_radius_m


def roll_ticks(roll_rel_rad: FloatArray | float, *, zero: npt.ArrayLike, sign: npt.ArrayLike,
               geometry: RobotGeometry) -> IntArray:
    """Goal Position (rounded ticks) of each rolling-base motor for a relative roll angle."""
    turns = np.asarray(roll_rel_rad, dtype=float) * geometry.roll_gear_ratio / RAD_PER_TICK
    return np.asarray(np.rint(np.asarray(zero) + np.asarray(sign) * turns), dtype=np.int64)


def roll_rel_rad(ticks: npt.ArrayLike, *, zero: npt.ArrayLike, sign: npt.ArrayLike,
                 geometry: RobotGeometry) -> FloatArray:
    """Relative roll angle of each rolling base from Present Position ticks, radians."""
    delta = (np.asarray(ticks) - np.asarray(zero)) * np.asarray(sign)
    return delta * RAD_PER_TICK / geometry.roll_gear_ratio


class MotorMap:
    """The conversions of one calibrated config, precomputed per motor (arrays in joint order)."""

    def __init__(self, config: RobotConfig) -> None:
        if config.zeros is None:
            raise ValueError("MotorMap needs a calibrated config (calibration.zeros)")
        self.config = config
        zeros, signs = config.zeros, config.signs
        # The converters' keywords differ (only the cable ones take straight_m), hence Callable[...].
        self._groups: dict[str, tuple[tuple[int, ...], Callable[..., IntArray], Callable[..., FloatArray]]]
        self._groups = {
            "cable_left_m": (config.cable_left_ids, cable_ticks, cable_length_m),
            "cable_right_m": (config.cable_right_ids, cable_ticks, cable_length_m),
            "roll_rel_rad": (config.roll_ids, roll_ticks, roll_rel_rad),
        }
        self._zero = {k: np.array([zeros[i] for i in g[0]], dtype=np.int64) for k, g in self._groups.items()}
        self._sign = {k: np.array([signs[i] for i in g[0]], dtype=np.int64) for k, g in self._groups.items()}
        self.straight_m = straight_cable_length_m(config.geometry)
        """Cable length across a joint with the body straight, metres."""

    def _kw(self, key: str) -> dict[str, Any]:
        kw: dict[str, Any] = {
            "zero": self._zero[key], "sign": self._sign[key], "geometry": self.config.geometry,
        }
        if key != "roll_rel_rad":
            kw["straight_m"] = self.straight_m
        return kw

    def goal_ticks(self, cable_left_m: FloatArray, cable_right_m: FloatArray,
                   roll_rel: FloatArray) -> dict[int, int]:
        """Motor ID -> Goal Position for a joint-space command. ValueError names a bad input."""
        n = self.config.n_joints
        out: dict[int, int] = {}
        for key, value in (("cable_left_m", cable_left_m), ("cable_right_m", cable_right_m),
                           ("roll_rel_rad", roll_rel)):
            a = np.asarray(value, dtype=float)
            if a.shape != (n,):
                raise ValueError(f"{key}: expected {n} values (one per joint), got shape {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{key}: values must be finite, got {a.tolist()}")
            ids, to_ticks, _ = self._groups[key]
            ticks = to_ticks(a, **self._kw(key))
            for j, (mid, t) in enumerate(zip(ids, ticks.tolist(), strict=True)):
                if abs(t) > EXTENDED_POSITION_LIMIT:
                    raise ValueError(
                        f"{key}[{j}]: {a[j]:.6g} needs {t} ticks at motor {mid}, beyond the "
                        f"extended position range +-{EXTENDED_POSITION_LIMIT}"
                    )
                out[mid] = int(t)
        return out

    def decode(self, positions: dict[int, int]) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Present Position per motor ID -> (cable_left_m, cable_right_m, roll_rel_rad)."""
        out = []
        for key, (ids, _, from_ticks) in self._groups.items():
            ticks = np.array([positions[i] for i in ids], dtype=np.int64)
            out.append(np.asarray(from_ticks(ticks, **self._kw(key)), dtype=np.float64))
        return out[0], out[1], out[2]
