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
import numpy.typing as npt
from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3

import kinematics as kin
from server.core.state import State

ROOT_FRAME = "head"
UNOBSERVABLE_FRAME = "meas/unobservable"


def frame_id(kind: str, module: int) -> str:
    """``cmd/module_<i>`` or ``meas/module_<i>``."""
    return f"{kind}/module_{module}"


def quaternion(rot: npt.NDArray[np.float64]) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a 3x3 rotation matrix (Shepperd's method: the largest pivot, so no precision
    is lost near 180 degrees)."""
    m = rot
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    if m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        return (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    if m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        return ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
    return ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)


def _transform(stamp: Timestamp, parent: str, child: str,
               pose: npt.NDArray[np.float64] | None) -> FrameTransform:
    if pose is None:
        return FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                              translation=Vector3(), rotation=Quaternion(w=1.0))
    x, y, z, w = quaternion(pose[:3, :3])
    px, py, pz = (float(v) for v in pose[:3, 3])
    return FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=px, y=py, z=pz), rotation=Quaternion(x=x, y=y, z=z, w=w))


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
    cmd = kin.forward_kinematics(np.asarray(j.alpha_cmd), np.asarray(j.beta_cmd), geometry)
    out = [_transform(stamp, ROOT_FRAME, frame_id("cmd", i), cmd[i]) for i in range(n + 1)]
    known = 0 if j.beta_meas is None else known_modules(j.observable, j.alpha_meas, n)
    meas = None
    if known:
        # Joints past the known prefix do not move the placed modules: any finite stand-in will do.
        alpha = [a if a is not None and i < known - 1 else 0.0 for i, a in enumerate(j.alpha_meas or ())]
        meas = kin.forward_kinematics(np.asarray(alpha), np.asarray(j.beta_meas), geometry)
    for i in range(n + 1):
        if meas is not None and i < known:
            out.append(_transform(stamp, ROOT_FRAME, frame_id("meas", i), meas[i]))
        else:
            out.append(_transform(stamp, UNOBSERVABLE_FRAME, frame_id("meas", i), None))
    return FrameTransforms(transforms=out)
