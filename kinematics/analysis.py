"""Signal fits for checking trials against the paper's criteria (Sec. IV-A): amplitudes within +-5 deg,
spatial and temporal frequencies as commanded, no drift over cycles, module roll speeds as coded.

Pure least squares in numpy. Samples may be unevenly spaced (real ticks jitter); t must increase.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinematics.gaits import GAITS, _constants

FloatArray = npt.NDArray[np.float64]

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class SineFit:
    """x(t) ~ offset + amplitude sin(2 pi frequency_hz t + phase)."""

    amplitude: float
    """Amplitude (same unit as x), >= 0."""
    frequency_hz: float
    """Frequency, Hz, >= 0."""
    phase: float
    """Phase at t = 0, radians in (-pi, pi]."""
    offset: float
    """Mean level (same unit as x)."""
    rms_residual: float
    """Root-mean-square of what the sinusoid does not explain."""


@dataclass(frozen=True)
class WaveFit:
    """A sampled gait read back as the paper's template (Eqs. 4, 6, 7):
    alpha_i ~ A_i sin(2 pi xi i/N - 2 pi omega t + c_i + phase0), c_i = -pi/2 on even joints in sidewinding
    and rolling, else 0."""

    omega_hz: float
    """Temporal frequency, Hz, signed like the command: > 0 is a head-to-tail wave."""
    xi: float
    """Spatial frequency (waves on the body), > 0, unambiguous up to N/2."""
    amplitudes: tuple[float, ...]
    """Per-joint amplitude A_i, radians."""
    phase0: float
    """Phase of the whole wave against the template at t = 0, radians: 2 pi omega x (how far the body lags the
    command, s). The same in every window if nothing drifts."""
    offsets: tuple[float, ...]
    """Per-joint mean bend, radians (0 for a symmetric wave)."""
    rms_residual: tuple[float, ...]
    """Per-joint RMS of what the fitted sinusoid does not explain, radians."""


def _check_series(t: npt.ArrayLike, x: npt.ArrayLike, name: str) -> tuple[FloatArray, FloatArray]:
    tt = np.asarray(t, dtype=np.float64)
    xx = np.asarray(x, dtype=np.float64)
    if tt.ndim != 1 or tt.shape[0] < 4:
        raise ValueError(f"t must be a 1-D array of at least 4 samples, got shape {tt.shape}")
    if xx.shape[0] != tt.shape[0]:
        raise ValueError(f"{name} must have {tt.shape[0]} samples along its first axis, got shape {xx.shape}")
    if not (np.all(np.isfinite(tt)) and np.all(np.isfinite(xx))):
        raise ValueError(f"t and {name} must be finite")
    if np.any(np.diff(tt) <= 0):
        raise ValueError("t must be strictly increasing")
    return tt, xx


def _ls(t: FloatArray, x: FloatArray, f: float) -> tuple[FloatArray, FloatArray]:
    """Least-squares [sin, cos, 1] coefficients for each column of x (shape (T,) or (T, K)), and residuals."""
    w = 2.0 * math.pi * f * t
    basis = np.stack([np.sin(w), np.cos(w), np.ones_like(t)], axis=1)
    coef, *_ = np.linalg.lstsq(basis, x, rcond=None)
    return coef, x - basis @ coef


def _explained(t: FloatArray, x: FloatArray, f: float) -> float:
    _, res = _ls(t, x, f)
    return -float(np.sum(res * res))


def _estimate_frequency(t: FloatArray, x: FloatArray) -> float:
    """Strongest frequency of x (columns summed in power): FFT peak of a uniform resampling, refined by a
    golden-section search of the least-squares fit on the original samples."""
    n = t.shape[0]
    tu = np.linspace(t[0], t[-1], n)
    cols = x.reshape(n, -1)
    xu = np.stack([np.interp(tu, t, c) for c in cols.T], axis=1)
    xu = xu - xu.mean(axis=0)
    window = np.hanning(n)[:, None]
    power = (np.abs(np.fft.rfft(xu * window, axis=0)) ** 2).sum(axis=1)
    freqs = np.fft.rfftfreq(n, d=(tu[-1] - tu[0]) / (n - 1))
    if power.shape[0] < 3:
        raise ValueError("too few samples to estimate a frequency")
    k = int(np.argmax(power[1:])) + 1
    lo, hi = freqs[max(k - 1, 0)], freqs[min(k + 1, len(freqs) - 1)]
    lo = max(lo, 0.25 * freqs[1])
    a, b = lo, hi
    c, d = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
    fc, fd = _explained(t, cols, c), _explained(t, cols, d)
    for _ in range(60):
        if fc > fd:
            b, d, fd = d, c, fc
            c = b - _GOLDEN * (b - a)
            fc = _explained(t, cols, c)
        else:
            a, c, fc = c, d, fd
            d = a + _GOLDEN * (b - a)
            fd = _explained(t, cols, d)
        if b - a < 1e-10 * max(hi, 1.0):
            break
    return 0.5 * (a + b)


def _wrap(x: FloatArray | float) -> FloatArray:
    return np.asarray((np.asarray(x) + math.pi) % (2.0 * math.pi) - math.pi)


def fit_sinusoid(t: npt.ArrayLike, x: npt.ArrayLike, *, frequency_hz: float | None = None) -> SineFit:
    """Fit x(t) ~ offset + A sin(2 pi f t + phase) by least squares, the shape of every joint wave in the
    paper (Eqs. 4, 6, 7). With ``frequency_hz`` None the frequency is estimated too (FFT peak, refined)."""
    tt, xx = _check_series(t, x, "x")
    if xx.ndim != 1:
        raise ValueError(f"x must be 1-D, got shape {xx.shape}")
    f = _estimate_frequency(tt, xx) if frequency_hz is None else abs(float(frequency_hz))
    coef, res = _ls(tt, xx, f)
    s, c, off = (float(v) for v in coef)
    return SineFit(
        amplitude=math.hypot(s, c),
        frequency_hz=f,
        phase=float(_wrap(math.atan2(c, s))),
        offset=off,
        rms_residual=float(np.sqrt(np.mean(res * res))),
    )


def fit_gait_wave(
    t: npt.ArrayLike,
    alpha: npt.ArrayLike,
    gait: str,
    *,
    omega_hz: float | None = None,
    xi_hint: float | None = None,
) -> WaveFit:
    """Read sampled bend angles alpha[T, N] back as the gait template (paper Eqs. 4, 6, 7).

    Every joint is fitted at one common frequency (estimated from all joints unless ``omega_hz`` is given;
    its sign is ignored and re-derived). The per-joint phases give xi and the wave's direction: with phi_i
    the fitted phase, a head-to-tail wave (omega > 0) has pi - phi_i = 2 pi xi i/N + c_i + phase0.

    In the sidewinding morphology the -pi/2 of even joints makes (xi, omega) and (N/2 - xi, -omega) command
    the very same joint angles (Eqs. 6, 7), so the joints alone cannot tell them apart. The fit then returns
    the alias nearer ``xi_hint`` (the commanded xi), or without a hint the one with xi <= N/4 (the paper's
    1.2 and "below one" on five joints).
    """
    if gait not in GAITS or gait == "twisting":
        raise ValueError(f"gait must be one of {[g for g in GAITS if g != 'twisting']}, got {gait!r}")
    tt, aa = _check_series(t, alpha, "alpha")
    if aa.ndim != 2:
        raise ValueError(f"alpha must have shape (T, N), got {aa.shape}")
    n = aa.shape[1]
    f = _estimate_frequency(tt, aa) if omega_hz is None else abs(float(omega_hz))
    coef, res = _ls(tt, aa, f)
    amps = np.hypot(coef[0], coef[1])
    phi = np.arctan2(coef[1], coef[0])
    _, c, _ = _constants(gait, n)
    idx = np.arange(n, dtype=np.float64)
    candidates: list[tuple[float, float, float, float]] = []  # (misfit, sign, xi, phase0)
    for sign in (1.0, -1.0):
        theta = (math.pi - phi) if sign > 0 else phi
        u = theta - c
        unwrapped = np.concatenate([[u[0]], u[0] + np.cumsum(_wrap(np.diff(u)))])
        slope, intercept = np.polyfit(idx, unwrapped, 1)
        xi = float(slope * n / (2.0 * math.pi))
        if xi <= 0:
            continue  # the paper's xi is positive; the sign belongs to omega
        misfit = float(np.sum(_wrap(unwrapped - (slope * idx + intercept)) ** 2))
        candidates.append((misfit, sign, xi, float(_wrap(intercept))))
    if not candidates:
        raise ValueError("no travelling wave found: the joint phases do not progress along the body")
    best_misfit = min(cand[0] for cand in candidates)
    ties = [cand for cand in candidates if cand[0] <= best_misfit * (1 + 1e-6) + 1e-12]
    if xi_hint is not None:
        chosen = min(ties, key=lambda cand: abs(cand[2] - xi_hint))
    else:
        chosen = min(ties, key=lambda cand: cand[2])
    _, sign, xi, phase0 = chosen
    return WaveFit(
        omega_hz=sign * f,
        xi=xi,
        amplitudes=tuple(float(a) for a in amps),
        phase0=phase0,
        offsets=tuple(float(o) for o in coef[2]),
        rms_residual=tuple(float(r) for r in np.sqrt(np.mean(res * res, axis=0))),
    )


def fit_roll_speeds(t: npt.ArrayLike, beta: npt.ArrayLike) -> FloatArray:
    """Mean angular speed of each bending plane, rad/s: a least-squares line through unwrapped beta[T, N].

    For twisting (paper Eq. 9) the absolute planes turn at (i + 1) roll_speed; apply it to
    ``relative_roll(beta)`` to get each base's own speed, which should equal roll_speed for every base.
    """
    tt, bb = _check_series(t, beta, "beta")
    bb = np.unwrap(bb.reshape(tt.shape[0], -1), axis=0)
    tc = tt - tt.mean()
    slopes = (tc @ (bb - bb.mean(axis=0))) / float(tc @ tc)
    return slopes.reshape(np.asarray(beta).shape[1:])
