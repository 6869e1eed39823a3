"""Locomotion metrics of a trial from ground truth (the physics twin's world state): how far and which way
the body went, per wave cycle and per body length, how much it turned, and what it cost.

These are the metrics the paper names for its next comparison: body lengths per cycle, heading change and
the cost of transport; and :func:`estimate_error`, an estimate (the encoder-only bend) against its truth.
Pure numpy over arrays of samples; t must increase and every sample be finite (the
caller drops the ticks without ground truth). World frame as the twin's: z up, the ground plane is (x, y),
the head starts at the origin and head-first motion is toward +x. Radians, metres, seconds, watts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

GRAVITY_M_S2 = 9.80665
"""Standard gravity, m/s^2."""
MODULE_MASS_KG = 0.25
"""Mass of one module, kg: the paper's 0.25 kg per module (no module mass is recorded anywhere else in this
project; a recorded value takes precedence where the caller has one)."""
MIN_SPEED_M_S = 1e-3
"""Below this mean speed the body is taken as not moving: the cost of transport is infinite (its sway
alone moves the centre of mass by about this much)."""
MIN_DISTANCE_M = 1e-3
"""Below this displacement its direction is not defined (the angle to the body axis is NaN)."""


@dataclass(frozen=True)
class Displacement:
    """Net centre-of-mass displacement over a stretch, in the ground plane, against the body's mean axis."""

    distance_m: float
    """|end - start| of the CoM in (x, y), metres."""
    dx_m: float
    """x component, metres."""
    dy_m: float
    """y component, metres."""
    direction: float
    """Direction of the displacement, from +x toward +y, rad in (-pi, pi] (NaN when too short)."""
    mean_heading: float
    """Mean of the body's heading over the stretch (unwrapped, then wrapped to (-pi, pi]), rad."""
    axis_angle: float
    """Angle between the displacement and the mean axis, rad in [0, pi]: 0 along the axis head-first,
    pi/2 sideways, pi tail-first (NaN when the displacement is shorter than the minimum)."""
    along_m: float
    """Component along the mean axis, metres (> 0 head-first)."""
    across_m: float
    """Component across it, metres (> 0 toward the axis' left, +90 deg from it)."""


@dataclass(frozen=True)
class CostOfTransport:
    """Dimensionless cost of transport P / (m g v) (:func:`cost_of_transport`)."""

    value: float
    """mean power / (mass x g x mean speed); inf when the body did not move (``reason`` says why)."""
    mean_power_w: float
    """Mean power, W."""
    mass_kg: float
    """Moving mass, kg."""
    speed_m_s: float
    """Mean speed, m/s."""
    g_m_s2: float
    """Gravity used, m/s^2."""
    reason: str | None
    """Why the value is not finite, else None."""


@dataclass(frozen=True)
class LatticeTraversal:
    """Progress through a lattice of posts along +x (:func:`lattice_traversal`)."""

    end_m: float
    """x of the lattice's far edge, metres."""
    max_head_x_m: float
    """Largest x the head reached, metres."""
    head_through: bool
    """Whether the head got past ``end_m``."""
    t_head_through_s: float
    """First time the head was past ``end_m``, s (NaN if never)."""
    body_through: bool | None
    """Whether every module centre got past ``end_m`` at once (None without module positions)."""
    t_body_through_s: float
    """First time the whole body was past ``end_m``, s (NaN if never or unknown)."""


@dataclass(frozen=True)
class Locomotion:
    """All metrics of one stretch of samples (:func:`locomotion_metrics`)."""

    duration_s: float
    """Last time minus first time, s."""
    displacement: Displacement
    """Net CoM displacement and its direction against the body axis."""
    path_length_m: float
    """Length of the CoM's path in the ground plane, metres (sway included)."""
    mean_speed_m_s: float
    """Net displacement / duration, m/s (sway does not count as progress)."""
    heading_change: float
    """Unwrapped heading at the end minus at the start, rad (> 0 turning toward +y from +x, left)."""
    body_length_m: float
    """Body length used, metres."""
    cycles: float | None
    """Wave cycles over the stretch (None: no wave, e.g. twisting)."""
    body_lengths_per_cycle: float
    """distance / (body length x cycles); NaN without cycles."""
    mean_power_w: float
    """Time-weighted mean motor power, W."""
    cost_of_transport: CostOfTransport
    """mean power / (mass x g x mean speed)."""
    lattice: LatticeTraversal | None
    """Progress through the lattice, or None when there is none."""


