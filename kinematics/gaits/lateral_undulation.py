"""Lateral undulation (paper Eq. 4) in the planar morphology (Eq. 3):
alpha_i = A sin(2 pi xi i/N - phi) + offset, every plane horizontal.

The turning offset (not in the paper; 0 by default) steers, so the peak bend is A + |offset|.
"""

from __future__ import annotations

from dataclasses import dataclass

from kinematics.gaits.base import GaitParams, register, standard
from kinematics.gaits.serpenoid import SerpenoidGait


@dataclass(frozen=True, eq=False)
class LateralUndulation(SerpenoidGait):
    """Eq. 4, with the turning offset."""

    def bend_offset(self, params: GaitParams) -> float:
        return float(params.offset)


GAIT = register(LateralUndulation(
    name="lateral_undulation", equations="Eqs. 3, 4",
    params=standard("A", "xi", "omega", "G", "offset"), morphology="planar",
))
