"""Forward kinematics of the module chain and the display body frame ("virtual chassis").

Convention (paper Sec. II and Fig. 2): module 0 (the head) is the reference frame. Every module's
x axis runs along the body toward the tail; with beta = 0, z is up and bending moves the body in the x-y
plane (alpha > 0 turns toward +y). Joint i joins module i to module i+1 at the tail end of module i
(x = module length). Rolling base i turns joint i's bending plane, and with it every module downstream, about
the body axis by beta_rel_i = beta_i - beta_(i-1). Module frame origins sit at each module's head end, so

    T_(i+1) = T_i . Trans(l, 0, 0) . Rx(beta_rel_i) . Rz(alpha_i),    T_0 = I.

With all alpha = 0 the rolls compose to Rx(beta_i): joint i bends about the axis at the ABSOLUTE angle
beta_i around x, whatever the upstream rolls. Where along the module the roll bearing sits does not change
any frame (a roll about the body axis moves no point on it), so only this order matters.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from kinematics.geometry import RobotGeometry
from kinematics.morphology import relative_roll

FloatArray = npt.NDArray[np.float64]

_DEFAULT = RobotGeometry()


def forward_kinematics(
    alpha: npt.ArrayLike, beta: npt.ArrayLike, geometry: RobotGeometry = _DEFAULT
) -> FloatArray:
    """Homogeneous transforms of the N+1 module frames in the head frame, shape (..., N+1, 4, 4).

    Chains each joint as Trans(l) Rx(beta_i - beta_(i-1)) Rz(alpha_i) (paper Fig. 2: a rolling base that
    reorients the bending plane, then the cable-driven bending joint). ``alpha`` (bend, Eqs. 4-8) and
    ``beta`` (absolute planes, Eqs. 3, 5, 9) have shape (..., N) and broadcast together.
    """
    a = np.asarray(alpha, dtype=np.float64)
    b = np.asarray(beta, dtype=np.float64)
    if a.shape != b.shape:
        a, b = np.broadcast_arrays(a, b)
    n = a.shape[-1] if a.ndim else 0
    if n != geometry.n_joints:
        raise ValueError(
            f"alpha and beta must have a last axis of n_joints={geometry.n_joints}, got {a.shape}"
        )
    if a.ndim == 1:
        return _forward_single(a, b, geometry.module_length_m)
    br = relative_roll(b)
    ca, sa = np.cos(a), np.sin(a)
    cb, sb = np.cos(br), np.sin(br)
    zero = np.zeros_like(ca)
    # Rx(b) Rz(a), written out once: rows of the local rotation of each joint, shape (..., N, 3, 3).
    local = np.stack((ca, -sa, zero, cb * sa, cb * ca, -sb, sb * sa, sb * ca, cb), axis=-1)
    local = local.reshape((*a.shape, 3, 3))
    lead = a.shape[:-1]
    frames = np.zeros((*lead, n + 1, 4, 4))
    frames[..., 3, 3] = 1.0
    rot = np.broadcast_to(np.eye(3), (*lead, 3, 3))
    pos = np.zeros((*lead, 3))
    ell = geometry.module_length_m
    frames[..., 0, :3, :3] = rot
    for i in range(n):
        # The joint sits one module length down the parent's x axis, then the joint rotation applies.
        pos = pos + ell * rot[..., :, 0]
        rot = rot @ local[..., i, :, :]
        frames[..., i + 1, :3, :3] = rot
        frames[..., i + 1, :3, 3] = pos
    return frames


def _forward_single(alpha: FloatArray, beta: FloatArray, ell: float) -> FloatArray:
    """The same chain as forward_kinematics for one configuration, in plain floats: for N = 5 this is several
    times faster than numpy's per-call overhead on 3x3 arrays (see tests/benchmarks/bench_kinematics.py)."""
    cos, sin = math.cos, math.sin
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px = py = pz = 0.0
    prev = 0.0
    out = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    for a, b in zip(alpha.tolist(), beta.tolist(), strict=True):
        br = b - prev
        prev = b
        ca, sa, cb, sb = cos(a), sin(a), cos(br), sin(br)
        px += ell * r00
        py += ell * r10
        pz += ell * r20
        # R . Rx(br) Rz(a), with Rx(br) Rz(a) = [[ca, -sa, 0], [cb sa, cb ca, -sb], [sb sa, sb ca, cb]].
        l10, l11, l20, l21 = cb * sa, cb * ca, sb * sa, sb * ca
        r00, r01, r02 = (
            r00 * ca + r01 * l10 + r02 * l20,
            -r00 * sa + r01 * l11 + r02 * l21,
            -r01 * sb + r02 * cb,
        )
        r10, r11, r12 = (
            r10 * ca + r11 * l10 + r12 * l20,
            -r10 * sa + r11 * l11 + r12 * l21,
            -r11 * sb + r12 * cb,
        )
        r20, r21, r22 = (
            r20 * ca + r21 * l10 + r22 * l20,
            -r20 * sa + r21 * l11 + r22 * l21,
            -r21 * sb + r22 * cb,
        )
        out += (r00, r01, r02, px, r10, r11, r12, py, r20, r21, r22, pz, 0.0, 0.0, 0.0, 1.0)
    return np.array(out).reshape(len(out) // 16, 4, 4)


def body_points(frames: npt.ArrayLike, geometry: RobotGeometry = _DEFAULT) -> FloatArray:
    """Backbone polyline, shape (..., N+2, 3): head tip, the N joints, tail tip (for display and length).

    A straight body spans (N + 1) module lengths, the paper's 70 cm (Table I)."""
    f = np.asarray(frames, dtype=np.float64)
    tail = f[..., -1, :3, 3] + geometry.module_length_m * f[..., -1, :3, 0]
    return np.concatenate((f[..., :, :3, 3], tail[..., None, :]), axis=-2)


def module_centres(frames: npt.ArrayLike, geometry: RobotGeometry = _DEFAULT) -> FloatArray:
    """Centre of each module, shape (..., N+1, 3): half a module (70 cm / 6, Table I) down each frame's x."""
    f = np.asarray(frames, dtype=np.float64)
    return f[..., :, :3, 3] + 0.5 * geometry.module_length_m * f[..., :, :3, 0]


_UP = np.array([0.0, 0.0, 1.0])
_SIDE = np.array([0.0, 1.0, 0.0])


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Cross product along the last axis (``np.cross`` costs about 50 us for one pair)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


def _unit(v: FloatArray) -> tuple[FloatArray, FloatArray]:
    norm = np.sqrt((v * v).sum(axis=-1, keepdims=True))
    return v / np.where(norm > 0, norm, 1.0), norm[..., 0]


def body_frame(
    frames: npt.ArrayLike,
    *,
    geometry: RobotGeometry = _DEFAULT,
    previous: npt.ArrayLike | None = None,
) -> FloatArray:
    """The "virtual chassis" (Rollinson and Choset; not in the paper, for display): a (..., 4, 4) frame at
    the centroid of the module centres, with axes along the principal axes of their spread (eigenvectors of
    the 3x3 covariance, which are the right singular vectors of the SVD of the centred positions).

    Sign convention, so the frame never flips between ticks:
    - x: the axis of largest spread, pointing head-ward (positive dot with head centre minus tail centre);
    - z: the axis of least spread (normal of the best-fit plane), pointing up: positive dot with the head
      frame's z (ties broken by the head frame's y). When the two minor spreads are equal (a straight body),
      z is the head's z made orthogonal to x;
    - y = z cross x, so the frame is right-handed: x forward (head-ward), y left, z up for a planar body.
    Passing ``previous`` (the last tick's frame) replaces the fixed references with the previous x and z,
    which keeps the signs continuous. The axes themselves still swap when the two smaller spreads cross:
    that is the principal-axis definition, not a sign flip.
    """
    f = np.asarray(frames, dtype=np.float64)
    pts = module_centres(f, geometry)
    centroid = pts.mean(axis=-2)
    x = pts - centroid[..., None, :]
    cov = np.einsum("...ki,...kj->...ij", x, x) / pts.shape[-2]
    evals, evecs = np.linalg.eigh(cov)  # ascending
    lam_small, lam_mid, lam_big = evals[..., 0], evals[..., 1], evals[..., 2]
    e1 = evecs[..., :, 2]
    if previous is None:
        ref1 = pts[..., 0, :] - pts[..., -1, :]
        up = np.broadcast_to(_UP, e1.shape)
    else:
        prev = np.asarray(previous, dtype=np.float64)
        ref1 = np.broadcast_to(prev[..., :3, 0], e1.shape)
        up = np.broadcast_to(prev[..., :3, 2], e1.shape)
    e1 = np.where((np.einsum("...i,...i", e1, ref1) < 0)[..., None], -e1, e1)

    normal = evecs[..., :, 0]
    dot_up = np.einsum("...i,...i", normal, up)
    tie = np.abs(dot_up) < 1e-9
    dot_side = np.einsum("...i,...i", normal, np.broadcast_to(_SIDE, normal.shape))
    sign = np.where(tie, np.where(dot_side < 0, -1.0, 1.0), np.where(dot_up < 0, -1.0, 1.0))
    normal = normal * sign[..., None]

    # Degenerate minor spreads: project the up reference instead of trusting an arbitrary eigenvector.
    degenerate = (lam_mid - lam_small) <= 1e-10 * np.maximum(lam_big, 1e-300)
    proj, norm = _unit(up - np.einsum("...i,...i", up, e1)[..., None] * e1)
    side = np.broadcast_to(_SIDE, e1.shape)
    alt, _ = _unit(_cross(e1, side))  # only when up is parallel to the body axis
    proj = np.where((norm < 1e-9)[..., None], alt, proj)
    e3 = np.where(degenerate[..., None], proj, normal)
    e2 = _cross(e3, e1)

    out = np.zeros((*f.shape[:-3], 4, 4))
    out[..., :3, 0] = e1
    out[..., :3, 1] = e2
    out[..., :3, 2] = e3
    out[..., :3, 3] = centroid
    out[..., 3, 3] = 1.0
    return out