def _times(t: npt.ArrayLike) -> FloatArray:
    tt = np.asarray(t, dtype=np.float64)
    if tt.ndim != 1 or tt.shape[0] < 2:
        raise ValueError(f"t must be a 1-D array of at least 2 samples, got shape {tt.shape}")
    if not np.all(np.isfinite(tt)) or np.any(np.diff(tt) <= 0):
        raise ValueError("t must be finite and strictly increasing")
    return tt


def _samples(x: npt.ArrayLike, n: int, name: str, *, columns: int | None = None) -> FloatArray:
    xx = np.asarray(x, dtype=np.float64)
    if xx.shape[0:1] != (n,) or (columns is None and xx.ndim != 1) or (
            columns is not None and (xx.ndim != 2 or xx.shape[1] < columns)):
        want = f"({n},)" if columns is None else f"({n}, >={columns})"
        raise ValueError(f"{name} must have shape {want}, got {xx.shape}")
    if not np.all(np.isfinite(xx)):
        raise ValueError(f"{name} must be finite")
    return xx if columns is None else xx[:, :columns]


def _ground(xy: npt.ArrayLike, name: str = "xy") -> FloatArray:
    """(T, 2) ground-plane positions of (T, >=2) samples (z ignored)."""
    a = np.asarray(xy, dtype=np.float64)
    return _samples(a, a.shape[0] if a.ndim else 0, name, columns=2)


def _wrap(x: float) -> float:
    """An angle wrapped to (-pi, pi]."""
    w = math.remainder(x, 2 * math.pi)
    return math.pi if w == -math.pi else w


def mean_heading(heading: npt.ArrayLike) -> float:
    """The heading's mean over the samples, rad in (-pi, pi]: unwrapped first, so a heading swinging about
    +-pi averages to pi, not 0."""
    h = np.asarray(heading, dtype=np.float64)
    h = _samples(h, h.shape[0] if h.ndim else 0, "heading")
    if h.shape[0] == 0:
        raise ValueError("heading must have at least 1 sample")
    return _wrap(float(np.mean(np.unwrap(h))))


def heading_change(heading: npt.ArrayLike) -> float:
    """Unwrapped heading change, last minus first sample, rad (whole turns count). Assumes the body turns
    less than half a turn between samples (a physics tick is milliseconds)."""
    h = np.asarray(heading, dtype=np.float64)
    h = _samples(h, h.shape[0] if h.ndim else 0, "heading")
    if h.shape[0] == 0:
        raise ValueError("heading must have at least 1 sample")
    u = np.unwrap(h)
    return float(u[-1] - u[0])


def com_displacement(com: npt.ArrayLike, heading: npt.ArrayLike, *,
                     min_distance_m: float = MIN_DISTANCE_M) -> Displacement:
    """Net displacement of the CoM from the first to the last sample in the ground plane (``com`` (T, 2) or
    (T, 3), z ignored) and its angle to the mean of ``heading`` (T,) (the body's axis, tail to head)."""
    xy = _ground(com, "com")
    if xy.shape[0] < 1:
        raise ValueError("com must have at least 1 sample")
    h = _samples(heading, xy.shape[0], "heading")
    dx, dy = (float(v) for v in xy[-1] - xy[0])
    dist = math.hypot(dx, dy)
    axis = mean_heading(h)
    # components in the axis frame (x along the mean axis, y to its left): exact, defined at any length
    ca, sa = math.cos(axis), math.sin(axis)
    along, across = dx * ca + dy * sa, -dx * sa + dy * ca
    if dist < min_distance_m:
        direction = angle = math.nan
    else:
        direction = math.atan2(dy, dx)
        angle = abs(math.atan2(across, along))
    return Displacement(distance_m=dist, dx_m=dx, dy_m=dy, direction=direction, mean_heading=axis,
                        axis_angle=angle, along_m=along, across_m=across)


def path_length(xy: npt.ArrayLike) -> float:
    """Length of the polyline through the samples in the ground plane ((T, 2) or (T, 3), z ignored), m."""
    p = _ground(xy)
    return float(np.sum(np.hypot(*np.diff(p, axis=0).T))) if p.shape[0] > 1 else 0.0


