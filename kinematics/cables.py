"""Bilateral cable lengths: the exact joint model (paper Eq. 1) and generalized compliance (paper Eq. 2).

Sign convention: alpha > 0 shortens the right cable and bends the joint toward the right cable.
All functions broadcast: any array shape in gives the same shape out.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from kinematics.geometry import RobotGeometry

FloatArray = npt.NDArray[np.float64]
ArrayLike = npt.ArrayLike
Side = Literal["left", "right"]

_DEFAULT = RobotGeometry()


def cable_lengths(alpha: ArrayLike, geometry: RobotGeometry = _DEFAULT) -> tuple[FloatArray, FloatArray]:
    """Exact cable lengths across a joint bent by ``alpha`` (paper Eq. 1).

    L_l = 2 sqrt(Lc^2 + Lj^2) cos(-alpha/2 + atan(Lc/Lj)),
    L_r = 2 sqrt(Lc^2 + Lj^2) cos(alpha/2 + atan(Lc/Lj)).
    Returns ``(left, right)`` in metres, each with the shape of ``alpha``.
    """
    a = np.asarray(alpha, dtype=np.float64)
    two_r = 2.0 * geometry.cable_radius_m
    phi = geometry.cable_angle_rad
    return two_r * np.cos(phi - 0.5 * a), two_r * np.cos(phi + 0.5 * a)


def cable_length_slopes(
    alpha: ArrayLike, geometry: RobotGeometry = _DEFAULT
) -> tuple[FloatArray, FloatArray]:
    """dL/dalpha of the exact lengths (derivative of paper Eq. 1), m/rad: ``(left, right)``.

    Their magnitude never exceeds sqrt(Lc^2 + Lj^2), which is why l0 must be larger (Eq. 2).
    """
    a = np.asarray(alpha, dtype=np.float64)
    r = geometry.cable_radius_m
    phi = geometry.cable_angle_rad
    return r * np.sin(phi - 0.5 * a), -r * np.sin(phi + 0.5 * a)


def compliant_cable_lengths(
    alpha: ArrayLike, amplitude: ArrayLike, G: ArrayLike, geometry: RobotGeometry = _DEFAULT
) -> tuple[FloatArray, FloatArray]:
    """Cable lengths under the generalized-compliance policy (paper Eq. 2), ``(left, right)`` in metres.

    With gamma = (2G - 1) A:
    left  = L_l(alpha) if alpha <= -gamma, else L_l(-min(A, gamma)) + l0 (gamma + alpha);
    right = L_r(alpha) if alpha >= gamma,  else L_r(min(A, gamma))  + l0 (gamma - alpha).
    G = 0 gives exactly Eq. 1 for |alpha| <= A; G = 0.5 slackens only the lengthening cable; G >= 1
    slackens both over the whole wave. ``alpha``, ``amplitude`` (A, rad) and ``G`` broadcast together.
    """
    a = np.asarray(alpha, dtype=np.float64)
    A = np.asarray(amplitude, dtype=np.float64)
    gamma = (2.0 * np.asarray(G, dtype=np.float64) - 1.0) * A
    l0 = geometry.slack_m_per_rad
    two_r = 2.0 * geometry.cable_radius_m
    phi = geometry.cable_angle_rad
    half = 0.5 * a
    # The two anchors coincide by symmetry: L_l(-m) = L_r(m) = 2 sqrt(Lc^2 + Lj^2) cos(atan(Lc/Lj) + m/2).
    anchor = two_r * np.cos(phi + 0.5 * np.minimum(A, gamma))
    left = np.where(a <= -gamma, two_r * np.cos(phi - half), anchor + l0 * (gamma + a))
    right = np.where(a >= gamma, two_r * np.cos(phi + half), anchor + l0 * (gamma - a))
    return left, right


def compliant_cable_slopes(
    alpha: ArrayLike, amplitude: ArrayLike, G: ArrayLike, geometry: RobotGeometry = _DEFAULT
) -> tuple[FloatArray, FloatArray]:
    """d/dalpha of :func:`compliant_cable_lengths` (paper Eq. 2), m/rad: ``(left, right)``.

    The exact slope of Eq. 1 on the taut branch, +l0 (left) or -l0 (right) inside the compliant band.
    The feasibility check multiplies it by dalpha/dt to get cable speed.
    """
    a = np.asarray(alpha, dtype=np.float64)
    gamma = (2.0 * np.asarray(G, dtype=np.float64) - 1.0) * np.asarray(amplitude, dtype=np.float64)
    l0 = geometry.slack_m_per_rad
    slope_l, slope_r = cable_length_slopes(a, geometry)
    return np.where(a <= -gamma, slope_l, l0), np.where(a >= gamma, slope_r, -l0)


def alpha_from_cable(length: ArrayLike, side: Side, geometry: RobotGeometry = _DEFAULT) -> FloatArray:
    """Bend angle that makes one cable exactly ``length`` long: the inverse of paper Eq. 1 for that side.

    alpha = 2 (atan(Lc/Lj) - acos(L / 2 sqrt(Lc^2 + Lj^2))) for the left cable, and
    alpha = 2 (acos(L / 2 sqrt(Lc^2 + Lj^2)) - atan(Lc/Lj)) for the right. Use it on the taut cable: a
    slack cable is longer than Eq. 1 and says nothing about alpha. Lengths beyond the geometric range
    [0, 2 sqrt(Lc^2 + Lj^2)] are clipped to it.
    """
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    ratio = np.clip(np.asarray(length, dtype=np.float64) / (2.0 * geometry.cable_radius_m), 0.0, 1.0)
    theta = np.arccos(ratio)
    phi = geometry.cable_angle_rad
    return 2.0 * (phi - theta) if side == "left" else 2.0 * (theta - phi)


def alpha_from_cables(
    left: ArrayLike,
    right: ArrayLike,
    geometry: RobotGeometry = _DEFAULT,
    *,
    taut: Side | None = None,
) -> FloatArray:
    """Measured bend angle from both cable lengths, by inverting paper Eq. 1 on the taut cable.

    Inextensible cables are never shorter than Eq. 1, and a slack one is longer: a slack left cable
    over-reads alpha and a slack right one under-reads it, so the true angle lies between the two
    one-sided estimates. With ``taut`` = "left" or "right" (e.g. from the spool loads) that side's
    estimate is returned; with None the midpoint of the two, which is exact when both are taut (G = 0).
    """
    a_left = alpha_from_cable(left, "left", geometry)
    a_right = alpha_from_cable(right, "right", geometry)
    if taut == "left":
        return a_left
    if taut == "right":
        return a_right
    if taut is not None:
        raise ValueError(f"taut must be 'left', 'right' or None, got {taut!r}")
    return 0.5 * (a_left + a_right)
