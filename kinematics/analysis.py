"""Signal fits for checking trials against the paper's criteria (Sec. IV-A): amplitudes within +-5 deg,
spatial and temporal frequencies as commanded, no drift over cycles, module roll speeds as coded.

Pure least squares in numpy. Samples may be unevenly spaced (real ticks jitter); t must increase and be
finite. A sample that could not be observed (a joint whose cables are both slack, a failed read) is NaN:
every fit uses the finite samples only, column by column.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinematics.gaits import get, registered

FloatArray = npt.NDArray[np.float64]

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
_MIN_SAMPLES = 4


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
    """Per-joint amplitude A_i, radians (NaN for a joint with too few finite samples)."""
    phase0: float
    """Phase of the whole wave against the template at t = 0, radians: 2 pi omega x (how far the body lags the
    command, s). The same in every window if nothing drifts."""
    offsets: tuple[float, ...]
    """Per-joint mean bend, radians (0 for a symmetric wave)."""
    rms_residual: tuple[float, ...]
    """Per-joint RMS of what the fitted sinusoid does not explain, radians."""


@dataclass(frozen=True)
class FrequencyEstimate:
    """The dominant frequency of a signal found without knowing it (:func:`estimate_frequency`)."""

    frequency_hz: float
    """Refined frequency, Hz, > 0."""
    fft_hz: float
    """The FFT peak it started from, Hz."""
    windows: int
    """Windows whose phases the refinement fitted (per column, summed)."""
    phase_rms: float
    """RMS of the window phases about the fitted phase line, radians (small: one steady frequency)."""


@dataclass(frozen=True)
class PhaseDrift:
    """Per-cycle phase of a measured wave behind its commanded one (:func:`phase_drift`)."""

    cycle_start: tuple[float, ...]
    """Start time of each whole cycle, s."""
    lag: tuple[float, ...]
    """Phase of the measured wave behind the reference per cycle, radians (2 pi f x the delay), unwrapped
    over the cycles; NaN where a cycle had too few observable samples."""
    mean_lag: float
    """Mean of the finite lags, radians: a steady tracking delay, not a drift."""
    slope: float
    """Least-squares slope of the lag, radians per cycle (NaN with fewer than two fitted cycles)."""
    max_deviation: float
    """Worst |lag - mean_lag| over the cycles, radians."""


@dataclass(frozen=True)
class SpatialFit:
    """The spatial frequency read from the phase lag between neighbouring joints (Eqs. 4, 6, 7)."""

    xi: float
    """Waves on the body, > 0."""
    direction: int
    """+1 for a head-to-tail wave (omega > 0), -1 for tail-to-head."""
    phase0: float
    """Phase of the whole wave against the template at t = 0, radians (see :class:`WaveFit`)."""
    misfit: float
    """Sum of squared wrapped phase residuals about the line, rad^2."""


def _check_series(
    t: npt.ArrayLike, x: npt.ArrayLike, name: str, *, allow_nan: bool = True
) -> tuple[FloatArray, FloatArray]:
    tt = np.asarray(t, dtype=np.float64)
    xx = np.asarray(x, dtype=np.float64)
    if tt.ndim != 1 or tt.shape[0] < _MIN_SAMPLES:
        raise ValueError(f"t must be a 1-D array of at least {_MIN_SAMPLES} samples, got shape {tt.shape}")
    if xx.ndim == 0 or xx.shape[0] != tt.shape[0]:
        raise ValueError(f"{name} must have {tt.shape[0]} samples along its first axis, got shape {xx.shape}")
    if not np.all(np.isfinite(tt)):
        raise ValueError("t must be finite")
    if np.any(np.isinf(xx)) or (not allow_nan and np.any(np.isnan(xx))):
        raise ValueError(f"{name} must be finite" + (" or NaN (not observed)" if allow_nan else ""))
    if np.any(np.diff(tt) <= 0):
        raise ValueError("t must be strictly increasing")
    return tt, xx


def _basis(t: FloatArray, f: float) -> FloatArray:
    w = 2.0 * math.pi * f * t
    return np.stack([np.sin(w), np.cos(w), np.ones_like(t)], axis=1)


def _ls(t: FloatArray, x: FloatArray, f: float) -> tuple[FloatArray, FloatArray]:
    """Least-squares [sin, cos, 1] coefficients per column of x[T] or x[T, K], and residuals; NaN skipped."""
    basis = _basis(t, f)
    finite = np.isfinite(x)
    if np.all(finite):
        fit, *_ = np.linalg.lstsq(basis, x, rcond=None)
        coef = np.asarray(fit, dtype=np.float64)  # already float64; numpy's stubs say floating[Any]
        return coef, x - basis @ coef
    cols = x.reshape(t.shape[0], -1)
    coef = np.full((3, cols.shape[1]), np.nan)
    for k in range(cols.shape[1]):
        m = np.isfinite(cols[:, k])
        if np.count_nonzero(m) >= _MIN_SAMPLES:
            coef[:, k], *_ = np.linalg.lstsq(basis[m], cols[m, k], rcond=None)
    coef = coef.reshape((3, *x.shape[1:]))
    return coef, x - basis @ coef


def _explained(t: FloatArray, x: FloatArray, f: float) -> float:
    return -float(np.sum(_ls(t, x, f)[1] ** 2))


def _estimate_frequency(t: FloatArray, x: FloatArray) -> float:
    """Strongest frequency of finite x (columns summed in power): FFT peak of a uniform resampling, refined
    by a golden-section search of the least-squares fit on the original samples."""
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


def _fft_peak(t: FloatArray, cols: FloatArray) -> float:
    """FFT peak of the columns (power summed) on a uniform grid, 4x zero-padded and parabola-interpolated.
    Grid points in a gap of NaN samples are zero after the mean is removed, so a gap only widens the peak."""
    n = t.shape[0]
    tu = np.linspace(t[0], t[-1], n)
    grid = np.zeros((n, cols.shape[1]))
    for k in range(cols.shape[1]):
        m = np.isfinite(cols[:, k])
        if np.count_nonzero(m) < _MIN_SAMPLES:
            continue
        c = cols[m, k] - cols[m, k].mean()
        seen = np.interp(tu, t, m.astype(np.float64)) > 0.5
        grid[:, k] = np.where(seen, np.interp(tu, t[m], c), 0.0)
    size = 4 * n
    power = (np.abs(np.fft.rfft(grid * np.hanning(n)[:, None], n=size, axis=0)) ** 2).sum(axis=1)
    df = 1.0 / (size * (tu[-1] - tu[0]) / (n - 1))
    k = int(np.argmax(power[1:])) + 1
    if 1 <= k < power.shape[0] - 1:
        p0, p1, p2 = np.log(power[k - 1 : k + 2] + 1e-300)
        denom = p0 - 2.0 * p1 + p2
        shift = 0.5 * (p0 - p2) / denom if denom < 0 else 0.0
        return float((k + np.clip(shift, -0.5, 0.5)) * df)
    return float(k * df)


def _window_phases(
    t: FloatArray, cols: FloatArray, f: float, edges: FloatArray, min_coverage: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Phase, amplitude and mean sample time of each column in each window [edges[w], edges[w+1]) at f.
    NaN where a window holds fewer than ``min_coverage`` of its samples as finite values (or < 4)."""
    nw, nk = edges.shape[0] - 1, cols.shape[1]
    phase, amp, tau = (np.full((nw, nk), np.nan) for _ in range(3))
    for w in range(nw):
        inside = (t >= edges[w]) & (t < edges[w + 1])
        total = np.count_nonzero(inside)
        for k in range(nk):
            m = inside & np.isfinite(cols[:, k])
            used = np.count_nonzero(m)
            if used < _MIN_SAMPLES or used < min_coverage * total:
                continue
            coef, *_ = np.linalg.lstsq(_basis(t[m], f), cols[m, k], rcond=None)
            phase[w, k] = math.atan2(coef[1], coef[0])
            amp[w, k] = math.hypot(coef[0], coef[1])
            tau[w, k] = float(t[m].mean())
    return phase, amp, tau


