"""Morphology transitions (paper Sec. III-C): straighten, align the planes (home), roll, hand back.

Every segment moves all joints together along one minimum-jerk profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5,
so each segment starts and ends at rest (zero velocity and acceleration) and is as long as its slowest joint
needs under the limits. Plans are in absolute beta; "home" is all beta = 0 with straight joints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from kinematics.geometry import RobotGeometry
from kinematics.morphology import absolute_roll, relative_roll
from kinematics.motors import (
    CABLE_MOTOR_MODEL,
    DEFAULT_SPEED_MARGIN,
    MOTOR_MAX_SPEED_RAD_S,
    ROLL_MOTOR_MODEL,
)

FloatArray = npt.NDArray[np.float64]

MIN_JERK_PEAK_VELOCITY = 15.0 / 8.0
"""Peak of ds/dtau for the minimum-jerk profile (at tau = 1/2)."""
MIN_JERK_PEAK_ACCEL = 10.0 / math.sqrt(3.0)
"""Peak of |d2s/dtau2| for the minimum-jerk profile (at tau = 1/2 -+ sqrt(3)/6)."""

PHASE_NAMES = ("straighten", "home", "roll")
"""Segments of every transition, in order (paper Sec. III-C). After "roll" control is handed back."""


def max_bend_rate(geometry: RobotGeometry, *, margin: float = DEFAULT_SPEED_MARGIN) -> float:
    """Fastest bend rate (rad/s) the cable spools allow at any G: the 2XL430 no-load speed times the spool
    radius, over the steepest cable slope (the larger of l0 and the largest slope of Eq. 1 in the bend range),
    times ``margin``."""
    steepest = max(
        geometry.slack_m_per_rad,
        geometry.cable_radius_m
        * math.sin(min(geometry.cable_angle_rad + geometry.bend_limit_rad / 2, math.pi / 2)),
    )
    return margin * MOTOR_MAX_SPEED_RAD_S[CABLE_MOTOR_MODEL] * geometry.pulley_radius_m / steepest


def max_roll_rate(geometry: RobotGeometry, *, margin: float = DEFAULT_SPEED_MARGIN) -> float:
    """Fastest rolling-base output rate (rad/s): XC330 no-load speed over the 1:13 gear, times ``margin``."""
    return margin * MOTOR_MAX_SPEED_RAD_S[ROLL_MOTOR_MODEL] / geometry.roll_gear_ratio


_GEOMETRY = RobotGeometry()


@dataclass(frozen=True)
class TransitionLimits:
    """Speed (and optional acceleration) bounds for :func:`plan_transition`.

    The defaults are half the no-load speeds of the servos at 12 V with the default geometry: about
    1.0 rad/s of bend and 0.29 rad/s (16 deg/s) of rolling-base output. Use :meth:`from_motors` for another
    geometry or margin.
    """

    max_bend_rate_rad_s: float = field(default_factory=lambda: max_bend_rate(_GEOMETRY))
    """Largest |dalpha/dt| of any joint, rad/s."""
    max_roll_rate_rad_s: float = field(default_factory=lambda: max_roll_rate(_GEOMETRY))
    """Largest |dbeta_rel/dt| of any rolling base (its gear output, relative to the module before), rad/s."""
    max_bend_accel_rad_s2: float | None = None
    """Largest |d2alpha/dt2|, rad/s^2; None leaves acceleration to the speed bound."""
    max_roll_accel_rad_s2: float | None = None
    """Largest |d2beta_rel/dt2|, rad/s^2; None leaves acceleration to the speed bound."""

    def __post_init__(self) -> None:
        for name in (
            "max_bend_rate_rad_s",
            "max_roll_rate_rad_s",
            "max_bend_accel_rad_s2",
            "max_roll_accel_rad_s2",
        ):
            value = getattr(self, name)
            if value is None and name.endswith("accel_rad_s2"):
                continue
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")

    @classmethod
    def from_motors(
        cls, geometry: RobotGeometry, *, margin: float = DEFAULT_SPEED_MARGIN
    ) -> TransitionLimits:
        """Limits from the servos' no-load speeds (MOTOR_MAX_SPEED_RAD_S) for ``geometry`` x ``margin``."""
        if not (0 < margin <= 1):
            raise ValueError(f"margin must be in (0, 1], got {margin!r}")
        return cls(
            max_bend_rate_rad_s=max_bend_rate(geometry, margin=margin),
            max_roll_rate_rad_s=max_roll_rate(geometry, margin=margin),
        )