def mean_speed(t: npt.ArrayLike, xy: npt.ArrayLike) -> float:
    """Net displacement (first to last sample, ground plane) over the duration, m/s."""
    tt = _times(t)
    p = _samples(xy, tt.shape[0], "xy", columns=2)
    return float(math.hypot(*(p[-1] - p[0])) / (tt[-1] - tt[0]))


def time_mean(t: npt.ArrayLike, x: npt.ArrayLike) -> float:
    """Time-weighted mean of x(t), trapezoidal (ticks may jitter, so a plain mean would weight them)."""
    tt = _times(t)
    xx = _samples(x, tt.shape[0], "x")
    return float(np.sum(0.5 * (xx[1:] + xx[:-1]) * np.diff(tt)) / (tt[-1] - tt[0]))


def body_lengths_per_cycle(distance_m: float, *, body_length_m: float, cycles: float) -> float:
    """distance / (body length x cycles); NaN when there are no cycles (cycles <= 0 or not finite)."""
    if not (math.isfinite(body_length_m) and body_length_m > 0):
        raise ValueError(f"body_length_m must be a finite number > 0, got {body_length_m!r}")
    if not (math.isfinite(cycles) and cycles > 0):
        return math.nan
    return distance_m / (body_length_m * cycles)


def cost_of_transport(mean_power_w: float, *, mass_kg: float, speed_m_s: float, g_m_s2: float = GRAVITY_M_S2,
                      min_speed_m_s: float = MIN_SPEED_M_S) -> CostOfTransport:
    """The dimensionless cost of transport, mean power / (m g v): the energy spent per unit weight and unit
    distance. Infinite, with the reason, when the mean speed is below ``min_speed_m_s``."""
    if not (math.isfinite(mass_kg) and mass_kg > 0):
        raise ValueError(f"mass_kg must be a finite number > 0, got {mass_kg!r}")
    if not (math.isfinite(g_m_s2) and g_m_s2 > 0):
        raise ValueError(f"g_m_s2 must be a finite number > 0, got {g_m_s2!r}")
    reason = None
    if not (math.isfinite(speed_m_s) and speed_m_s >= min_speed_m_s):
        value = math.inf
        reason = (f"the body did not move: mean speed {speed_m_s:.2g} m/s is below {min_speed_m_s:g} m/s, "
                  "so the cost of transport is unbounded")
    else:
        value = mean_power_w / (mass_kg * g_m_s2 * speed_m_s)
    return CostOfTransport(value=value, mean_power_w=mean_power_w, mass_kg=mass_kg, speed_m_s=speed_m_s,
                           g_m_s2=g_m_s2, reason=reason)


def lattice_traversal(t: npt.ArrayLike, head_x: npt.ArrayLike, *, lattice_end_m: float,
                      modules_x: npt.ArrayLike | None = None) -> LatticeTraversal:
    """Whether and when the head (x of its origin, (T,)) and the whole body (every module centre,
    ``modules_x`` (T, N+1)) got past the lattice's far edge ``lattice_end_m``, and the largest x the head
    reached."""
    tt = np.asarray(t, dtype=np.float64)
    if tt.ndim != 1 or tt.shape[0] < 1 or not np.all(np.isfinite(tt)):
        raise ValueError(f"t must be a finite 1-D array of at least 1 sample, got shape {tt.shape}")
    hx = _samples(head_x, tt.shape[0], "head_x")

    def first(mask: np.ndarray) -> float:
        return float(tt[int(np.argmax(mask))]) if mask.any() else math.nan

    past = hx > lattice_end_m
    body_through, t_body = None, math.nan
    if modules_x is not None:
        mx = np.asarray(modules_x, dtype=np.float64)
        mx = _samples(mx, tt.shape[0], "modules_x", columns=1 if mx.ndim != 2 else max(mx.shape[1], 1))
        whole = np.all(mx > lattice_end_m, axis=1)
        body_through, t_body = bool(whole.any()), first(whole)
    return LatticeTraversal(end_m=float(lattice_end_m), max_head_x_m=float(np.max(hx)),
                            head_through=bool(past.any()), t_head_through_s=first(past),
                            body_through=body_through, t_body_through_s=t_body)