def estimate_frequency(
    t: npt.ArrayLike, x: npt.ArrayLike, *, window_cycles: float = 1.0, iterations: int = 6
) -> FrequencyEstimate:
    """Dominant frequency of x[T] or x[T, K] (one common frequency for all columns) without knowing it.

    The joint waves of Eqs. 4, 6, 7 are sinusoids in time at the temporal frequency omega. The FFT peak f0
    (uniform resampling, 4x zero padding) is only as fine as 1/duration, so it is refined by a phase-slope
    fit: each column is fitted at f0 over consecutive windows of ``window_cycles`` periods, and if the true
    frequency is f0 + d the window phases grow as 2 pi d t. The least-squares slope of the unwrapped phases
    against time (one intercept per column, weighted by amplitude^2) gives d. Repeated ``iterations`` times.
    NaN samples (not observed) are left out.
    """
    tt, xx = _check_series(t, x, "x")
    cols = xx.reshape(tt.shape[0], -1)
    if not any(np.count_nonzero(np.isfinite(cols[:, k])) >= _MIN_SAMPLES for k in range(cols.shape[1])):
        raise ValueError(f"x needs at least {_MIN_SAMPLES} finite samples in some column")
    if not (math.isfinite(window_cycles) and window_cycles > 0):
        raise ValueError(f"window_cycles must be > 0, got {window_cycles!r}")
    f0 = _fft_peak(tt, cols)
    f, used, rms = f0, 0, math.nan
    span = float(tt[-1] - tt[0])
    for _ in range(max(1, iterations)):
        if span * f < 1.0:
            raise ValueError(f"x holds {span * f:.2f} cycles at {f:.4g} Hz: the phase-slope refinement "
                             "needs at least 1")
        nw = max(2, int(span * f / window_cycles))  # under 2 windows' worth: two shorter windows
        edges = tt[0] + np.arange(nw + 1) * (span / nw)
        edges[-1] = np.nextafter(tt[-1], np.inf)
        phase, amp, tau = _window_phases(tt, cols, f, edges, 0.5)
        for k in range(phase.shape[1]):  # unwrap over the windows each column was seen in
            seen = np.isfinite(phase[:, k])
            phase[seen, k] = np.unwrap(phase[seen, k])
        m = np.isfinite(phase)
        ok = m.sum(axis=0) >= 2
        if not np.any(ok):
            break
        w = np.where(m, np.nan_to_num(amp) ** 2, 0.0)[:, ok]
        tk, pk = np.nan_to_num(tau[:, ok]), np.nan_to_num(phase[:, ok])
        tc = tk - (w * tk).sum(axis=0) / w.sum(axis=0)
        pc = pk - (w * pk).sum(axis=0) / w.sum(axis=0)
        denom = float(np.sum(w * tc * tc))
        if denom <= 0:
            break
        slope = float(np.sum(w * tc * pc)) / denom
        resid = (pc - slope * tc)[m[:, ok]]
        rms = float(np.sqrt(np.mean(resid * resid))) if resid.size else math.nan
        used = int(m[:, ok].sum())
        step = slope / (2.0 * math.pi)
        f = f + step
        if abs(step) < 1e-12 * max(f, 1.0):
            break
    return FrequencyEstimate(frequency_hz=abs(f), fft_hz=f0, windows=used, phase_rms=rms)


