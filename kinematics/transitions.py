"""Morphology transitions (paper Sec. III-C and IV-C): the two kinds, "home" and "compliant".

- ``home`` (the default, for open ground): straighten at the current G, then (once the measurement confirms
  the joints are straight) align the planes ("home") and roll to the target: phases straighten, home, roll.
- ``compliant`` (among obstacles): hold the pose while G rises to the transition G ("comply"), then roll the
  bases to the target while the commanded bends ramp to 0 in the same move ("roll"); the compliance, not the
  command, decides where the joints go meanwhile.

Every segment moves all joints together along one minimum-jerk profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5,
so each segment starts and ends at rest (zero velocity and acceleration) and is as long as its slowest joint
needs under the limits. Plans are in absolute beta. By default every base rolls the short way (each relative
move wrapped into (-pi, pi], the slip rings of paper Sec. II allow continuous rolling): the planes then end on
the target modulo whole turns, ``final = beta_target + 2 pi turns`` with ``Transition.turns`` integers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from kinematics.geometry import RobotGeometry
from kinematics.morphology import relative_roll
from kinematics.motors import (
    CABLE_MOTOR_MODEL,
    DEFAULT_SPEED_MARGIN,
    MOTOR_MAX_SPEED_RAD_S,
    ROLL_MOTOR_MODEL,
)

FloatArray = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]

MIN_JERK_PEAK_VELOCITY = 15.0 / 8.0
"""Peak of ds/dtau for the minimum-jerk profile (at tau = 1/2)."""
MIN_JERK_PEAK_ACCEL = 10.0 / math.sqrt(3.0)
"""Peak of |d2s/dtau2| for the minimum-jerk profile (at tau = 1/2 -+ sqrt(3)/6)."""

PHASE_NAMES = ("straighten", "home", "roll")
"""Segments of a ``home`` transition, in order (paper Sec. III-C). After "roll" control is handed back."""

TRANSITION_MODES = ("home", "compliant")
"""The paper's two kinds of transition (Sec. IV-C): with clearance, and among obstacles."""

MODE_PHASES: dict[str, tuple[str, ...]] = {"home": PHASE_NAMES, "compliant": ("comply", "roll")}
"""Segment names of each transition mode, in order."""

STRAIGHT_TOL_RAD = 2.0 * math.pi / 180.0
"""Default tolerance of :func:`joints_straight`: 2 deg, inside the paper's +-5 deg trial criterion."""

TWO_PI = 2.0 * math.pi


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
    """A planned transition: ``sample(t)`` gives (alpha[N], beta[N]) at any t, clamped to [0, duration].

    ``phases`` are the named segments (``MODE_PHASES[mode]``); :meth:`phase` and :meth:`phase_end` query one
    by name. ``confirm_after`` names the segment at whose end the caller must wait until the measurement
    confirms the joints are straight (``"straighten"`` in ``home`` mode, None in ``compliant`` mode): hold
    the elapsed time at ``phase_end(confirm_after)`` until then, since ``sample`` there is the straight body
    with the planes not yet moved.
    """

    def __init__(
        self,
        *,
        waypoints: FloatArray,
        phases: tuple[TransitionPhase, ...],
        mode: str = "home",
        turns: npt.ArrayLike | None = None,
    ) -> None:
        # waypoints: (S+1, 2, N) = (alpha, beta) at each segment boundary.
        self._waypoints = waypoints
        self._starts = np.array([p.start_s for p in phases])
        self._ends = np.array([p.end_s for p in phases])
        self._durations = self._ends - self._starts
        self.phases: tuple[TransitionPhase, ...] = phases
        """Named segments in order: straighten, home, roll (``home``) or comply, roll (``compliant``)."""
        self.duration: float = float(self._ends[-1]) if phases else 0.0
        """Total length, seconds."""
        self.mode: str = mode
        """"home" or "compliant" (paper Sec. IV-C)."""
        n = waypoints.shape[-1]
        self.turns: npt.NDArray[np.int64] = (
            np.zeros(n, dtype=np.int64) if turns is None else np.asarray(turns, dtype=np.int64)
        )
        """Whole turns per plane: the final absolute planes are exactly ``beta_target + 2 pi turns``."""
        self.confirm_after: str | None = "straighten" if mode == "home" else None
        """The segment after which the joints must be confirmed straight before the planes move, or None."""

    def phase(self, name: str) -> TransitionPhase:
        """The segment called ``name``; a ValueError lists the names this transition has."""
        for p in self.phases:
            if p.name == name:
                return p
        raise ValueError(f"phase must be one of {[p.name for p in self.phases]}, got {name!r}")

    def phase_end(self, name: str) -> float:
        """Time (s from the start) at which segment ``name`` ends: e.g. ``phase_end("straighten")`` is where
        a ``home`` transition waits for the measurement to confirm straight joints."""
        return self.phase(name).end_s

    @property
    def start(self) -> tuple[FloatArray, FloatArray]:
        """(alpha, beta) at t = 0."""
        return self._waypoints[0, 0].copy(), self._waypoints[0, 1].copy()

    @property
    def final(self) -> tuple[FloatArray, FloatArray]:
        """(alpha, beta) at the end: straight joints and the target planes, ``beta_target + 2 pi turns``."""
        return self._waypoints[-1, 0].copy(), self._waypoints[-1, 1].copy()

    def _locate(self, t: npt.ArrayLike) -> tuple[FloatArray, IndexArray, FloatArray]:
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
        return f"Transition(mode={self.mode}, duration={self.duration:.2f}s, {parts})"


def _vector(name: str, value: npt.ArrayLike, n: int | None) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        want = f"({n},)" if n is not None else "(N,)"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _wrap(x: FloatArray) -> FloatArray:
    """Wrap into (-pi, pi]: a move of exactly half a turn goes the positive way."""
    return math.pi - np.mod(math.pi - x, TWO_PI)


