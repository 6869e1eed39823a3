"""The two cables of every joint as polylines: straight when taut, sagging when slack, coloured by load.

Paper Eq. 1 is the chord between two cable guides, each at distance sqrt(Lc^2 + Lj^2) from the
pivot: (-Lj, +-Lc) in the rolling base's frame (after the roll, before the bend) and (+Lj, +-Lc)
in the next module's frame. So a cable whose length equals Eq. 1 is the straight chord, and any
excess length is slack, drawn as a parabola bowing outward whose arc length matches the cable.
Kinematics convention: alpha > 0 bends toward +y and shortens the right cable, so the right
cable runs on the +y side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinematics import RobotGeometry

FloatArray = npt.NDArray[np.float64]

SIDES: tuple[str, str] = ("left", "right")
SIDE_SIGN: dict[str, float] = {"left": -1.0, "right": 1.0}
"""Lateral side (local y sign) of each cable."""

SLACK_RGB = np.array([150, 150, 150], dtype=np.float64)
UNKNOWN_RGB = np.array([90, 110, 150], dtype=np.float64)
_RAMP = np.array([[40, 180, 60], [240, 200, 40], [220, 40, 30]], dtype=np.float64)  # green, yellow, red


@dataclass(frozen=True)
class CableStyle:
    """How cables are drawn."""

    segments: int = 10
    """Line segments per cable (a taut cable is drawn with the same count, collinear)."""
    slack_threshold_m: float = 0.0005
    """Excess length above which a cable counts as slack (grey, sagging)."""
    load_full_scale_pct: float = 50.0
    """|Present Load| drawn full red, percent of max torque."""
    max_sag_ratio: float = 0.6
    """Largest sag as a fraction of the chord, so a very slack cable stays readable."""


DEFAULT_CABLE_STYLE = CableStyle()


def rotz(alpha: FloatArray) -> FloatArray:
    """(..., 4, 4) rotations about z by ``alpha``."""
    c, s = np.cos(alpha), np.sin(alpha)
    out = np.zeros((*np.shape(alpha), 4, 4))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = out[..., 3, 3] = 1.0
    return out


def rolling_base_frames(frames: FloatArray, alpha: FloatArray) -> FloatArray:
    """(N, 4, 4) frames of the rolling bases: T_(i+1) Rz(-alpha_i), at each pivot before the bend."""
    return frames[1:] @ rotz(-np.asarray(alpha, dtype=np.float64))


def cable_anchors(frames: FloatArray, alpha: FloatArray, geometry: RobotGeometry) -> FloatArray:
    """Cable guide points, shape (N, 2 sides [left, right], 2 ends [upstream, downstream], 3)."""
    bases = rolling_base_frames(frames, alpha)
    lj, lc = geometry.joint_offset_m, geometry.cable_offset_m
    out = np.empty((geometry.n_joints, 2, 2, 3))
    for j, side in enumerate(SIDES):
        s = SIDE_SIGN[side]
        up = np.array([-lj, s * lc, 0.0, 1.0])
        down = np.array([lj, s * lc, 0.0, 1.0])
        out[:, j, 0] = (bases @ up)[:, :3]
        out[:, j, 1] = (frames[1:] @ down)[:, :3]
    return out


def cable_polylines(
    frames: FloatArray,
    alpha: FloatArray,
    lengths: tuple[FloatArray, FloatArray],
    geometry: RobotGeometry,
    *,
    style: CableStyle | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Polyline points (N, 2, segments+1, 3) of every cable and each cable's excess length (N, 2), metres.

    ``lengths`` are the (left, right) cable lengths across each joint (measured or commanded).
    """
    style = style or DEFAULT_CABLE_STYLE
    anchors = cable_anchors(frames, alpha, geometry)
    a, b = anchors[:, :, 0], anchors[:, :, 1]
    chord_vec = b - a
    chord = np.linalg.norm(chord_vec, axis=-1)
    length = np.stack([np.asarray(v, dtype=np.float64) for v in lengths], axis=1)
    excess = np.maximum(length - chord, 0.0)
    # Shallow parabola: arc length ~ c + 8 h^2 / (3 c), so h = sqrt(3 c e / 8).
    sag = np.minimum(np.sqrt(3.0 * chord * excess / 8.0), style.max_sag_ratio * chord)
    # Bow outward: the cable's lateral side, taken from the rolling base's y, made normal to the chord.
    base_y = rolling_base_frames(frames, alpha)[:, :3, 1]
    signs = np.array([SIDE_SIGN[s] for s in SIDES])
    out_dir = signs[None, :, None] * base_y[:, None, :]
    unit = chord_vec / np.where(chord > 0, chord, 1.0)[..., None]
    out_dir = out_dir - np.sum(out_dir * unit, axis=-1, keepdims=True) * unit
    out_dir /= np.maximum(np.linalg.norm(out_dir, axis=-1, keepdims=True), 1e-12)
    t = np.linspace(0.0, 1.0, style.segments + 1)
    bulge = 4.0 * t * (1.0 - t)
    points = (
        a[:, :, None, :]
        + t[None, None, :, None] * chord_vec[:, :, None, :]
        + (sag[:, :, None, None] * bulge[None, None, :, None]) * out_dir[:, :, None, :]
    )
    return points, excess


def load_colors(
    load_pct: FloatArray | None, excess_m: FloatArray, *, style: CableStyle | None = None
) -> npt.NDArray[np.uint8]:
    """RGB per cable (N, 2, 3): grey when slack, else green -> yellow -> red with |load|."""
    style = style or DEFAULT_CABLE_STYLE
    if load_pct is None:
        rgb = np.broadcast_to(UNKNOWN_RGB, (*excess_m.shape, 3)).copy()
    else:
        share = np.abs(np.asarray(load_pct, dtype=np.float64)) / style.load_full_scale_pct
        x = np.clip(share, 0.0, 1.0) * 2.0
        lo = np.minimum(np.floor(x), 1).astype(int)
        frac = (x - lo)[..., None]
        rgb = _RAMP[lo] * (1.0 - frac) + _RAMP[lo + 1] * frac
    rgb[excess_m > style.slack_threshold_m] = SLACK_RGB
    return np.round(rgb).astype(np.uint8)


def segments_from_polylines(points: FloatArray) -> FloatArray:
    """(N, 2, K+1, 3) polylines -> (N * 2 * K, 2, 3) line segments for ``add_line_segments``."""
    starts = points[:, :, :-1]
    ends = points[:, :, 1:]
    return np.stack([starts, ends], axis=-2).reshape(-1, 2, 3)


def segment_colors(rgb: npt.NDArray[np.uint8], segments: int) -> npt.NDArray[np.uint8]:
    """Per-cable RGB (N, 2, 3) -> per segment endpoint (N * 2 * K, 2, 3)."""
    per = np.broadcast_to(rgb[:, :, None, None, :], (*rgb.shape[:2], segments, 2, 3))
    return np.ascontiguousarray(per.reshape(-1, 2, 3))