def fit_sinusoid(t: npt.ArrayLike, x: npt.ArrayLike, *, frequency_hz: float | None = None) -> SineFit:
    """Fit x(t) ~ offset + A sin(2 pi f t + phase) by least squares, the shape of every joint wave in the
    paper (Eqs. 4, 6, 7). With ``frequency_hz`` None the frequency is estimated too (FFT peak, refined).
    NaN samples (not observed) are left out; at least 4 must be finite."""
    tt, xx = _check_series(t, x, "x")
    if xx.ndim != 1:
        raise ValueError(f"x must be 1-D, got shape {xx.shape}")
    m = np.isfinite(xx)
    if np.count_nonzero(m) < _MIN_SAMPLES:
        raise ValueError(f"x needs at least {_MIN_SAMPLES} finite samples, got {np.count_nonzero(m)}")
    tt, xx = tt[m], xx[m]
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


def _wave_constants(gait: str, n: int, flip_compensation: bool) -> FloatArray:
    """c_i of Eqs. 6, 7 (-pi/2 on even joints of sidewinding and rolling), plus pi on a joint whose
    amplitude ``flip_compensation`` negates: the gait's own ``Gait.wave_offsets``."""
    c = get(gait).wave_offsets(n, flip=flip_compensation) if gait in registered() else None
    if c is None:
        raise ValueError(f"gait must be one of {_travelling()}, got {gait!r}")
    return np.asarray(c, dtype=np.float64)


