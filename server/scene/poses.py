"""The SI poses the scene draws: a robot's joint angles (commanded, measured with its intervals, true) and
the transforms between viser's (wxyz, position) and 4x4 matrices."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import viser.transforms as vtf

from server.core.state import JointsState, State
from server.scene.world import (
    WorldPose,
    world_pose_from_state,
)

FloatArray = npt.NDArray[np.float64]


def wxyz_from_matrix(rot: FloatArray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z), w >= 0, of one 3x3 rotation matrix.

    Shepperd's method, on floats: the scene calls it every frame, and ``viser.transforms`` (batched
    arrays) took about 100 us for one matrix. The largest of the four candidates is taken, so the
    square root never sees a small or negative number.
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(rot, dtype=np.float64).tolist()
    trace = m00 + m11 + m22
    best = max(trace, m00, m11, m22)
    if best == trace:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif best == m00:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif best == m11:
        s = 2.0 * math.sqrt(1.0 - m00 + m11 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 - m00 - m11 + m22)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    norm = math.sqrt(sum(v * v for v in q))
    sign = -1.0 if q[0] < 0 else 1.0
    w, x, y, z = (sign * v / norm for v in q)
    return (w, x, y, z)


def pose_matrix(wxyz: npt.ArrayLike, position: npt.ArrayLike) -> FloatArray:
    """4x4 transform from a viser node's (wxyz, position)."""
    out = np.eye(4)
    out[:3, :3] = vtf.SO3(np.asarray(wxyz, dtype=np.float64)).as_matrix()
    out[:3, 3] = np.asarray(position, dtype=np.float64)
    return out


@dataclass(frozen=True)
class RobotPose:
    """What one drawing of the robot needs, in SI units (radians, metres, percent)."""

    alpha_cmd: FloatArray
    """Commanded bend per joint, rad."""
    beta_cmd: FloatArray
    """Commanded absolute bending-plane angle per joint, rad."""
    alpha_meas: FloatArray | None = None
    """Measured bend per joint, rad (None before the first read; NaN where not observable)."""
    alpha_meas_lo: FloatArray | None = None
    """Smallest bend the cable readings allow per joint, rad (the estimate itself where observable)."""
    alpha_meas_hi: FloatArray | None = None
    """Largest bend the cable readings allow per joint, rad."""
    observable: npt.NDArray[np.bool_] | None = None
    """Per joint: the bend is known from a taut cable (None: wherever ``alpha_meas`` is finite)."""
    beta_meas: FloatArray | None = None
    """Measured absolute bending-plane angle per joint, rad."""
    cable_left_m: FloatArray | None = None
    """Cable lengths drawn on the measured body (measured, else commanded), metres."""
    cable_right_m: FloatArray | None = None
    load_left: FloatArray | None = None
    """Present Load of each left spool motor, percent."""
    load_right: FloatArray | None = None
    world: WorldPose | None = None
    """Ground truth from the physics twin (None on the other backends): places the head frame."""


def _arr(v: tuple[float | None, ...] | None) -> FloatArray | None:
    """SI tuple -> float array, a None entry (not observable) -> NaN."""
    return None if v is None else np.array([np.nan if x is None else x for x in v], dtype=np.float64)


@dataclass(frozen=True)
class MeasuredBends:
    """What the measured body is drawn with: finite bends, and where they are only a guess."""

    alpha: FloatArray
    """Bend drawn per joint, rad: the estimate, or the middle of [lo, hi] where not observable."""
    observable: npt.NDArray[np.bool_]
    lo: FloatArray
    """Interval the readings allow, rad (lo == hi == alpha where observable)."""
    hi: FloatArray


def measured_bends(pose: RobotPose, bend_limit: float) -> MeasuredBends | None:
    """The measured bends to draw (None before the first read). A joint without an interval (none was
    reported) may be anywhere within the bend limit."""
    if pose.alpha_meas is None or pose.beta_meas is None:
        return None
    a = np.asarray(pose.alpha_meas, dtype=np.float64)
    obs = np.isfinite(a)
    if pose.observable is not None:
        obs &= np.asarray(pose.observable, dtype=bool)
    lo = np.full_like(a, -bend_limit) if pose.alpha_meas_lo is None else np.asarray(pose.alpha_meas_lo, float)
    hi = np.full_like(a, bend_limit) if pose.alpha_meas_hi is None else np.asarray(pose.alpha_meas_hi, float)
    lo = np.where(np.isfinite(lo), lo, -bend_limit)
    hi = np.where(np.isfinite(hi), hi, bend_limit)
    lo, hi = np.where(obs, a, np.minimum(lo, hi)), np.where(obs, a, np.maximum(lo, hi))
    return MeasuredBends(alpha=np.where(obs, a, 0.5 * (lo + hi)), observable=obs, lo=lo, hi=hi)


def pose_from_state(state: State) -> RobotPose:
    """The arrays of the core's SI ``State`` (no unit conversion: both are SI)."""
    pose = pose_from_joints(state.joints)
    if state.world is None:
        return pose
    world = world_pose_from_state(state.world, n_joints=len(state.joints.alpha_cmd))
    return dataclasses.replace(pose, world=world)


def pose_from_joints(j: JointsState) -> RobotPose:
    """The arrays of one SI ``JointsState`` (live, or rebuilt from a recording by the replay)."""
    left, right = _arr(j.cable_left_meas), _arr(j.cable_right_meas)
    if left is None or right is None:
        left, right = _arr(j.cable_left_cmd), _arr(j.cable_right_cmd)
    return RobotPose(
        alpha_cmd=np.asarray(j.alpha_cmd, dtype=np.float64),
        beta_cmd=np.asarray(j.beta_cmd, dtype=np.float64),
        alpha_meas=_arr(j.alpha_meas),
        alpha_meas_lo=_arr(j.alpha_meas_lo),
        alpha_meas_hi=_arr(j.alpha_meas_hi),
        observable=None if j.observable is None else np.asarray(j.observable, dtype=bool),
        beta_meas=_arr(j.beta_meas),
        cable_left_m=left,
        cable_right_m=right,
        load_left=_arr(j.load_left),
        load_right=_arr(j.load_right),
    )
