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