def _travelling() -> list[str]:
    """The registered gaits whose wave is a travelling serpenoid (``Gait.wave_offsets`` not None)."""
    return [name for name, g in registered().items() if g.wave_offsets(1, flip=False) is not None]


def _check_travelling(gait: str) -> None:
    if gait not in _travelling():
        raise ValueError(f"gait must be one of {_travelling()}, got {gait!r}")


def _phase_line(idx: FloatArray, u: FloatArray, guess: float) -> tuple[float, float, FloatArray]:
    """Slope, intercept and unwrapped values of wrapped phases u at joint indices idx (sorted, >= 2): each
    run of neighbouring joints is unwrapped by its neighbour lags; runs are joined by the whole turn nearest
    the mean neighbour lag (``guess`` without any neighbours) x their gap; then a least-squares line."""
    steps = np.diff(idx)
    lags = _wrap(np.diff(u))
    adjacent = steps == 1
    mean_lag = float(np.angle(np.mean(np.exp(1j * lags[adjacent])))) if np.any(adjacent) else guess
    jumps = np.where(adjacent, lags, mean_lag * steps + _wrap(np.diff(u) - mean_lag * steps))
    unwrapped = np.concatenate([[u[0]], u[0] + np.cumsum(jumps)])
    slope, intercept = np.polyfit(idx, unwrapped, 1)
    return float(slope), float(intercept), unwrapped


