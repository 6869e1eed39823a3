"""Rolling (paper Eq. 7): the sidewinding wave of Eq. 6 with one amplitude A on every joint, in the
sidewinding morphology (Eq. 5)."""

from __future__ import annotations

from dataclasses import dataclass

from kinematics.gaits.base import FloatArray, register, standard
from kinematics.gaits.serpenoid import SerpenoidGait
from kinematics.gaits.sidewinding import quarter_lag


@dataclass(frozen=True, eq=False)
class Rolling(SerpenoidGait):
    """Eq. 7: A sin(2 pi xi i/N - phi [- pi/2 on even joints])."""

    def phase_constants(self, i: FloatArray) -> FloatArray:
        return quarter_lag(i)


GAIT = register(Rolling(
    name="rolling", equations="Eqs. 5, 7",
    params=standard("A", "xi", "omega", "G"), morphology="sidewinding",
))
