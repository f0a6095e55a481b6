"""Fit of eq. 5 (squared second order) to a frequency response."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nullspace_balance.errors import DesignError
from nullspace_balance.identify.fit import fit_second_order_squared, second_order_squared_response

W_R = 2.0 * math.pi * 4.0
FREQS = np.geomspace(0.3, 10.0, 25)


def _data(
    w_r: float, xi: float, *, noise: float = 0.0, delay_s: float = 0.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    h = second_order_squared_response(FREQS, w_r, xi, delay_s)
    rng = np.random.default_rng(seed)
    gain = np.abs(h) * (1.0 + noise * rng.standard_normal(FREQS.size))
    phase = np.unwrap(np.angle(h)) + noise * rng.standard_normal(FREQS.size)
    return gain, phase


@pytest.mark.parametrize("xi", [0.7, 0.4])
def test_exact_data_recovered(xi: float) -> None:
    gain, phase = _data(W_R, xi)
    r = fit_second_order_squared(FREQS, gain, phase)
    assert r.omega_r_rad_s == pytest.approx(W_R, rel=1e-6)
    assert r.xi_r == pytest.approx(xi, rel=1e-6)
    assert r.rms_residual < 1e-8
    assert r.frequency_r_hz == pytest.approx(4.0, rel=1e-6)
    assert r.delay_s == 0.0


@pytest.mark.parametrize("xi", [0.7, 0.4])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_noisy_data_within_2_percent(xi: float, seed: int) -> None:
    gain, phase = _data(W_R, xi, noise=0.01, seed=seed)  # 1 % gain, 0.6 deg phase noise
    r = fit_second_order_squared(FREQS, gain, phase)
    assert r.omega_r_rad_s == pytest.approx(W_R, rel=0.02)
    assert r.xi_r == pytest.approx(xi, rel=0.02)
    assert 0.0 < r.rms_residual < 0.05


def test_wrapped_phase_and_unsorted_input() -> None:
    gain, phase = _data(W_R, 0.5)
    wrapped = np.angle(np.exp(1j * phase))
    order = np.random.default_rng(4).permutation(FREQS.size)
    r = fit_second_order_squared(FREQS[order], gain[order], wrapped[order])
    assert r.omega_r_rad_s == pytest.approx(W_R, rel=1e-6)
    assert r.xi_r == pytest.approx(0.5, rel=1e-6)


def test_data_below_resonance_only() -> None:
    f = np.linspace(0.2, 3.0, 15)  # never reaches the -180 deg crossing at 4 Hz
    h = second_order_squared_response(f, W_R, 0.7)
    r = fit_second_order_squared(f, np.abs(h), np.unwrap(np.angle(h)))
    assert r.omega_r_rad_s == pytest.approx(W_R, rel=1e-4)
    assert r.xi_r == pytest.approx(0.7, rel=1e-4)


def test_optional_delay() -> None:
    gain, phase = _data(W_R, 0.7, delay_s=0.012)
    r = fit_second_order_squared(FREQS, gain, phase, fit_delay=True)
    assert r.delay_s == pytest.approx(0.012, rel=1e-4)
    assert r.omega_r_rad_s == pytest.approx(W_R, rel=1e-4)
    assert r.xi_r == pytest.approx(0.7, rel=1e-4)
    # without the delay term the model cannot explain the data as well
    assert fit_second_order_squared(FREQS, gain, phase).rms_residual > 10 * r.rms_residual


@pytest.mark.parametrize(
    ("f", "g", "p", "match"),
    [
        (FREQS, np.ones(3), np.zeros(3), "equal length"),
        (FREQS[:2], np.ones(2), np.zeros(2), "at least"),
        (-FREQS, np.ones(25), np.zeros(25), "positive"),
        (FREQS, -np.ones(25), np.zeros(25), "gain_ratio"),
        (FREQS, np.ones(25), np.full(25, math.nan), "phase_rad"),
    ],
)
def test_bad_data_refused(f: np.ndarray, g: np.ndarray, p: np.ndarray, match: str) -> None:
    with pytest.raises(DesignError, match=match):
        fit_second_order_squared(f, g, p)
