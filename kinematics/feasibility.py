"""Can the servos follow a gait? Peak motor speeds of a gait (paper Eqs. 1, 2, 4, 6, 7, 9) vs servo limits.

Cable spool speed = |dL/dalpha| |dalpha/dt| / pulley radius, with dL/dalpha from the compliant policy
(Eq. 2, so slack bands count at l0). Rolling motor speed = relative base speed x 13 (gear). Compare with
MOTOR_MAX_SPEED_RAD_S: about 6.39 rad/s for the 2XL430-W250 and 7.44 rad/s for the XC330-T288 at 12 V.
Example: the paper's rolling trial, A = 60 deg at "4 Hz", needs about 9x the 2XL430's no-load speed with
the default geometry.

:func:`ramp_limits` extends the same model to every ramp the planner makes (A, A_H, A_V, the turning offset,
xi, G and the start/stop envelope): the wave's own spool speed plus what each ramp adds stays within
margin x no-load speed, so a commanded trajectory is feasible by construction (see docs/kinematics.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from types import MappingProxyType

import numpy as np
import numpy.typing as npt

from kinematics.cables import compliant_cable_slopes
from kinematics.gaits import GaitParams, gait_amplitudes, gait_angles, gait_peak_bends, gait_rates, get
from kinematics.geometry import RobotGeometry
from kinematics.motors import (
    CABLE_MOTOR_MODEL,
    DEFAULT_SPEED_MARGIN,
    MOTOR_MAX_SPEED_RAD_S,
    ROLL_MOTOR_MODEL,
)

_DEFAULT = RobotGeometry()
_SAMPLES = 2048


def peak_motor_speeds(
    gait: str, params: GaitParams, geometry: RobotGeometry = _DEFAULT
) -> tuple[float, float]:
    """Peak speeds (cable_motor_rad_s, roll_motor_rad_s) at the motor shafts over one gait cycle.

    Cable: max over joints, both cables and one wave period of |dL/dalpha (Eq. 2)| |dalpha/dt (Eqs. 4, 6, 7)|
    / pulley radius, sampled at 2048 phases. Roll: |roll_speed| x gear ratio for twisting (Eq. 9: every base
    turns at roll_speed relative to its predecessor; any gait whose ``Gait.rolls``), else 0 (the bases hold
    still). Compare with
    ``MOTOR_MAX_SPEED_RAD_S["2XL430-W250"]`` and ``["XC330-T288"]``.
    """
    n = geometry.n_joints
    roll = abs(params.roll_speed) * geometry.roll_gear_ratio if get(gait).rolls else 0.0
    phase = np.linspace(0.0, 2.0 * math.pi, _SAMPLES, endpoint=False)
    alpha, _ = gait_angles(gait, phase, params, n_joints=n)
    dalpha, _ = gait_rates(gait, phase, params, n_joints=n)
    amps = gait_peak_bends(gait, params, n_joints=n)
    slope_l, slope_r = compliant_cable_slopes(alpha, amps, params.G, geometry)
    speed = np.maximum(np.abs(slope_l * dalpha), np.abs(slope_r * dalpha)) / geometry.pulley_radius_m
    return float(speed.max(initial=0.0)), float(roll)


def max_gait_frequency_hz(
    gait: str,
    params: GaitParams,
    geometry: RobotGeometry = _DEFAULT,
    *,
    cable_limit_rad_s: float | None = None,
) -> float:
    """Largest |omega| (Hz) at which the cable spools keep within ``cable_limit_rad_s`` (default: the 2XL430's
    no-load speed) for this gait's amplitudes and G. Spool speed is proportional to |omega| (Eqs. 4, 6, 7),
    so one evaluation at omega = 1 Hz suffices. Infinite when the joints do not move (twisting, A = 0)."""
    limit = MOTOR_MAX_SPEED_RAD_S[CABLE_MOTOR_MODEL] if cable_limit_rad_s is None else cable_limit_rad_s
    per_hz, _ = peak_motor_speeds(gait, replace(params, omega=1.0), geometry)
    return math.inf if per_hz == 0.0 else limit / per_hz


def max_roll_speed(geometry: RobotGeometry = _DEFAULT, *, roll_limit_rad_s: float | None = None) -> float:
    """Largest twisting roll_speed (Eq. 9's omega, rad/s relative per base) the XC330 allows: motor limit over
    the 1:13 gear (paper Sec. II-B)."""
    limit = MOTOR_MAX_SPEED_RAD_S[ROLL_MOTOR_MODEL] if roll_limit_rad_s is None else roll_limit_rad_s
    return limit / geometry.roll_gear_ratio


RAMP_RESERVE = 0.05
"""Share of the cable speed budget (margin x no-load speed) kept free for ramps: a gait whose wave needs more
than (1 - RAMP_RESERVE) of it cannot be started, stopped or changed in bounded time, so ``ramp_limits``
calls it infeasible. The slowest ramp is then RAMP_RESERVE x budget / sensitivity (docs/kinematics.md)."""

RAMP_CHANNELS = ("A", "offset", "xi", "G", "envelope")
"""The planner's ramps, as :meth:`RampLimits.scale` names their steps: "A" is the largest step of A, A_h and
A_v (each joint has one of them), "offset" the turning offset's, "envelope" the start/stop envelope's."""


@dataclass(frozen=True)
class RampLimits:
    """How fast each ramp may go while the wave runs, from the :func:`peak_motor_speeds` model.

    The condition, per cable and tick, is  e W + sum_k c_k |dp_k/dt| <= B  (e the envelope, W the wave's own
    peak spool surface speed, c_k the sensitivity of the cable length to ramp k, B the budget). Each ``*_s``
    rate is the largest for that ramp ALONE at full envelope, (B - W) / c_k; when several ramp in the same
    tick, :meth:`scale` shrinks their steps together so the sum stays within B.
    """

    A_rad_s: float
    """Largest |dA/dt| (and of A_h, A_v), rad/s."""
    offset_rad_s: float
    """Largest |d offset/dt|, rad/s (lateral undulation; inf for the other gaits)."""
    xi_per_s: float
    """Largest |dxi/dt|, 1/s."""
    G_per_s: float
    """Largest |dG/dt|, 1/s."""
    envelope_per_s: float
    """Largest |de/dt| of the start/stop envelope at e = 1, 1/s (ramp_s >= 1 / this). Below e = 1 the wave
    needs less, so :meth:`scale` allows more."""
    budget_m_s: float
    """B: margin x 2XL430 no-load speed x pulley radius, cable metres per second."""
    wave_m_s: float
    """W: the wave's peak spool surface speed over the ramp's range of parameters, m/s."""
    sensitivity: Mapping[str, float]
    """c_k per channel of RAMP_CHANNELS: cable m/s per unit/s of that ramp (m/rad, or m for xi, G, e)."""
    reserve: float = RAMP_RESERVE
    """The share of B a feasible ramp keeps free (see RAMP_RESERVE)."""
    omega_max_hz: float = math.inf
    """Largest |omega| at which the wave leaves ``reserve`` x B free (same amplitudes, G)."""
    problem: str | None = None
    """Why the ramp cannot be made feasible by its rates alone (None when it can)."""

    @property
    def headroom_m_s(self) -> float:
        """B - W at full envelope, m/s."""
        return self.budget_m_s - self.wave_m_s

    @property
    def feasible(self) -> bool:
        """The wave leaves at least ``reserve`` x B for the ramps, and no Eq. 2 jump is in reach."""
        return self.problem is None and self.headroom_m_s >= self.reserve * self.budget_m_s * (1 - 1e-9)

    def scale(self, steps: Mapping[str, float], dt: float, *, envelope: float = 1.0) -> float:
        """Factor in [0, 1] to multiply one tick's ramp steps by (all of them, so they stay proportional).

        ``steps`` maps channel names (RAMP_CHANNELS) to the step each ramp would take in this tick of ``dt``
        seconds (at most its configured slew rate x dt); ``envelope`` is the largest envelope of the tick.
        1 when the steps already fit, 0 only when the wave alone fills the budget (an infeasible ramp).
        """
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        unknown = set(steps) - set(RAMP_CHANNELS)
        if unknown:
            raise ValueError(f"steps must name channels of {list(RAMP_CHANNELS)}, got {sorted(unknown)}")
        need = sum(self.sensitivity[k] * abs(float(v)) for k, v in steps.items()) / dt
        free = self.budget_m_s - min(max(float(envelope), 0.0), 1.0) * self.wave_m_s
        if need <= free:
            return 1.0
        return max(free, 0.0) / need


def _upper(a: GaitParams, b: GaitParams) -> GaitParams:
    """The corner of the box [a, b] where the wave is fastest: each magnitude at its larger value."""
    off = a.offset if abs(a.offset) >= abs(b.offset) else b.offset
    omega = a.omega if abs(a.omega) >= abs(b.omega) else b.omega
    return replace(
        a, A=max(a.A, b.A), A_h=max(a.A_h, b.A_h), A_v=max(a.A_v, b.A_v), offset=off, omega=omega,
        G=float(max(np.max(a.G), np.max(b.G))),
    )


def ramp_limits(
    gait: str,
    params: GaitParams,
    geometry: RobotGeometry = _DEFAULT,
    *,
    margin: float = DEFAULT_SPEED_MARGIN,
    toward: GaitParams | None = None,
    rest: npt.ArrayLike | None = None,
    reserve: float = RAMP_RESERVE,
) -> RampLimits:
    """The largest ramp rates that keep every cable spool within ``margin`` x the 2XL430's no-load speed.

    The ramp runs from ``params`` to ``toward`` (default: ``params``, only the envelope moves); every bound
    holds over the whole box of parameters in between, so limits computed when a command lands hold until
    its ramp ends. The envelope blends the wave with ``rest`` (the pose it starts from or stops to; default
    straight). The commanded bend is alpha = e alpha_w(phase; A, offset, xi) + (1 - e) rest and the cable
    length L(alpha, band, G) is Eq. 2 with the band over the gait's peak bends, so

        dL/dt = dL/dalpha (e dalpha_w/dt + e dalpha_w/dA dA/dt + ... + (alpha_w - rest) de/dt)
                + dL/dband dband/dt + dL/dG dG/dt,

    each term bounded by its supremum over the box (derivation in docs/kinematics.md). The twisting bases
    need no limit: a roll speed ramping between two feasible values, or scaled by e <= 1, stays feasible.
    """
    if not (0 < margin <= 1):
        raise ValueError(f"margin must be in (0, 1], got {margin!r}")
    if not (0 <= reserve < 1):
        raise ValueError(f"reserve must be in [0, 1), got {reserve!r}")
    n = geometry.n_joints
    g = get(gait)
    to = params if toward is None else toward
    r = np.zeros(n) if rest is None else np.abs(np.asarray(rest, dtype=np.float64))
    if r.shape != (n,):
        raise ValueError(f"rest must have shape ({n},), got {r.shape}")
    l0, rc, phi = geometry.slack_m_per_rad, geometry.cable_radius_m, geometry.cable_angle_rad
    budget = margin * MOTOR_MAX_SPEED_RAD_S[CABLE_MOTOR_MODEL] * geometry.pulley_radius_m
    band_lo = np.minimum(gait_peak_bends(gait, params, n_joints=n), gait_peak_bends(gait, to, n_joints=n))
    band_hi = np.maximum(gait_peak_bends(gait, params, n_joints=n), gait_peak_bends(gait, to, n_joints=n))
    amp_hi = np.maximum(gait_amplitudes(gait, params, n_joints=n), gait_amplitudes(gait, to, n_joints=n))
    # Per-joint G (Eq. 2's G_i): the box spans every joint's value, a bound for each of them.
    g_lo = float(min(np.min(params.G), np.min(to.G)))
    g_hi = float(max(np.max(params.G), np.max(to.G)))
    reach = np.maximum(band_hi, r)  # the largest |alpha| the blend reaches per joint
    # The slack branch of Eq. 2 is reachable once G > 0 (for a wave inside its band) or a rest pose lies
    # beyond the band; its slope is l0 > sqrt(Lc^2 + Lj^2) >= any exact slope.
    slack = (g_hi > 0) | (r > band_lo)
    exact = rc * np.sin(np.minimum(phi + 0.5 * reach, 0.5 * math.pi))
    slope = np.where(slack, l0, exact)
    # dL/dband on the slack branch: (2G - 1)(l0 - rc sin(phi + gamma/2)) for G < 1 (gamma = (2G - 1) band),
    # (2G - 1) l0 - rc sin(phi + band/2) for G >= 1.
    s_below: float | npt.NDArray[np.float64] = 0.0
    if g_lo < 1:
        k = max(abs(2 * g_lo - 1), abs(2 * min(g_hi, 1.0) - 1))
        s_below = k * (l0 - rc * np.sin(phi - 0.5 * band_hi))
    s_above = (2 * g_hi - 1) * l0 - rc * math.sin(phi) if g_hi >= 1 else 0.0
    d_band = np.where(slack, np.maximum(s_below, s_above), 0.0)
    # dL/dG on the slack branch: 2 band (l0 - rc sin(phi + gamma/2)) for G < 1, 2 band l0 for G >= 1.
    gamma_min = np.minimum((2 * g_lo - 1) * band_hi, (2 * g_lo - 1) * band_lo)
    per_g = l0 if g_hi >= 1 else l0 - rc * np.sin(phi + 0.5 * gamma_min)
    d_G = np.where(slack, 2.0 * band_hi * per_g, 0.0)
    i = np.arange(n)
    sens = {
        "A": float(np.max(slope + d_band)),
        "offset": float(np.max(slope + d_band)) if any(p.attr == "offset" for p in g.params) else 0.0,
        "xi": float(np.max(slope * amp_hi * 2 * math.pi * i / n, initial=0.0)),
        "G": float(np.max(d_G, initial=0.0)),
        "envelope": float(np.max(slope * (band_hi + r), initial=0.0)),
    }
    if not g.wave:  # the joints hold straight (twisting, Eq. 8): no wave to ramp
        sens["A"] = sens["offset"] = sens["xi"] = sens["G"] = 0.0
    corner = _upper(params, to)
    if not g.wave:
        wave = 0.0
    elif not np.any(r > 0):
        # With a straight rest pose the blend e alpha_w never needs more than e W (docs/kinematics.md).
        wave = peak_motor_speeds(gait, corner, geometry)[0] * geometry.pulley_radius_m
    else:
        wave = float(np.max(slope * amp_hi)) * 2 * math.pi * abs(corner.omega)
    problem = None
    if g_hi > 1 and np.any(r > band_lo):
        problem = (
            "a rest pose beyond the band at G > 1 crosses the jump of Eq. 2 at |alpha| = (2G - 1) A; "
            "fade the old wave out to straight first, or keep G <= 1"
        )
    headroom = max(budget - wave, 0.0)

    def rate(c: float) -> float:
        return math.inf if c == 0.0 else headroom / c

    per_hz = wave / abs(corner.omega) if corner.omega != 0 else 0.0
    return RampLimits(
        A_rad_s=rate(sens["A"]),
        offset_rad_s=rate(sens["offset"]),
        xi_per_s=rate(sens["xi"]),
        G_per_s=rate(sens["G"]),
        envelope_per_s=rate(sens["envelope"]),
        budget_m_s=budget,
        wave_m_s=wave,
        sensitivity=MappingProxyType(sens),
        reserve=reserve,
        omega_max_hz=math.inf if per_hz == 0 else (1 - reserve) * budget / per_hz,
        problem=problem,
    )
