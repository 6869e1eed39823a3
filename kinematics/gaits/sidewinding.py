"""Sidewinding (paper Eq. 6) in the sidewinding morphology (Eq. 5): odd (horizontal) joints
A_h sin(2 pi xi i/N - phi), even (vertical) joints A_v sin(2 pi xi i/N - phi - pi/2)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from kinematics.gaits.base import FloatArray, GaitParams, register, standard
from kinematics.gaits.serpenoid import SerpenoidGait


def quarter_lag(i: FloatArray) -> FloatArray:
    """The extra -pi/2 of the even (vertical) joints of Eqs. 6 and 7."""
    return np.where(i % 2 == 0, -0.5 * math.pi, 0.0)


@dataclass(frozen=True, eq=False)
class Sidewinding(SerpenoidGait):
    """Eq. 6: A_h on the odd joints, A_v on the even ones, the even ones a quarter wave behind."""

    def joint_amplitudes(self, params: GaitParams, n_joints: int) -> FloatArray:
        i = self.joint_indices(n_joints)
        return np.where(i % 2 == 1, params.A_h, params.A_v)

    def phase_constants(self, i: FloatArray) -> FloatArray:
        return quarter_lag(i)


GAIT = register(Sidewinding(
    name="sidewinding", equations="Eqs. 5, 6",
    params=standard("xi", "omega", "G", "A_h", "A_v"), morphology="sidewinding",
))