def locomotion_metrics(
    t: npt.ArrayLike,
    com: npt.ArrayLike,
    heading: npt.ArrayLike,
    motor_power_w: npt.ArrayLike,
    *,
    body_length_m: float,
    mass_kg: float,
    cycles: float | None = None,
    head_x: npt.ArrayLike | None = None,
    modules_x: npt.ArrayLike | None = None,
    lattice_end_m: float | None = None,
    min_speed_m_s: float = MIN_SPEED_M_S,
    min_distance_m: float = MIN_DISTANCE_M,
) -> Locomotion:
    """Every metric of one stretch of samples: ``com`` (T, 2|3), ``heading`` (T,), ``motor_power_w`` (T,);
    ``cycles`` of the wave (None without one); the lattice traversal when ``lattice_end_m`` and ``head_x``
    are given."""
    tt = _times(t)
    xy = _samples(com, tt.shape[0], "com", columns=2)
    h = _samples(heading, tt.shape[0], "heading")
    disp = com_displacement(xy, h, min_distance_m=min_distance_m)
    speed = mean_speed(tt, xy)
    power = time_mean(tt, motor_power_w)
    bl = body_lengths_per_cycle(disp.distance_m, body_length_m=body_length_m,
                                cycles=math.nan if cycles is None else cycles)
    lattice = None
    if lattice_end_m is not None and head_x is not None:
        lattice = lattice_traversal(tt, head_x, lattice_end_m=lattice_end_m, modules_x=modules_x)
    return Locomotion(
        duration_s=float(tt[-1] - tt[0]), displacement=disp, path_length_m=path_length(xy),
        mean_speed_m_s=speed, heading_change=heading_change(h), body_length_m=body_length_m, cycles=cycles,
        body_lengths_per_cycle=bl, mean_power_w=power,
        cost_of_transport=cost_of_transport(power, mass_kg=mass_kg, speed_m_s=speed,
                                            min_speed_m_s=min_speed_m_s),
        lattice=lattice,
    )


@dataclass(frozen=True)
class EstimateError:
    """How far a measured bend was from the true one (:func:`estimate_error`), one joint or all pooled."""

    samples: int
    """Samples with both a measurement and the truth."""
    rms: float
    """RMS of measured - true, rad (NaN without samples)."""
    max_abs: float
    """Largest |measured - true|, rad (NaN without samples)."""
    interval_samples: int
    """Samples with both an interval [lo, hi] and the truth."""
    interval_share: float
    """Share of those where lo - tolerance <= true <= hi + tolerance (NaN without samples)."""


def estimate_error(measured: npt.ArrayLike, true: npt.ArrayLike, lo: npt.ArrayLike, hi: npt.ArrayLike, *,
                   tolerance: float) -> EstimateError:
    """The error of an estimate of one quantity against its truth: RMS and max over the samples where both
    are finite (NaN: not measured), and the share of samples whose truth lies inside the interval [lo, hi]
    the estimate allows, widened by ``tolerance`` each side (NaN bounds: no interval)."""
    m, tr, a, b = (np.asarray(v, dtype=np.float64).ravel() for v in (measured, true, lo, hi))
    if not (m.shape == tr.shape == a.shape == b.shape):
        raise ValueError(f"measured, true, lo and hi must have one shape, got {m.shape}, {tr.shape}, "
                         f"{a.shape}, {b.shape}")
    if not (math.isfinite(tolerance) and tolerance >= 0):
        raise ValueError(f"tolerance must be a finite number >= 0, got {tolerance!r}")
    ok = np.isfinite(m) & np.isfinite(tr)
    err = m[ok] - tr[ok]
    boxed = np.isfinite(a) & np.isfinite(b) & np.isfinite(tr)
    inside = (tr[boxed] >= a[boxed] - tolerance) & (tr[boxed] <= b[boxed] + tolerance)
    return EstimateError(
        samples=int(err.size), rms=float(np.sqrt(np.mean(err**2))) if err.size else math.nan,
        max_abs=float(np.max(np.abs(err))) if err.size else math.nan, interval_samples=int(inside.size),
        interval_share=float(np.mean(inside)) if inside.size else math.nan,
    )
