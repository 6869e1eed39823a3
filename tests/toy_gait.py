"""A fifth, toy gait in one file: a standing wave, to prove that a gait is one module.

    alpha_i = A cos(2 pi xi i/N) sin(phi),    beta = planar (Eq. 3),

every joint bending in phase (or in antiphase) with its own amplitude |A cos(2 pi xi i/N)|: nothing travels,
so the body flexes in place. It uses A (at most 45 deg: a range of its own, narrower than the table's),
xi, omega and G, and judges a trial by its own report check, ``standing_wave`` (each joint's amplitude, and
every joint in phase or antiphase with joint 0), plus the paper's plane check. Not a paper gait: tests
register it (:func:`register`) and unregister it (:func:`unregister`) afterwards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

import kinematics as kin
from kinematics.analysis import fit_sinusoid
from kinematics.gaits import ParamRange, standard
from server.trials import report as trial_report
from server.trials.series import Segment, TrialSeries

NAME = "toy_standing"
A_MAX_DEG = 45.0
"""The toy's own upper bound of A, degrees (the table allows 70)."""
CHECK = "standing_wave"
"""Its report check family."""

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class StandingWave:
    """The ``kinematics.Gait`` protocol for alpha_i = A cos(2 pi xi i/N) sin(phi)."""

    name: str = NAME
    equations: str = "toy (not in the paper)"
    params: tuple[ParamRange, ...] = (
        kin.PARAM_RANGES["A"].within(0.0, math.radians(A_MAX_DEG), why_hi="the toy gait's own limit"),
        *standard("xi", "omega", "G"),
    )
    morphology: str | None = "planar"
    rolls: bool = False
    wave: bool = True

    @staticmethod
    def shape(params: kin.GaitParams, n_joints: int) -> FloatArray:
        """A cos(2 pi xi i/N), the signed amplitude of each joint."""
        i = np.arange(n_joints, dtype=np.float64)
        return float(params.A) * np.cos(2.0 * math.pi * params.xi * i / n_joints)

    def angles(self, phase: FloatArray, params: kin.GaitParams, *, n_joints: int, beta0: Any,
               roll_angle: FloatArray, flip: bool) -> tuple[FloatArray, FloatArray]:
        alpha = self.shape(params, n_joints) * np.sin(phase)
        return alpha, np.zeros(alpha.shape)

    def rates(self, phase: FloatArray, params: kin.GaitParams, *, n_joints: int,
              flip: bool) -> tuple[FloatArray, FloatArray]:
        dalpha = self.shape(params, n_joints) * 2.0 * math.pi * params.omega * np.cos(phase)
        return dalpha, np.zeros(dalpha.shape)

    def amplitudes(self, params: kin.GaitParams, *, n_joints: int) -> FloatArray:
        return np.abs(self.shape(params, n_joints))

    def peak_bends(self, params: kin.GaitParams, *, n_joints: int) -> FloatArray:
        return self.amplitudes(params, n_joints=n_joints)

    def wave_offsets(self, n_joints: int, *, flip: bool) -> FloatArray | None:
        return None  # no travelling wave: xi is not read back from phases

    def report_checks(self, params: kin.GaitParams) -> tuple[str, ...]:
        return (CHECK, "beta") if params.omega != 0 else ("bend", "beta")


def standing_wave_checks(series: TrialSeries, seg: Segment, tol: trial_report.Tolerances,
                         src: trial_report.Source, out: dict[str, Any]) -> list[dict]:
    """The toy's criteria: each joint's amplitude at the commanded frequency within ``tolerance_deg`` of the
    commanded one, and each joint's phase within ``phase_tolerance_deg`` of joint 0's or its opposite."""
    p, w = seg.params, slice(seg.settled, seg.stop)
    t, cmd, meas = series.t[w], series.alpha_cmd[w], src.alpha[w]
    f = abs(p.omega)
    cycles = float(t[-1] - t[0]) * f if len(t) > 1 else 0.0
    out["cycles"] = round(cycles, 3)
    short = None if cycles >= tol.min_cycles and len(t) >= 8 else f"the segment holds {cycles:.2f} cycles"
    checks, phases = [], []
    for j in range(series.n_joints):
        ok = np.isfinite(meas[:, j])
        reason = short
        if reason is None and float(np.mean(ok)) < tol.min_observable_share:
            reason = src.unseen(w, j, float(np.mean(ok)), tol.min_observable_share, 0.0)
        a_cmd = math.degrees(fit_sinusoid(t, cmd[:, j], frequency_hz=f).amplitude) if short is None else None
        a_meas = None
        if reason is None:
            fit = fit_sinusoid(t[ok], meas[ok, j], frequency_hz=f)
            a_meas = math.degrees(fit.amplitude)
            phases.append((j, fit.phase))
        checks.append(trial_report.make_check("amplitude", j, a_cmd, a_meas, "deg", tol.tolerance_deg,
                                              label="amplitude", reason=reason))
    worst, reason = None, short or (None if len(phases) >= 2 else "needs 2 observable joints")
    if reason is None:
        ref = phases[0][1]
        # In phase or in antiphase: the phase difference modulo pi, wrapped to (-90, 90] deg.
        worst = max(abs((math.degrees(ph - ref) + 90.0) % 180.0 - 90.0) for _, ph in phases[1:])
    checks.append(trial_report.make_check("standing", None, 0.0, worst, "deg", tol.phase_tolerance_deg,
                                          label="phase away from a standing wave", reason=reason))
    return checks


def register() -> StandingWave:
    """Register the toy gait and its report check (ValueError if either name is taken)."""
    gait = StandingWave()
    # The loader lets a report child process (server.trials.summary) register the toy too.
    kin.register_gait(gait, loader=f"{__name__}:register")
    try:
        trial_report.register_check(CHECK, standing_wave_checks)
    except ValueError:
        kin.unregister_gait(NAME)
        raise
    return gait


def unregister() -> None:
    """Undo :func:`register`."""
    kin.unregister_gait(NAME)
    trial_report.unregister_check(CHECK)
