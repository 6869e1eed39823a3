"""The ``/tf`` message: the commanded and the measured module frames as ``foxglove.FrameTransforms``.

Frames (all children of ``head``, the head module's frame, paper Fig. 2): ``cmd/module_0`` ..
``cmd/module_N`` from the commanded alpha and beta, ``meas/module_0`` .. ``meas/module_N`` from the
measured ones, each the pose of ``kinematics.forward_kinematics`` (module frame at the module's head end,
x along the body). Foxglove's 3D panel draws every frame's axes with no extra setup.

A measured module's pose depends on every joint between it and the head, so it is known only while all
of those joints are observable (a taut cable; ``joints.observable``). A module past a joint that is not
observable is parented to the frame ``meas/unobservable``, which is not connected to ``head``: Foxglove
then stops drawing it (it cannot be placed in the display frame) instead of showing a stale or a
commanded pose as if it were measured. Before the first good read no measured frame is placed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3

import kinematics as kin
from server.core.state import State

ROOT_FRAME = "head"
UNOBSERVABLE_FRAME = "meas/unobservable"


def frame_id(kind: str, module: int) -> str:
    """``cmd/module_<i>`` or ``meas/module_<i>``."""
    return f"{kind}/module_{module}"


Matrix = Sequence[Sequence[float]]
"""A 4x4 (or 3x3) matrix as nested lists: plain floats, several times faster than numpy at this size."""


def quaternion(m: Matrix) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of the rotation in a 3x3 or 4x4 matrix (Shepperd's method: the largest pivot, so
    no precision is lost near 180 degrees)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m[0][:3], m[1][:3], m[2][:3]
    tr = m00 + m11 + m22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s)
    if m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        return (0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    if m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        return ((m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s)
    s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
    return ((m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s)


def _transform(stamp: Timestamp, parent: str, child: str, pose: Matrix | None) -> FrameTransform:
    if pose is None:
        return FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                              translation=Vector3(), rotation=Quaternion(w=1.0))
    x, y, z, w = quaternion(pose)
    return FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=pose[0][3], y=pose[1][3], z=pose[2][3]),
                          rotation=Quaternion(x=x, y=y, z=z, w=w))


def known_modules(observable: Sequence[bool] | None, alpha_meas: Sequence[float | None] | None,
                  n_joints: int) -> int:
    """How many measured modules from the head are placed: module i needs joints 0..i-1 observable."""
    if observable is None or alpha_meas is None:
        return 0
    k = 0
    while k < n_joints and observable[k] and alpha_meas[k] is not None:
        k += 1
    return k + 1


def frame_transforms(state: State, geometry: kin.RobotGeometry, log_time_ns: int) -> FrameTransforms:
    """The ``/tf`` message of one tick (see the module docstring for the frames)."""
    stamp = Timestamp(sec=log_time_ns // 1_000_000_000, nsec=log_time_ns % 1_000_000_000)
    j = state.joints
    n = geometry.n_joints
    cmd = kin.forward_kinematics(np.asarray(j.alpha_cmd), np.asarray(j.beta_cmd), geometry).tolist()
    out = [_transform(stamp, ROOT_FRAME, frame_id("cmd", i), cmd[i]) for i in range(n + 1)]
    known = 0 if j.beta_meas is None else known_modules(j.observable, j.alpha_meas, n)
    meas = None
    if known:
        # Joints past the known prefix do not move the placed modules: any finite stand-in will do.
        alpha = [a if a is not None and i < known - 1 else 0.0 for i, a in enumerate(j.alpha_meas or ())]
        meas = kin.forward_kinematics(np.asarray(alpha), np.asarray(j.beta_meas), geometry).tolist()
    for i in range(n + 1):
        if meas is not None and i < known:
            out.append(_transform(stamp, ROOT_FRAME, frame_id("meas", i), meas[i]))
        else:
            out.append(_transform(stamp, UNOBSERVABLE_FRAME, frame_id("meas", i), None))
    return FrameTransforms(transforms=out)
