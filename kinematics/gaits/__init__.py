"""Gait templates of the paper (Eqs. 4, 6, 7, 8, 9): bend angles alpha_i and plane angles beta_i.

One module per gait (``lateral_undulation``, ``sidewinding``, ``rolling``, ``twisting``), each registering a
:class:`~kinematics.gaits.base.Gait` (``base``: the protocol and the registry). The functions here take a
gait by name and call the registered one. Two forms: :func:`gait_angles` takes the wave phase (the real-time
loop integrates phi += 2 pi omega dt so an omega change never jumps the body), and :func:`joint_angles`
takes time for constant parameters (phase = 2 pi omega t).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

# The paper's gaits register themselves on import, in the paper's order.
from kinematics.gaits import lateral_undulation, rolling, sidewinding, twisting  # noqa: F401
from kinematics.gaits.base import (
    GAITS,
    PARAM_RANGES,
    FloatArray,
    Gait,
    GaitName,
    GaitParams,
    ParamRange,
    find,
    gaits_using,
    get,
    load,
    loaders,
    names,
    param_range,
    register,
    registered,
    standard,
    unregister,
)
from kinematics.gaits.serpenoid import SerpenoidGait

__all__ = [
    "GAITS",
    "PARAM_RANGES",
    "Gait",
    "GaitName",
    "GaitParams",
    "ParamRange",
    "SerpenoidGait",
    "find",
    "gait_amplitudes",
    "gait_angles",
    "gait_morphology",
    "gait_peak_bends",
    "gait_rates",
    "gaits_using",
    "get",
    "joint_angles",
    "load",
    "loaders",
    "names",
    "param_range",
    "register",
    "registered",
    "standard",
    "unregister",
]


def _gait(gait: str, n_joints: int = 5) -> Gait:
    g = get(gait)
    if n_joints < 1:
        raise ValueError(f"n_joints must be >= 1, got {n_joints!r}")
    return g


def gait_morphology(gait: str) -> str | None:
    """The morphology a gait runs in: planar (Eq. 3) for lateral undulation, sidewinding (Eq. 5) for
    sidewinding and rolling; None for twisting, which runs from whatever planes the body has (Eq. 9)."""
    return _gait(gait).morphology


def gait_amplitudes(gait: str, params: GaitParams, *, n_joints: int = 5) -> FloatArray:
    """Per-joint wave amplitude, shape (n_joints,): the A that Eq. 2's compliance band uses at each joint.

    A for lateral undulation and rolling, A_h on odd / A_v on even joints for sidewinding (Eq. 6), and 0
    for twisting (Eq. 8: straight joints).
    """
    return _gait(gait, n_joints).amplitudes(params, n_joints=n_joints)


def gait_peak_bends(gait: str, params: GaitParams, *, n_joints: int = 5) -> FloatArray:
    """Largest |alpha_i| the gait's wave reaches per joint, shape (n_joints,): the amplitude of
    :func:`gait_amplitudes` plus |offset| for lateral undulation. Eq. 2's compliance band is laid over this
    range, so an offset wave keeps its cables exact at G = 0."""
    return _gait(gait, n_joints).peak_bends(params, n_joints=n_joints)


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
      integrated roll_speed: each base turns by roll_angle relative to its predecessor;
    - any other registered gait: its own ``Gait.angles``.
    ``beta0`` (absolute, radians; default zeros) is used by twisting only. ``phase`` and ``roll_angle`` may be
    arrays: the outputs then have shape ``phase.shape + (N,)``. ``flip_compensation`` (None: the value in
    ``params``) negates the amplitude of every joint whose plane is turned by 180 deg relative to the
    reference plane of its kind (``plane_flip_signs``): in sidewinding and rolling, joint 2.
    """
    g = _gait(gait, n_joints)
    ph = np.asarray(phase, dtype=np.float64)[..., None]
    roll = np.asarray(roll_angle, dtype=np.float64)[..., None]
    flip = params.flip_compensation if flip_compensation is None else flip_compensation
    return g.angles(ph, params, n_joints=n_joints, beta0=beta0, roll_angle=roll, flip=bool(flip))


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
    g = _gait(gait, n_joints)
    ph = np.asarray(phase, dtype=np.float64)[..., None]
    flip = params.flip_compensation if flip_compensation is None else flip_compensation
    return g.rates(ph, params, n_joints=n_joints, flip=bool(flip))
