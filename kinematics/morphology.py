"""Morphologies: the bending-plane angle beta of every joint (paper Eqs. 3 and 5), absolute in the head frame.

beta = 0 is a horizontal bending plane (the joint axis is vertical). The rolling bases are commanded
relative to the module before them: beta_rel_i = beta_i - beta_(i-1), with beta_(-1) = 0.
"""

from __future__ import annotations

from types import MappingProxyType

import numpy as np
import numpy.typing as npt

from kinematics.geometry import DEG

FloatArray = npt.NDArray[np.float64]

MORPHOLOGIES: MappingProxyType[str, tuple[float, ...]] = MappingProxyType(
    {
        # Paper Eq. 3 (lateral undulation): all planes aligned and horizontal.
        "planar": (0.0, 0.0, 0.0, 0.0, 0.0),
        # Paper Eq. 5 (sidewinding and rolling): vertical planes at even joints, horizontal at odd ones.
        "sidewinding": (90.0, 0.0, -90.0, 0.0, 90.0),
    }
)
"""Named morphologies for N = 5: absolute bending-plane angles beta_i in DEGREES (paper Eqs. 3 and 5)."""


def morphology_beta(name: str, n_joints: int = 5) -> FloatArray:
    """Absolute plane angles of a named morphology in radians, shape (n_joints,) (paper Eqs. 3 and 5).

    For N != 5 the pattern repeats: planar is all zeros; sidewinding is +90, 0, -90, 0, +90, 0, -90 ...
    """
    if name not in MORPHOLOGIES:
        raise ValueError(f"morphology must be one of {sorted(MORPHOLOGIES)}, got {name!r}")
    if n_joints < 1:
        raise ValueError(f"n_joints must be >= 1, got {n_joints!r}")
    if name == "planar":
        return np.zeros(n_joints)
    i = np.arange(n_joints)
    pattern = np.where(i % 2 == 0, np.where(i % 4 == 0, 90.0, -90.0), 0.0)
    return pattern * DEG


def relative_roll(beta: npt.ArrayLike) -> FloatArray:
    """Per-base roll commands from absolute plane angles: beta_rel_i = beta_i - beta_(i-1), beta_(-1) = 0.

    The paper's beta "in reference to the previous module" (Sec. III-B) is this relative angle. Works
    along the last axis of any array.
    """
    b = np.asarray(beta, dtype=np.float64)
    if b.ndim == 0 or b.shape[-1] == 0:
        return np.diff(b, axis=-1, prepend=0.0)  # its errors and empty results, unchanged
    # Written out: np.diff with prepend concatenates first, several times the cost on a tick's 5 bases.
    out = np.empty_like(b)
    out[..., 0] = b[..., 0]
    np.subtract(b[..., 1:], b[..., :-1], out=out[..., 1:])
    return out


def absolute_roll(beta_rel: npt.ArrayLike) -> FloatArray:
    """Absolute plane angles from per-base rolls (the encoders' relative beta of paper Sec. III-B):
    beta_i = beta_rel_0 + ... + beta_rel_i, the inverse of :func:`relative_roll`."""
    return np.cumsum(np.asarray(beta_rel, dtype=np.float64), axis=-1)


def plane_flip_signs(beta: npt.ArrayLike) -> FloatArray:
    """+1 or -1 per joint: -1 where the bending plane is turned by 180 deg relative to the reference plane of
    its kind, else +1. Along the last axis of any array.

    A plane's kind is the nearer of horizontal (beta = 0 mod pi) and vertical (beta = pi/2 mod pi); the
    reference plane of the horizontal kind is beta = 0 and of the vertical kind beta = +90 deg. A bend alpha
    about a plane turned by 180 deg is a bend of -alpha in the reference plane. The paper's sidewinding
    planes {90, 0, -90, 0, 90} (read as absolute) give [+1, +1, -1, +1, +1]: joint 2's vertical plane is
    flipped.
    """
    b = np.asarray(beta, dtype=np.float64)
    kind = np.mod(np.round(b / (0.5 * np.pi)), 2.0)  # 0: horizontal, 1: vertical
    ref = kind * 0.5 * np.pi
    return np.where(np.cos(b - ref) < 0.0, -1.0, 1.0)


def common_frame_bends(alpha: npt.ArrayLike, beta: npt.ArrayLike) -> FloatArray:
    """The bends expressed in the reference plane of each joint's kind: ``plane_flip_signs(beta) * alpha``.

    This is the in-plane wave an observer of the horizontal (or vertical) bends sees: with the paper's
    sidewinding planes, joint 2's commanded bend appears negated unless ``flip_compensation`` is on.
    """
    return plane_flip_signs(beta) * np.asarray(alpha, dtype=np.float64)
