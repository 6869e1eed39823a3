"""Signal fits for trial checks (paper Sec. IV-A criteria) on synthetic gaits from Eqs. 4, 6, 7, 9."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kinematics import (
    GaitParams,
    fit_gait_wave,
    fit_roll_speeds,
    fit_sinusoid,
    joint_angles,
    relative_roll,
)
from kinematics.analysis import estimate_frequency, fit_spatial_frequency, phase_drift

pytestmark = pytest.mark.unit

D = math.pi / 180
# jittered ticks around 50 Hz for 20 s, like a real gait loop's timestamps
T = np.cumsum(np.random.default_rng(7).uniform(0.015, 0.025, 1000))


def _noise(scale: float, shape: tuple[int, ...], seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, scale, shape)


@settings(max_examples=25, deadline=None)
@given(
    st.floats(0.05, 2.0),  # amplitude
    st.floats(0.2, 3.0),  # frequency, Hz
    st.floats(-math.pi + 0.01, math.pi - 0.01),  # phase
    st.floats(-0.5, 0.5),  # offset
)
def test_fit_sinusoid_recovers_known_parameters(amp: float, freq: float, phase: float, offset: float) -> None:
    x = offset + amp * np.sin(2 * math.pi * freq * T + phase) + _noise(0.01 * amp, T.shape)
    fit = fit_sinusoid(T, x)
    assert fit.frequency_hz == pytest.approx(freq, rel=1e-3)
    assert fit.amplitude == pytest.approx(amp, rel=2e-2)
    assert math.remainder(fit.phase - phase, 2 * math.pi) == pytest.approx(0, abs=5e-2)
    assert fit.offset == pytest.approx(offset, abs=2e-2 * amp + 1e-3)
    assert fit.rms_residual < 0.02 * amp


def test_fit_sinusoid_with_a_known_frequency_matches_least_squares_by_hand() -> None:
    t = np.linspace(0, 2, 9)  # quarter periods of a 1 Hz wave
    x = 0.5 * np.sin(2 * math.pi * t + math.pi / 2)  # = 0.5 cos(2 pi t)
    fit = fit_sinusoid(t, x, frequency_hz=1.0)
    assert fit.amplitude == pytest.approx(0.5)
    assert fit.phase == pytest.approx(math.pi / 2)
    assert fit.offset == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("gait", ["lateral_undulation", "sidewinding", "rolling"])
@pytest.mark.parametrize("omega", [0.4, -0.25])
def test_fit_gait_wave_recovers_the_commanded_gait(gait: str, omega: float) -> None:
    params = GaitParams(A=60 * D, xi=1.2, omega=omega, A_h=60 * D, A_v=30 * D)
    alpha, _ = joint_angles(gait, T, params)
    noisy = alpha + _noise(1 * D, alpha.shape, seed=1)  # 1 deg of encoder and backlash noise
    fit = fit_gait_wave(T, noisy, gait)
    assert fit.omega_hz == pytest.approx(omega, rel=2e-3)
    assert fit.xi == pytest.approx(1.2, abs=1e-2)
    expected = {"sidewinding": [30, 60, 30, 60, 30]}.get(gait, [60] * 5)
    np.testing.assert_allclose(np.degrees(fit.amplitudes), expected, atol=0.5)  # well inside +-5 deg
    assert abs(fit.phase0) < 2 * D
    np.testing.assert_allclose(fit.offsets, 0.0, atol=0.5 * D)


def test_a_phase_lag_shows_as_phase0_and_a_wrong_amplitude_is_caught() -> None:
    params = GaitParams(A=60 * D, xi=1.1, omega=0.5)
    lag = 0.1  # seconds: the body runs 0.1 s behind the command
    alpha, _ = joint_angles("lateral_undulation", T - lag, dataclasses.replace(params, A=52 * D))
    fit = fit_gait_wave(T, alpha, "lateral_undulation", omega_hz=0.5)
    assert fit.phase0 == pytest.approx(2 * math.pi * 0.5 * lag, abs=1e-6)
    assert max(abs(a - 60 * D) for a in fit.amplitudes) > 5 * D  # fails the paper's +-5 deg criterion


def test_sidewinding_morphology_aliases_xi_and_direction() -> None:
    # Eqs. 6, 7: (xi, omega) and (N/2 - xi, -omega) command identical joint angles ...
    a, _ = joint_angles("rolling", T, GaitParams(A=50 * D, xi=1.1, omega=0.3))
    b, _ = joint_angles("rolling", T, GaitParams(A=50 * D, xi=2.5 - 1.1, omega=-0.3))
    np.testing.assert_allclose(a, b, atol=1e-12)
    # ... so the fit needs the commanded xi to pick one; without it, it picks xi <= N/4
    assert fit_gait_wave(T, a, "rolling").xi == pytest.approx(1.1, abs=1e-6)
    hinted = fit_gait_wave(T, a, "rolling", xi_hint=1.5)
    assert hinted.xi == pytest.approx(1.4, abs=1e-6) and hinted.omega_hz == pytest.approx(-0.3, rel=1e-6)
    # lateral undulation has no such alias
    a, _ = joint_angles("lateral_undulation", T, GaitParams(A=50 * D, xi=1.1, omega=0.3))
    b, _ = joint_angles("lateral_undulation", T, GaitParams(A=50 * D, xi=1.4, omega=-0.3))
    assert not np.allclose(a, b)


def test_fit_roll_speeds_reads_twisting() -> None:
    params = GaitParams(roll_speed=22.5 * D)
    _, beta = joint_angles("twisting", T, params, beta0=np.radians([90, 0, -90, 0, 90]))
    beta = beta + _noise(0.5 * D, beta.shape, seed=2)
    np.testing.assert_allclose(fit_roll_speeds(T, beta) / (22.5 * D), [1, 2, 3, 4, 5], rtol=1e-3)
    np.testing.assert_allclose(fit_roll_speeds(T, relative_roll(beta)), np.full(5, 22.5 * D), rtol=1e-3)
    # wrapped encoder readings (-pi, pi] give the same speeds
    wrapped = np.angle(np.exp(1j * beta))
    np.testing.assert_allclose(fit_roll_speeds(T, wrapped), fit_roll_speeds(T, beta), rtol=1e-9)


def test_fits_reject_bad_input_naming_it() -> None:
    with pytest.raises(ValueError, match="t must"):
        fit_sinusoid([0, 1, 2], [0, 1, 0])
    with pytest.raises(ValueError, match="increasing"):
        fit_sinusoid([0, 2, 1, 3], [0, 1, 0, 1])
    with pytest.raises(ValueError, match="alpha"):
        fit_gait_wave(T, np.zeros((10, 5)), "lateral_undulation")
    with pytest.raises(ValueError, match="gait"):
        fit_gait_wave(T, np.zeros((len(T), 5)), "twisting")


def _with_gaps(x: np.ndarray, seed: int = 3) -> np.ndarray:
    """x with NaN where it was not observed: two long blocks and 10 % scattered samples."""
    out = np.array(x, dtype=float)
    rows = out.shape[0]
    out[rows // 5 : rows // 5 + 60] = np.nan
    out[rows // 2 : rows // 2 + 40] = np.nan
    out[np.random.default_rng(seed).random(rows) < 0.1] = np.nan
    return out


@pytest.mark.parametrize("freq", [0.137, 0.5, 1.93])
def test_estimate_frequency_beats_the_fft_resolution_with_noise_jitter_and_gaps(freq: float) -> None:
    t = T[T < 16.0]  # ~800 jittered samples, 2.2 cycles at the lowest frequency
    phases = np.array([0.3, -1.2, 2.5])
    x = 0.5 * np.sin(2 * math.pi * freq * t[:, None] + phases) + _noise(0.02, (t.size, 3), seed=4)
    est = estimate_frequency(t, _with_gaps(x))
    resolution = 1.0 / (t[-1] - t[0])  # FFT bin width
    assert abs(est.frequency_hz - freq) < 0.01 * resolution
    clean = estimate_frequency(t, _with_gaps(x - _noise(0.02, (t.size, 3), seed=4)))
    assert clean.frequency_hz == pytest.approx(freq, rel=1e-7)  # the phase slope, not the FFT bin, decides
    assert est.windows >= 3 and est.phase_rms < 0.1
    # one column alone, 1-D, gives the same answer
    one = estimate_frequency(t, _with_gaps(x[:, 0]))
    assert one.frequency_hz == pytest.approx(freq, abs=0.01 * resolution)


def test_estimate_frequency_needs_a_cycle_and_some_samples() -> None:
    t = np.linspace(0, 0.9, 200)
    with pytest.raises(ValueError, match="cycles"):
        estimate_frequency(t, np.sin(2 * math.pi * 1.0 * t))
    with pytest.raises(ValueError, match="finite samples"):
        estimate_frequency(t, np.full(200, np.nan))
    with pytest.raises(ValueError, match="window_cycles"):
        estimate_frequency(t, np.sin(2 * math.pi * 3.0 * t), window_cycles=0)


def test_phase_drift_sees_a_steady_delay_as_no_drift_and_a_frequency_error_as_a_slope() -> None:
    f, delay = 0.5, 0.08
    params = GaitParams(A=40 * D, xi=1.2, omega=f)
    cmd, _ = joint_angles("lateral_undulation", T, params)
    late, _ = joint_angles("lateral_undulation", T - delay, params)
    d = phase_drift(T, _with_gaps(late + _noise(0.5 * D, late.shape, seed=5)), cmd, frequency_hz=f)
    assert len(d.cycle_start) == int((T[-1] - T[0]) * f) and d.cycle_start[0] == T[0]
    assert d.mean_lag == pytest.approx(2 * math.pi * f * delay, abs=0.3 * D)
    assert abs(d.slope) < 0.1 * D and d.max_deviation < 0.5 * D
    # the body running 1 % fast gains 2 pi x 0.01 rad on the command every cycle
    fast, _ = joint_angles("lateral_undulation", T, dataclasses.replace(params, omega=f * 1.01))
    d = phase_drift(T, fast, cmd, frequency_hz=f)
    assert d.slope == pytest.approx(-2 * math.pi * 0.01, rel=0.02)
    assert d.max_deviation == pytest.approx(2 * math.pi * 0.01 * (len(d.lag) - 1) / 2, rel=0.05)


def test_phase_drift_leaves_out_a_cycle_that_was_not_observed() -> None:
    f = 0.5
    x = np.sin(2 * math.pi * f * T)
    hidden = x.copy()
    since = T - T[0]
    hidden[(since >= 4.0) & (since < 6.0)] = np.nan  # the third cycle
    d = phase_drift(T, hidden, x, frequency_hz=f)
    assert math.isnan(d.lag[2]) and sum(math.isfinite(v) for v in d.lag) == len(d.lag) - 1
    assert abs(d.slope) < 1e-9 and d.max_deviation < 1e-9
    with pytest.raises(ValueError, match="cycles"):
        phase_drift(T[:50], x[:50], x[:50], frequency_hz=f)
    with pytest.raises(ValueError, match="reference must"):
        phase_drift(T, x, np.stack([x, x], axis=1), frequency_hz=f)


@pytest.mark.parametrize("gait", ["lateral_undulation", "sidewinding", "rolling"])
@pytest.mark.parametrize("omega", [0.3, -0.3])
def test_fit_spatial_frequency_from_neighbour_lags_with_a_joint_missing(gait: str, omega: float) -> None:
    params = GaitParams(A=50 * D, xi=1.2, omega=omega)
    alpha, _ = joint_angles(gait, T, params)
    phases = np.array([fit_sinusoid(T, alpha[:, j], frequency_hz=abs(omega)).phase for j in range(5)])
    full = fit_spatial_frequency(phases, gait, xi_hint=1.2)
    assert full.xi == pytest.approx(1.2, abs=1e-6) and full.direction == (1 if omega > 0 else -1)
    for missing in ([2], [0, 3], [1, 2, 4]):
        gappy = phases.copy()
        gappy[missing] = np.nan
        fit = fit_spatial_frequency(gappy, gait, xi_hint=1.2)
        assert fit.xi == pytest.approx(1.2, abs=1e-6) and fit.direction == full.direction
        assert fit.phase0 == pytest.approx(full.phase0, abs=1e-6)
    with pytest.raises(ValueError, match="at least 2"):
        fit_spatial_frequency([np.nan, 0.1, np.nan, np.nan, np.nan], gait)


def test_flip_compensation_is_read_back_as_the_commanded_xi() -> None:
    params = GaitParams(A=50 * D, xi=1.2, omega=0.3, flip_compensation=True)
    alpha, _ = joint_angles("rolling", T, params)
    fit = fit_gait_wave(T, alpha, "rolling", omega_hz=0.3, xi_hint=1.2, flip_compensation=True)
    assert fit.xi == pytest.approx(1.2, abs=1e-6) and fit.omega_hz == pytest.approx(0.3)


def test_fits_use_only_the_finite_samples() -> None:
    x = 0.4 * np.sin(2 * math.pi * 0.7 * T + 0.5) + 0.1
    gappy = _with_gaps(x)
    seen = np.isfinite(gappy)
    a, b = fit_sinusoid(T, gappy, frequency_hz=0.7), fit_sinusoid(T[seen], x[seen], frequency_hz=0.7)
    assert (a.amplitude, a.phase, a.offset) == pytest.approx((b.amplitude, b.phase, b.offset), abs=1e-12)
    assert fit_sinusoid(T, gappy).frequency_hz == pytest.approx(0.7, rel=1e-4)
    alpha, _ = joint_angles("lateral_undulation", T, GaitParams(A=45 * D, xi=1.2, omega=0.4))
    alpha = _with_gaps(alpha)
    alpha[:, 3] = np.nan  # a joint never observed
    fit = fit_gait_wave(T, alpha, "lateral_undulation")
    assert fit.omega_hz == pytest.approx(0.4, rel=1e-4) and fit.xi == pytest.approx(1.2, abs=1e-4)
    assert math.isnan(fit.amplitudes[3])
    np.testing.assert_allclose(np.degrees(fit.amplitudes)[[0, 1, 2, 4]], 45, atol=0.01)
    _, beta = joint_angles("twisting", T, GaitParams(roll_speed=10 * D))
    np.testing.assert_allclose(fit_roll_speeds(T, _with_gaps(beta)) / (10 * D), [1, 2, 3, 4, 5], rtol=1e-9)
    with pytest.raises(ValueError, match="finite samples"):
        fit_sinusoid(T, np.full(T.shape, np.nan))
    with pytest.raises(ValueError, match="must be finite"):
        fit_sinusoid(T, np.where(T > 5, np.inf, 0.0))
