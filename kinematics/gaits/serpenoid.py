"""The travelling serpenoid wave shared by lateral undulation, sidewinding and rolling (paper Eqs. 4, 6, 7):

    alpha_i = s_i A_i sin(2 pi xi i/N - phi + c_i) + offset,    beta = the gait's morphology (Eqs. 3, 5),

with the gait's per-joint amplitude A_i, phase constant c_i and turning offset, and s_i = -1 on a joint whose
plane is flipped when flip compensation is on (``plane_flip_signs``). A gait module subclasses
:class:`SerpenoidGait` and says what A_i, c_i and the offset are.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinematics.gaits.base import FloatArray, GaitParams, ParamRange
from kinematics.morphology import morphology_beta, plane_flip_signs


@functools.lru_cache(maxsize=64)
def _constants(gait: SerpenoidGait, n_joints: int) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Per-gait constants, cached because the real-time loop asks every tick: joint indices i, the phase
    constants c_i, the morphology's beta (Eqs. 3, 5) and its ``plane_flip_signs``."""
    i = np.arange(n_joints, dtype=np.float64)
    offsets = gait.phase_constants(i)
    beta = morphology_beta(gait.morphology, n_joints) if gait.morphology is not None else np.zeros(n_joints)
    flips = plane_flip_signs(beta)
    for arr in (i, offsets, beta, flips):
        arr.flags.writeable = False
    return i, offsets, beta, flips


@dataclass(frozen=True, eq=False)
class SerpenoidGait:
    """A travelling-wave gait (the ``Gait`` protocol); subclasses override :meth:`joint_amplitudes` and, as
    needed, :meth:`phase_constants` and :meth:`bend_offset`. Compared and hashed by identity (``eq=False``):
    the per-tick constants are cached per registered object, and hashing the fields every tick would cost
    more than the wave."""

    name: str
    equations: str
    params: tuple[ParamRange, ...]
    morphology: str | None
    rolls: bool = False
    wave: bool = True

    def joint_indices(self, n_joints: int) -> FloatArray:
        """0, 1, ..., N - 1 as floats (cached, read-only)."""
        return _constants(self, n_joints)[0]

    def joint_amplitudes(self, params: GaitParams, n_joints: int) -> FloatArray:
        """A_i, shape (N,)."""
        return np.full(n_joints, float(params.A))

    def phase_constants(self, i: FloatArray) -> FloatArray:
        """c_i at joint indices ``i`` (0 for every joint by default)."""
        return np.zeros(len(i))

    def bend_offset(self, params: GaitParams) -> float:
        """Offset added to every bend, radians (0 by default)."""
        return 0.0

    # -- the Gait protocol --------------------------------------------------------------------------------

    def amplitudes(self, params: GaitParams, *, n_joints: int) -> FloatArray:
        return self.joint_amplitudes(params, n_joints)

    def peak_bends(self, params: GaitParams, *, n_joints: int) -> FloatArray:
        return self.amplitudes(params, n_joints=n_joints) + abs(self.bend_offset(params))

    def _signed(self, params: GaitParams, n_joints: int, flip: bool) -> FloatArray:
        amps = self.amplitudes(params, n_joints=n_joints)
        if flip:
            amps = amps * _constants(self, n_joints)[3]
        return amps

    def angles(
        self, phase: FloatArray, params: GaitParams, *, n_joints: int, beta0: npt.ArrayLike | None,
        roll_angle: FloatArray, flip: bool,
    ) -> tuple[FloatArray, FloatArray]:
        i, offsets, morph_beta, _ = _constants(self, n_joints)
        spatial = (2.0 * math.pi * params.xi / n_joints) * i
        alpha = self._signed(params, n_joints, flip) * np.sin(spatial - phase + offsets)
        off = self.bend_offset(params)
        if off != 0.0:
            alpha = alpha + off
        if alpha.ndim == 1:
            return alpha, morph_beta.copy()
        return alpha, np.broadcast_to(morph_beta, alpha.shape).copy()

    def rates(
        self, phase: FloatArray, params: GaitParams, *, n_joints: int, flip: bool
    ) -> tuple[FloatArray, FloatArray]:
        i, offsets, _, _ = _constants(self, n_joints)
        spatial = (2.0 * math.pi * params.xi / n_joints) * i
        rate = -2.0 * math.pi * params.omega * self._signed(params, n_joints, flip)
        dalpha = rate * np.cos(spatial - phase + offsets)
        return dalpha, np.zeros(dalpha.shape)

    def wave_offsets(self, n_joints: int, *, flip: bool) -> FloatArray | None:
        _, offsets, _, flips = _constants(self, n_joints)
        c = np.array(offsets)
        if flip:
            c = c + np.where(flips < 0, math.pi, 0.0)
        return c

    def report_checks(self, params: GaitParams) -> tuple[str, ...]:
        # Sec. IV-A: amplitudes, frequencies and phase drift of the wave, and the planes held; with omega = 0
        # the wave does not advance, so the bends are checked against the command instead.
        return ("wave", "beta") if params.omega != 0 else ("bend", "beta")
