"""Twisting (paper Eqs. 8, 9): straight joints (alpha = 0, Eq. 8) while every rolling base turns at
roll_speed relative to its predecessor, beta_i = beta0_i + (i + 1) roll_angle (Eq. 9), from whatever planes
the body has (no morphology of its own)."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinematics.gaits.base import FloatArray, GaitParams, ParamRange, register, standard


@functools.lru_cache(maxsize=16)
def _plane_steps(n_joints: int) -> FloatArray:
    """i + 1 per joint: base i turns (i + 1) times the relative roll angle (Eq. 9), cached."""
    steps = np.arange(1, n_joints + 1, dtype=np.float64)
    steps.flags.writeable = False
    return steps


@dataclass(frozen=True, eq=False)
class Twisting:
    """Eqs. 8, 9 (the ``Gait`` protocol)."""

    name: str = "twisting"
    equations: str = "Eqs. 8, 9"
    params: tuple[ParamRange, ...] = standard("G", "roll_speed")
    morphology: str | None = None
    rolls: bool = True
    wave: bool = False

    def angles(
        self, phase: FloatArray, params: GaitParams, *, n_joints: int, beta0: npt.ArrayLike | None,
        roll_angle: FloatArray, flip: bool,
    ) -> tuple[FloatArray, FloatArray]:
        base = np.zeros(n_joints) if beta0 is None else np.asarray(beta0, dtype=np.float64)
        if base.shape != (n_joints,):
            raise ValueError(f"beta0 must have shape ({n_joints},), got {base.shape}")
        beta = base + _plane_steps(n_joints) * roll_angle
        beta = np.broadcast_to(beta, np.broadcast_shapes(beta.shape, phase.shape)).copy()
        return np.zeros(beta.shape), beta

    def rates(
        self, phase: FloatArray, params: GaitParams, *, n_joints: int, flip: bool
    ) -> tuple[FloatArray, FloatArray]:
        i = np.arange(n_joints)
        shape = (*phase.shape[:-1], n_joints)
        return np.zeros(shape), np.broadcast_to((i + 1) * float(params.roll_speed), shape).copy()

    def amplitudes(self, params: GaitParams, *, n_joints: int) -> FloatArray:
        return np.zeros(n_joints)  # Eq. 8: straight joints

    def peak_bends(self, params: GaitParams, *, n_joints: int) -> FloatArray:
        return np.zeros(n_joints)

    def wave_offsets(self, n_joints: int, *, flip: bool) -> FloatArray | None:
        return None

    def report_checks(self, params: GaitParams) -> tuple[str, ...]:
        # Sec. IV-A: the joints stay straight and each base turns at roll_speed relative to its predecessor.
        return ("bend", "roll_speed")


GAIT = register(Twisting())