def fit_spatial_frequency(
    phases: npt.ArrayLike, gait: str, *, xi_hint: float | None = None, flip_compensation: bool = False
) -> SpatialFit:
    """xi and the wave's direction from per-joint phases (paper Eqs. 4, 6, 7).

    ``phases[N]`` are the phases phi_i of each joint's fit alpha_i ~ A_i sin(2 pi |omega| t + phi_i) at one
    common frequency (NaN for a joint that was not observed; at least two must be finite). A head-to-tail
    wave (omega > 0) has pi - phi_i = 2 pi xi i/N + c_i + phase0, a tail-to-head one phi_i = the same, so
    the phase lag between neighbouring joints is 2 pi xi / N.

    In the sidewinding morphology (xi, omega) and (N/2 - xi, -omega) command the same joint angles (Eqs. 6,
    7); the alias nearer ``xi_hint`` is returned, or without a hint the one with xi <= N/4. With no two
    neighbouring joints finite, the lag over a gap is ambiguous: the turn nearest ``xi_hint`` is taken.
    ``flip_compensation`` adds pi to the joints whose amplitude the gait switch negates.
    """
    _check_travelling(gait)
    phi = np.asarray(phases, dtype=np.float64)
    if phi.ndim != 1:
        raise ValueError(f"phases must be 1-D (one per joint), got shape {phi.shape}")
    n = phi.shape[0]
    idx = np.flatnonzero(np.isfinite(phi)).astype(np.float64)
    if idx.shape[0] < 2:
        raise ValueError(f"phases needs at least 2 finite joints, got {idx.shape[0]}")
    c = _wave_constants(gait, n, flip_compensation)[idx.astype(int)]
    p = phi[idx.astype(int)]
    candidates: list[tuple[float, int, float, float]] = []  # (misfit, direction, xi, phase0)
    for sign in (1, -1):
        u = ((math.pi - p) if sign > 0 else p) - c
        slope, intercept, unwrapped = _phase_line(idx, u, 2.0 * math.pi * (xi_hint or 0.0) / n)
        xi = slope * n / (2.0 * math.pi)
        if xi <= 0:
            continue  # the paper's xi is positive; the sign belongs to omega
        misfit = float(np.sum(_wrap(unwrapped - (slope * idx + intercept)) ** 2))
        candidates.append((misfit, sign, xi, float(_wrap(intercept))))
    if not candidates:
        raise ValueError("no travelling wave found: the joint phases do not progress along the body")
    best = min(cand[0] for cand in candidates)
    ties = [cand for cand in candidates if cand[0] <= best * (1 + 1e-6) + 1e-12]
    if xi_hint is not None:
        chosen = min(ties, key=lambda cand: abs(cand[2] - xi_hint))
    else:
        chosen = min(ties, key=lambda cand: cand[2])
    misfit, sign, xi, phase0 = chosen
    return SpatialFit(xi=xi, direction=sign, phase0=phase0, misfit=misfit)


def fit_gait_wave(
    t: npt.ArrayLike,
    alpha: npt.ArrayLike,
    gait: str,
    *,
    omega_hz: float | None = None,
    xi_hint: float | None = None,
    flip_compensation: bool = False,
) -> WaveFit:
    """Read sampled bend angles alpha[T, N] back as the gait template (paper Eqs. 4, 6, 7).

    Every joint is fitted at one common frequency (estimated from all joints unless ``omega_hz`` is given;
    its sign is ignored and re-derived). The per-joint phases give xi and the wave's direction
    (:func:`fit_spatial_frequency`, which also explains the sidewinding alias that ``xi_hint`` resolves).
    NaN samples (not observed) are left out of their joint's fit; a joint with fewer than 4 finite samples
    gets NaN amplitude and no say in xi.
    """
    _check_travelling(gait)
    tt, aa = _check_series(t, alpha, "alpha")
    if aa.ndim != 2:
        raise ValueError(f"alpha must have shape (T, N), got {aa.shape}")
    if omega_hz is not None:
        f = abs(float(omega_hz))
    elif np.all(np.isfinite(aa)):
        f = _estimate_frequency(tt, aa)
    else:
        f = estimate_frequency(tt, aa).frequency_hz
    coef, res = _ls(tt, aa, f)
    spatial = fit_spatial_frequency(
        np.arctan2(coef[1], coef[0]), gait, xi_hint=xi_hint, flip_compensation=flip_compensation
    )
    rms = [float(np.sqrt(np.mean(r[np.isfinite(r)] ** 2))) if np.any(np.isfinite(r)) else math.nan
           for r in res.T]
    return WaveFit(
        omega_hz=spatial.direction * f,
        xi=spatial.xi,
        amplitudes=tuple(float(a) for a in np.hypot(coef[0], coef[1])),
        phase0=spatial.phase0,
        offsets=tuple(float(o) for o in coef[2]),
        rms_residual=tuple(rms),
    )


