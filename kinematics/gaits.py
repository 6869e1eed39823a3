"""Gait templates of the paper (Eqs. 4, 6, 7, 8, 9): bend angles alpha_i and plane angles beta_i.

Two forms: :func:`gait_angles` takes the wave phase (the real-time loop integrates
phi += 2 pi omega dt so an omega change never jumps the body), and :func:`joint_angles` takes time for
constant parameters (phase = 2 pi omega t).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from kinematics.geometry import DEG
from kinematics.morphology import morphology_beta, plane_flip_signs

FloatArray = npt.NDArray[np.float64]

GaitName = Literal["lateral_undulation", "sidewinding", "rolling", "twisting"]
GAITS: tuple[GaitName, ...] = ("lateral_undulation", "sidewinding", "rolling", "twisting")
"""The four gaits of the paper (Sec. III-B)."""

_MORPHOLOGY_OF: dict[str, str | None] = {
    "lateral_undulation": "planar",
    "sidewinding": "sidewinding",
    "rolling": "sidewinding",
    "twisting": None,
}


@dataclass(frozen=True)
class GaitParams:
    """One gait: its name and the parameters of the paper's templates (Eqs. 4, 6, 7, 9). Radians, Hz, rad/s.

    The one SI gait value of the whole console: the controller's target, the state's snapshot and the
    commands all carry it.
    """

    name: GaitName = "lateral_undulation"
    """Which template (Sec. III-B): lateral_undulation, sidewinding, rolling or twisting."""
    A: float = 60.0 * DEG
    """Wave amplitude of lateral undulation (Eq. 4) and rolling (Eq. 7), radians."""
    xi: float = 1.1
    """Spatial frequency: waves expressed on the body (Eqs. 4, 6, 7)."""
    omega: float = 0.2
    """Temporal frequency, Hz; its sign sets the direction of the travelling wave (Eqs. 4, 6, 7). The default
    is what a 2XL430 spool can follow at A = 60 deg with the placeholder geometry (see peak_motor_speeds)."""
    G: float | tuple[float, ...] = 0.0
    """Generalized compliance of Eq. 2 (0 = exact lengths, 1 = the paper's lattice setting): one value for
    every joint, or one per joint (Eq. 2's G_i; the paper uses G_i = 1 throughout)."""
    A_h: float = 60.0 * DEG
    """Sidewinding amplitude of the horizontal-plane (odd) joints, radians (Eq. 6; paper trials: 60 deg)."""
    A_v: float = 30.0 * DEG
    """Sidewinding amplitude of the vertical-plane (even) joints, radians (Eq. 6; paper trials: 30 deg)."""
    roll_speed: float = 10.0 * DEG
    """Twisting: speed of each rolling base relative to its predecessor, rad/s (Eq. 9's omega; paper trials
    5.6 to 22.5 deg/s)."""
    offset: float = 0.0
    """Turning offset of lateral undulation, radians: added to every bend angle (alpha_i = Eq. 4 + offset),
    the standard way to steer a serpenoid. Not in the paper's templates; the other gaits ignore it."""
    flip_compensation: bool = False
    """Negate the bend of every joint whose plane is turned by 180 deg relative to the reference plane of its
    kind (``plane_flip_signs``). Off by default, the paper's pattern as written: read as absolute, its
    sidewinding planes {90, 0, -90, 0, 90} flip joint 2's vertical bend, so the vertical joints bend nearly
    in phase (an arch); on, they carry a travelling wave. Affects sidewinding and rolling only."""

    def __post_init__(self) -> None:
        if self.name not in GAITS:
            raise ValueError(f"name must be one of {list(GAITS)}, got {self.name!r}")
        for name in ("A", "xi", "omega", "A_h", "A_v", "roll_speed", "offset"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value)):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        G = self.G if isinstance(self.G, tuple) else (self.G,)
        if not G or not all(isinstance(g, int | float) and math.isfinite(g) and g >= 0 for g in G):
            raise ValueError(f"G must be a finite number >= 0, or a non-empty tuple of them, got {self.G!r}")
        for name in ("A", "A_h", "A_v"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not isinstance(self.flip_compensation, bool):
            raise ValueError(f"flip_compensation must be a bool, got {self.flip_compensation!r}")


def _check_gait(gait: str, n_joints: int = 5) -> None:
    if gait not in GAITS:
        raise ValueError(f"gait must be one of {list(GAITS)}, got {gait!r}")
    if n_joints < 1:
        raise ValueError(f"n_joints must be >= 1, got {n_joints!r}")


def gait_morphology(gait: str) -> str | None:
    """The morphology a gait runs in: planar (Eq. 3) for lateral undulation, sidewinding (Eq. 5) for
    sidewinding and rolling; None for twisting, which runs from whatever planes the body has (Eq. 9)."""
    _check_gait(gait)
    return _MORPHOLOGY_OF[gait]


def gait_amplitudes(gait: str, params: GaitParams, *, n_joints: int = 5) -> FloatArray:
    """Per-joint wave amplitude, shape (n_joints,): the A that Eq. 2's compliance band uses at each joint.

    A for lateral undulation and rolling, A_h on odd / A_v on even joints for sidewinding (Eq. 6), and 0
    for twisting (Eq. 8: straight joints).
    """
    _check_gait(gait, n_joints)
    if gait == "sidewinding":
        i = _constants(gait, n_joints)[0]
        return np.where(i % 2 == 1, params.A_h, params.A_v)
    if gait == "twisting":
        return np.zeros(n_joints)
    return np.full(n_joints, float(params.A))


def gait_peak_bends(gait: str, params: GaitParams, *, n_joints: int = 5) -> FloatArray:
    """Largest |alpha_i| the gait's wave reaches per joint, shape (n_joints,): the amplitude of
    :func:`gait_amplitudes` plus |offset| for lateral undulation. Eq. 2's compliance band is laid over this
    range, so an offset wave keeps its cables exact at G = 0."""
    amps = gait_amplitudes(gait, params, n_joints=n_joints)
    if gait == "lateral_undulation":
        return amps + abs(float(params.offset))
    return amps


@functools.lru_cache(maxsize=64)
def _constants(gait: str, n_joints: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per-gait constants, cached because the real-time loop asks every tick: joint indices i, the extra
    -pi/2 of even joints in sidewinding and rolling (Eqs. 6, 7), and the morphology's beta (Eqs. 3, 5)."""
    i = np.arange(n_joints, dtype=np.float64)
    if gait in ("sidewinding", "rolling"):
        offsets = np.where(i % 2 == 0, -0.5 * math.pi, 0.0)
    else:
        offsets = np.zeros(n_joints)
    morph = _MORPHOLOGY_OF[gait]
    beta = morphology_beta(morph, n_joints) if morph is not None else np.zeros(n_joints)
    for arr in (i, offsets, beta):
        arr.flags.writeable = False
    return i, offsets, beta


@functools.lru_cache(maxsize=64)
def _flip_signs(gait: str, n_joints: int) -> FloatArray:
    """``plane_flip_signs`` of the gait's morphology (all +1 for planar and twisting), cached."""
    flips = plane_flip_signs(_constants(gait, n_joints)[2])
    flips.flags.writeable = False
    return flips


def _signed_amplitudes(gait: str, params: GaitParams, n_joints: int, flip: bool | None) -> FloatArray:
    amps = gait_amplitudes(gait, params, n_joints=n_joints)
    if params.flip_compensation if flip is None else flip:
        amps = amps * _flip_signs(gait, n_joints)
    return amps


def _wave_offsets(gait: str, n_joints: int) -> FloatArray:
    return _constants(gait, n_joints)[1]


def gait_angles(
    gait: str,
    phase: float | npt.ArrayLike,
    params: GaitParams,
    *,
    n_joints: int = 5,
    beta0: npt.ArrayLike | None = None,
    roll_angle: float | npt.ArrayLike = 0.0,
    flip_compensation: bool | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Bend angles alpha[N] and absolute plane angles beta[N] at wave phase ``phase`` (radians).

    - lateral undulation (Eq. 4): alpha_i = A sin(2 pi xi i/N - phase) + offset, beta = planar (Eq. 3);
      the turning offset (not in the paper; 0 by default) steers;
    - sidewinding (Eq. 6): odd i A_h sin(2 pi xi i/N - phase), even i A_v sin(2 pi xi i/N - phase - pi/2),
      beta = sidewinding morphology (Eq. 5);
    - rolling (Eq. 7): as sidewinding with one amplitude A;
    - twisting (Eqs. 8, 9): alpha = 0, beta_i = beta0_i + (i + 1) roll_angle, where roll_angle is the
      integrated roll_speed: each base turns by roll_angle relative to its predecessor.
    ``beta0`` (absolute, radians; default zeros) is used by twisting only. ``phase`` and ``roll_angle`` may be
    arrays: the outputs then have shape ``phase.shape + (N,)``. ``flip_compensation`` (None: the value in
    ``params``) negates the amplitude of every joint whose plane is turned by 180 deg relative to the
    reference plane of its kind (``plane_flip_signs``): in sidewinding and rolling, joint 2.
    """
    _check_gait(gait, n_joints)
    i, offsets, morph_beta = _constants(gait, n_joints)
    ph = np.asarray(phase, dtype=np.float64)[..., None]
    if gait == "twisting":
        base = np.zeros(n_joints) if beta0 is None else np.asarray(beta0, dtype=np.float64)
        if base.shape != (n_joints,):
            raise ValueError(f"beta0 must have shape ({n_joints},), got {base.shape}")
        beta = base + (i + 1) * np.asarray(roll_angle, dtype=np.float64)[..., None]
        beta = np.broadcast_to(beta, np.broadcast_shapes(beta.shape, ph.shape)).copy()
        return np.zeros(beta.shape), beta
    spatial = (2.0 * math.pi * params.xi / n_joints) * i
    alpha = _signed_amplitudes(gait, params, n_joints, flip_compensation) * np.sin(spatial - ph + offsets)
    if gait == "lateral_undulation" and params.offset != 0.0:
        alpha = alpha + params.offset
    if alpha.ndim == 1:
        return alpha, morph_beta.copy()
    return alpha, np.broadcast_to(morph_beta, alpha.shape).copy()


def joint_angles(
    gait: str,
    t: float | npt.ArrayLike,
    params: GaitParams,
    n_joints: int = 5,
    beta0: npt.ArrayLike | None = None,
    *,
    flip_compensation: bool | None = None,
) -> tuple[FloatArray, FloatArray]:
    """alpha[N], beta[N] at time t (s) for constant parameters (paper Eqs. 4, 6, 7, 8, 9).

    A thin wrapper over :func:`gait_angles` with phase = 2 pi omega t and roll_angle = roll_speed t.
    """
    return gait_angles(
        gait,
        2.0 * math.pi * params.omega * np.asarray(t, dtype=np.float64),
        params,
        n_joints=n_joints,
        beta0=beta0,
        roll_angle=params.roll_speed * np.asarray(t, dtype=np.float64),
        flip_compensation=flip_compensation,
    )


def gait_rates(
    gait: str,
    phase: float | npt.ArrayLike,
    params: GaitParams,
    *,
    n_joints: int = 5,
    flip_compensation: bool | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Time derivatives (dalpha/dt, dbeta/dt) in rad/s at ``phase`` for constant parameters.

    d/dt of Eqs. 4, 6, 7 is -A 2 pi omega cos(2 pi xi i/N - phase [- pi/2]); Eq. 9 gives (i + 1) roll_speed.
    """
    _check_gait(gait, n_joints)
    i = np.arange(n_joints)
    ph = np.asarray(phase, dtype=np.float64)[..., None]
    if gait == "twisting":
        shape = (*ph.shape[:-1], n_joints)
        return np.zeros(shape), np.broadcast_to((i + 1) * float(params.roll_speed), shape).copy()
    spatial = (2.0 * math.pi * params.xi / n_joints) * i
    rate = -2.0 * math.pi * params.omega * _signed_amplitudes(gait, params, n_joints, flip_compensation)
    dalpha = rate * np.cos(spatial - ph + _wave_offsets(gait, n_joints))
    return dalpha, np.zeros(dalpha.shape)