@dataclass(frozen=True)
class TransitionPhase:
    """One named segment of a transition."""

    name: str
    """"straighten", "home" or "roll"."""
    start_s: float
    """Time the segment starts, seconds from the start of the transition."""
    end_s: float
    """Time the segment ends, seconds; equal to start_s when the segment has nothing to do."""

    @property
    def duration_s(self) -> float:
        """Length of the segment, seconds."""
        return self.end_s - self.start_s


def _min_jerk(tau: FloatArray) -> tuple[FloatArray, FloatArray]:
    tau = np.clip(tau, 0.0, 1.0)
    t2 = tau * tau
    s = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    ds = 30.0 * t2 * (1.0 - tau) ** 2
    return s, ds


def _segment_duration(delta: float, rate: float, accel: float | None) -> float:
    if delta <= 0.0:
        return 0.0
    t = MIN_JERK_PEAK_VELOCITY * delta / rate
    if accel is not None:
        t = max(t, math.sqrt(MIN_JERK_PEAK_ACCEL * delta / accel))
    return t


class Transition:
    """A planned transition: ``sample(t)`` gives (alpha[N], beta[N]) at any t, clamped to [0, duration]."""

    def __init__(
        self,
        *,
        waypoints: FloatArray,
        phases: tuple[TransitionPhase, ...],
    ) -> None:
        # waypoints: (S+1, 2, N) = (alpha, beta) at each segment boundary.
        self._waypoints = waypoints
        self._starts = np.array([p.start_s for p in phases])
        self._ends = np.array([p.end_s for p in phases])
        self._durations = self._ends - self._starts
        self.phases: tuple[TransitionPhase, ...] = phases
        """Named segments in order: straighten, home, roll."""
        self.duration: float = float(self._ends[-1]) if phases else 0.0
        """Total length, seconds."""

    @property
    def start(self) -> tuple[FloatArray, FloatArray]:
        """(alpha, beta) at t = 0."""
        return self._waypoints[0, 0].copy(), self._waypoints[0, 1].copy()

    @property
    def final(self) -> tuple[FloatArray, FloatArray]:
        """(alpha, beta) at the end: straight joints and the target planes."""
        return self._waypoints[-1, 0].copy(), self._waypoints[-1, 1].copy()

    def _locate(self, t: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        tt = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration)
        last = len(self._ends) - 1
        k = np.minimum(np.searchsorted(self._ends, tt, side="left"), last)
        # From the end on, the last segment (even one too short to register in float time) has finished.
        k = np.where(tt >= self.duration, last, k)
        dur = self._durations[k]
        tau = np.where(dur > 0, (tt - self._starts[k]) / np.where(dur > 0, dur, 1.0), 1.0)
        tau = np.where(tt >= self.duration, 1.0, tau)
        return tt, k, tau

    def sample(self, t: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(alpha, beta) at time t (s), each of shape t.shape + (N,). Before 0 it holds the start, after
        ``duration`` the final pose."""
        _, k, tau = self._locate(t)
        s, _ = _min_jerk(tau)
        a0, a1 = self._waypoints[k], self._waypoints[k + 1]
        # At a segment's end return its waypoint itself: a0 + 1 * (a1 - a0) can miss a1 by rounding.
        pose = np.where((tau >= 1.0)[..., None, None], a1, a0 + s[..., None, None] * (a1 - a0))
        return pose[..., 0, :], pose[..., 1, :]

    def velocity(self, t: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(dalpha/dt, dbeta/dt) at time t, rad/s; zero outside [0, duration]."""
        tq = np.asarray(t, dtype=np.float64)
        _, k, tau = self._locate(tq)
        _, ds = _min_jerk(tau)
        dur = self._durations[k]
        rate = np.where(dur > 0, ds / np.where(dur > 0, dur, 1.0), 0.0)
        rate = np.where((tq < 0) | (tq > self.duration), 0.0, rate)
        a0, a1 = self._waypoints[k], self._waypoints[k + 1]
        vel = rate[..., None, None] * (a1 - a0)
        return vel[..., 0, :], vel[..., 1, :]

    def phase_at(self, t: float) -> str:
        """Name of the segment running at time t ("done" after the end, the first segment before 0)."""
        if t >= self.duration:
            return "done"
        for p in self.phases:
            if t < p.end_s:
                return p.name
        return "done"

    def __repr__(self) -> str:
        parts = ", ".join(f"{p.name}={p.duration_s:.2f}s" for p in self.phases)
        return f"Transition(duration={self.duration:.2f}s, {parts})"


def _vector(name: str, value: npt.ArrayLike, n: int | None) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        want = f"({n},)" if n is not None else "(N,)"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _wrap(x: FloatArray) -> FloatArray:
    return (x + math.pi) % (2.0 * math.pi) - math.pi


def plan_transition(
    alpha_now: npt.ArrayLike,
    beta_now: npt.ArrayLike,
    beta_target: npt.ArrayLike,
    limits: TransitionLimits | None = None,
    *,
    shortest_roll: bool = False,
) -> Transition:
    """Plan the paper's morphology transition (Sec. III-C): "we return the robot to a home state with aligned
    joint planes and straight joints, then we command the rolling bases to the next configuration".

    Segments: "straighten" (alpha -> 0, planes held), "home" (beta -> 0), "roll" (beta -> ``beta_target``),
    each a minimum-jerk move as long as its slowest joint needs, so no joint exceeds ``limits`` (bend rate
    on alpha, roll rate on each rolling base's relative angle beta_rel). All angles absolute, radians.
    With ``shortest_roll`` each base turns at most half a turn per segment, and the planes end on the
    target modulo 2 pi instead of exactly on it.
    """
    lim = limits if limits is not None else TransitionLimits()
    a0 = _vector("alpha_now", alpha_now, None)
    n = a0.shape[0]
    b0 = _vector("beta_now", beta_now, n)
    bt = _vector("beta_target", beta_target, n)

    rel0 = relative_roll(b0)
    d_home = -rel0
    if shortest_roll:
        d_home = _wrap(d_home)
    rel_home = rel0 + d_home
    d_roll = relative_roll(bt) - rel_home
    if shortest_roll:
        d_roll = _wrap(d_roll)
    home = np.zeros(n) if not shortest_roll else absolute_roll(rel_home)
    final = bt if not shortest_roll else absolute_roll(rel_home + d_roll)

    zeros = np.zeros(n)
    waypoints = np.stack(
        [
            np.stack([a0, b0]),
            np.stack([zeros, b0]),
            np.stack([zeros, home]),
            np.stack([zeros, final]),
        ]
    )
    durations = (
        _segment_duration(
            float(np.max(np.abs(a0), initial=0.0)), lim.max_bend_rate_rad_s, lim.max_bend_accel_rad_s2
        ),
        _segment_duration(
            float(np.max(np.abs(d_home), initial=0.0)), lim.max_roll_rate_rad_s, lim.max_roll_accel_rad_s2
        ),
        _segment_duration(
            float(np.max(np.abs(d_roll), initial=0.0)), lim.max_roll_rate_rad_s, lim.max_roll_accel_rad_s2
        ),
    )
    phases = []
    t = 0.0
    for name, dur in zip(PHASE_NAMES, durations, strict=True):
        phases.append(TransitionPhase(name=name, start_s=t, end_s=t + dur))
        t += dur
    return Transition(waypoints=waypoints, phases=tuple(phases))