def phase_drift(
    t: npt.ArrayLike,
    x: npt.ArrayLike,
    reference: npt.ArrayLike,
    *,
    frequency_hz: float,
    t0: float | None = None,
    min_coverage: float = 0.5,
) -> PhaseDrift:
    """Per-cycle phase of the measured joint waves x[T] or x[T, N] behind the commanded ones (Eqs. 4, 6, 7).

    Cycle k is [t0 + k/f, t0 + (k+1)/f) (whole cycles only; t0 defaults to t[0]). In each, every column of x
    and of ``reference`` (same shape, finite) is fitted at f; the lag is phi_ref - phi_x (2 pi f x the delay),
    averaged over the columns on the unit circle, weighted by the reference amplitude. A steady delay gives
    the same lag every cycle; a frequency error of d Hz a slope of 2 pi d / f per cycle. A column counts in a
    cycle when at least ``min_coverage`` of its samples there are finite.
    """
    tt, xx = _check_series(t, x, "x")
    _, rr = _check_series(tt, reference, "reference", allow_nan=False)
    if rr.shape != xx.shape:
        raise ValueError(f"reference must have the shape of x {xx.shape}, got {rr.shape}")
    f = float(frequency_hz)
    if not (math.isfinite(f) and f > 0):
        raise ValueError(f"frequency_hz must be > 0, got {frequency_hz!r}")
    start = float(tt[0]) if t0 is None else float(t0)
    cycles = math.floor((tt[-1] - start) * f + 1e-9)
    if cycles < 1:
        raise ValueError(f"x holds {(tt[-1] - start) * f:.2f} cycles at {f:g} Hz after t0: needs at least 1")
    edges = start + np.arange(cycles + 1) / f
    cols = xx.reshape(tt.shape[0], -1)
    refs = rr.reshape(tt.shape[0], -1)
    ph_x, _, _ = _window_phases(tt, cols, f, edges, min_coverage)
    ph_r, amp_r, _ = _window_phases(tt, refs, f, edges, 0.0)
    weight = np.where(np.isfinite(ph_x), np.nan_to_num(amp_r), 0.0)
    z = np.sum(weight * np.exp(1j * np.nan_to_num(ph_r - ph_x)), axis=1)
    lag = np.where(np.abs(z) > 0, np.angle(z), np.nan)
    m = np.isfinite(lag)
    lag[m] = np.unwrap(lag[m])
    if np.any(m):
        # The first lag may sit a whole turn off the natural (-pi, pi]; shift the series, not its shape.
        lag[m] -= 2.0 * math.pi * round(float(np.mean(lag[m])) / (2.0 * math.pi))
    k = np.flatnonzero(m).astype(np.float64)
    mean_lag = float(np.mean(lag[m])) if k.size else math.nan
    slope = float(np.polyfit(k, lag[m], 1)[0]) if k.size >= 2 else math.nan
    worst = float(np.max(np.abs(lag[m] - mean_lag))) if k.size else math.nan
    return PhaseDrift(
        cycle_start=tuple(float(e) for e in edges[:-1]),
        lag=tuple(float(v) for v in lag),
        mean_lag=mean_lag,
        slope=slope,
        max_deviation=worst,
    )


def fit_roll_speeds(t: npt.ArrayLike, beta: npt.ArrayLike) -> FloatArray:
    """Mean angular speed of each bending plane, rad/s: a least-squares line through unwrapped beta[T, N].

    For twisting (paper Eq. 9) the absolute planes turn at (i + 1) roll_speed; apply it to
    ``relative_roll(beta)`` to get each base's own speed, which should equal roll_speed for every base.
    NaN samples (not read) are left out; a plane with fewer than 4 finite samples gets NaN.
    """
    tt, bb = _check_series(t, beta, "beta")
    cols = bb.reshape(tt.shape[0], -1)
    out = np.full(cols.shape[1], np.nan)
    for k in range(cols.shape[1]):
        m = np.isfinite(cols[:, k])
        if np.count_nonzero(m) < _MIN_SAMPLES:
            continue
        tc = tt[m] - tt[m].mean()
        b = np.unwrap(cols[m, k])
        out[k] = float(tc @ (b - b.mean())) / float(tc @ tc)
    return out.reshape(np.asarray(beta).shape[1:])