def _turn_to(rel_from: FloatArray, rel_to: FloatArray, *, unwind: bool) -> FloatArray:
    """Whole turns m per base such that rel_to + 2 pi m is the end of the move from rel_from: the short way
    (the relative move wrapped into (-pi, pi]) unless ``unwind``, which lands on rel_to itself (m = 0)."""
    if unwind:
        return np.zeros(rel_from.shape)
    return np.round((rel_from + _wrap(rel_to - rel_from) - rel_to) / TWO_PI)


def joints_straight(
    alpha: npt.ArrayLike,
    observable: npt.ArrayLike | None = None,
    *,
    tol_rad: float = STRAIGHT_TOL_RAD,
) -> bool:
    """Whether a measurement confirms straight joints: every joint observable (when ``observable`` is given;
    a joint between two slack cables cannot be confirmed) and |alpha| <= ``tol_rad``. Non-finite readings
    (e.g. NaN for "not observable") never confirm."""
    a = np.asarray(alpha, dtype=np.float64)
    ok = bool(np.all(np.isfinite(a)) and np.all(np.abs(a) <= tol_rad))
    if observable is not None:
        ok = ok and bool(np.all(np.asarray(observable, dtype=bool)))
    return ok


def _phases(names: tuple[str, ...], durations: tuple[float, ...]) -> tuple[TransitionPhase, ...]:
    phases = []
    t = 0.0
    for name, dur in zip(names, durations, strict=True):
        phases.append(TransitionPhase(name=name, start_s=t, end_s=t + dur))
        t += dur
    return tuple(phases)


def _roll_need(b_from: FloatArray, b_to: FloatArray) -> float:
    return float(np.max(np.abs(relative_roll(b_to) - relative_roll(b_from)), initial=0.0))


def plan_transition(
    alpha_now: npt.ArrayLike,
    beta_now: npt.ArrayLike,
    beta_target: npt.ArrayLike,
    limits: TransitionLimits | None = None,
    *,
    mode: str = "home",
    unwind: bool = False,
    comply_s: float = 0.0,
) -> Transition:
    """Plan a morphology transition (paper Sec. III-C, IV-C). All angles absolute, radians.

    ``mode="home"`` (default), the paper's "we return the robot to a home state with aligned joint planes and
    straight joints, then we command the rolling bases to the next configuration": segments "straighten"
    (alpha -> 0, planes held), "home" (every plane to a whole turn: aligned) and "roll" (planes -> target).
    The caller waits at ``phase_end("straighten")`` until the measurement confirms straight joints.

    ``mode="compliant"``, for cluttered ground: "comply" holds the pose for ``comply_s`` seconds while the
    caller raises G to its transition value, then "roll" moves the planes straight to the target (no homing)
    while the commanded bends ramp to 0 in the same minimum-jerk move; at high G the joints yield rather than
    being driven straight.

    Each base rolls the short way, its relative move wrapped into (-pi, pi] (the slip rings allow continuous
    rolling), unless ``unwind`` asks to undo whole turns (cables or wiring that must not stay wound): then
    the planes land exactly on ``beta_target``. Either way the final planes are exactly
    ``beta_target + 2 pi * Transition.turns`` (turns all 0 with ``unwind``) and the sampled absolute beta is
    continuous. Each segment is a minimum-jerk move as long as its slowest joint needs, so no joint exceeds
    ``limits`` (bend rate on alpha, roll rate on each rolling base's relative angle beta_rel).
    """
    if mode not in TRANSITION_MODES:
        raise ValueError(f"mode must be one of {list(TRANSITION_MODES)}, got {mode!r}")
    if not (isinstance(comply_s, int | float) and math.isfinite(comply_s) and comply_s >= 0):
        raise ValueError(f"comply_s must be a finite number >= 0, got {comply_s!r}")
    lim = limits if limits is not None else TransitionLimits()
    a0 = _vector("alpha_now", alpha_now, None)
    n = a0.shape[0]
    b0 = _vector("beta_now", beta_now, n)
    bt = _vector("beta_target", beta_target, n)
    rel0 = relative_roll(b0)
    rel_t = relative_roll(bt)
    zeros = np.zeros(n)
    bend = float(np.max(np.abs(a0), initial=0.0))

    def roll_s(need: float) -> float:
        return _segment_duration(need, lim.max_roll_rate_rad_s, lim.max_roll_accel_rad_s2)

    bend_s = _segment_duration(bend, lim.max_bend_rate_rad_s, lim.max_bend_accel_rad_s2)
    if mode == "home":
        # Home: each base to its nearest whole turn (exactly 2 pi m), or to 0 when unwinding.
        m_home = _turn_to(rel0, zeros, unwind=unwind)
        home = TWO_PI * np.cumsum(m_home)
        turns = np.cumsum(_turn_to(TWO_PI * m_home, rel_t, unwind=unwind))
    else:
        turns = np.cumsum(_turn_to(rel0, rel_t, unwind=unwind))
    final = bt + TWO_PI * turns
    if mode == "home":
        waypoints = np.stack(
            [np.stack([a0, b0]), np.stack([zeros, b0]), np.stack([zeros, home]), np.stack([zeros, final])]
        )
        durations: tuple[float, ...] = (bend_s, roll_s(_roll_need(b0, home)), roll_s(_roll_need(home, final)))
    else:
        waypoints = np.stack([np.stack([a0, b0]), np.stack([a0, b0]), np.stack([zeros, final])])
        durations = (float(comply_s), max(bend_s, roll_s(_roll_need(b0, final))))
    return Transition(
        waypoints=waypoints, phases=_phases(MODE_PHASES[mode], durations), mode=mode, turns=turns
    )
