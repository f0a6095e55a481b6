"""Compensation of the Cartesian robot dynamics (eq. 5-7, fig. 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from nullspace_balance.errors import DesignError
from nullspace_balance.pendulum.compensation import (
    CartesianCompensator,
    CompensatorSettings,
    compensator_coefficients,
    fourth_order_coefficients,
    frequency_responses,
    reduced_coefficients,
)

T_S = 0.006
W_R = 2.0 * math.pi * 3.0


def test_fourth_order_coefficients_expand_the_square() -> None:
    w, xi = 2.0 * math.pi * 4.0, 0.7
    b1, b2, b3, b4 = fourth_order_coefficients(w, xi)
    quad = np.array([1.0 / w**2, 2.0 * xi / w, 1.0])
    expected = np.polymul(quad, quad)  # [b4, b3, b2, b1, b0]
    np.testing.assert_allclose([b4, b3, b2, b1, 1.0], expected, rtol=1e-14)
    assert reduced_coefficients(w, xi) == (b1, b2)
    with pytest.raises(DesignError, match="xi_r"):
        fourth_order_coefficients(w, 0.0)
    with pytest.raises(DesignError, match="omega_r_rad_s"):
        fourth_order_coefficients(math.nan, 0.7)


def test_settings_validation() -> None:
    s = CompensatorSettings(omega_r_rad_s=W_R, xi_r=0.7)
    assert s.omega_e_rad_s == pytest.approx(1.23 * W_R)
    assert s.xi_e == 0.7
    with pytest.raises(DesignError, match="omega_ratio"):
        CompensatorSettings(omega_r_rad_s=W_R, xi_r=0.7, omega_ratio=-1.0)
    with pytest.raises(DesignError, match="sample_time_s"):
        CompensatorSettings(omega_r_rad_s=W_R, xi_r=0.7, sample_time_s=0.0)
    with pytest.raises(DesignError, match="Nyquist"):
        CompensatorSettings(omega_r_rad_s=400.0, xi_r=0.7)


@pytest.mark.parametrize("xi", [0.4, 0.7])
def test_dc_gain_is_one(xi: float) -> None:
    s = CompensatorSettings(omega_r_rad_s=W_R, xi_r=xi, sample_time_s=T_S)
    r = frequency_responses(np.array([0.0]), s)
    for h in (r.assumed, r.simpler, r.compensate, r.compensated, r.compensated_discrete):
        assert h[0] == pytest.approx(1.0, abs=1e-12)
    _, _, num_z, den_z = compensator_coefficients(s)
    assert num_z.sum() / den_z.sum() == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize("xi", [0.4, 0.7])
def test_compensation_removes_most_of_the_phase_lag(xi: float) -> None:
    s = CompensatorSettings(omega_r_rad_s=W_R, xi_r=xi, sample_time_s=T_S)
    low = frequency_responses(np.array([0.005, 0.02, 0.05]), s)
    low_lag_deg = np.abs(np.degrees(np.angle(low.compensated)))
    assert np.all(low_lag_deg < 1.5)  # w << w_r: near 0 ...
    assert low_lag_deg[0] < 0.15  # ... and vanishing as w -> 0
    # eq. 7 leaves the lag 2 xi_e w / w_e of the denominator: 1 / (2 * 1.23) of the original
    assert np.all(low_lag_deg < 0.45 * np.abs(np.degrees(np.angle(low.assumed))))
    f = np.linspace(1.0, 2.0, 11)
    r = frequency_responses(f, s)
    lag_assumed = -np.unwrap(np.angle(r.assumed))
    lag_comp = -np.unwrap(np.angle(r.compensated))
    assert np.all(lag_assumed > 0.0)
    assert np.all(np.abs(lag_comp) <= 0.5 * lag_assumed)


def test_discrete_frequency_response_matches_continuous_1_to_5_hz() -> None:
    s = CompensatorSettings(omega_r_rad_s=W_R, xi_r=0.7, sample_time_s=T_S)
    r = frequency_responses(np.linspace(0.5, 5.0, 10), s)
    ratio = r.compensated_discrete / r.compensated
    assert np.max(np.abs(np.degrees(np.angle(ratio)))) < 0.2
    assert np.max(np.abs(np.abs(ratio) - 1.0)) < 2e-3


def _run(comp: CartesianCompensator, u: np.ndarray) -> np.ndarray:
    return np.array([comp.step(np.array([v]))[0] for v in u])


@pytest.mark.parametrize("xi", [0.4, 0.7])
def test_discrete_step_response_matches_lsim(xi: float) -> None:
    s = CompensatorSettings(omega_r_rad_s=W_R, xi_r=xi, sample_time_s=T_S)
    num_s, den_s, _, _ = compensator_coefficients(s)
    comp = CartesianCompensator(s, n_axes=1)
    comp.reset(0.0)
    t = np.arange(300) * T_S
    u = np.ones_like(t)
    u[0] = 0.0  # step between samples 0 and 1 (lsim interpolates the input linearly)
    _, y_c, _ = scipy.signal.lsim((num_s, den_s), u, t)
    y_d = _run(comp, u)
    assert np.max(np.abs(y_d - y_c)) < 0.002 * np.max(np.abs(y_c))
    assert y_d[-1] == pytest.approx(1.0, abs=1e-3)
    # a smooth command (the real use)
    u2 = 0.1 * np.sin(2 * math.pi * 2.0 * t) * (1.0 - np.exp(-t / 0.05))
    comp.reset(0.0)
    _, y_c2, _ = scipy.signal.lsim((num_s, den_s), u2, t)
    assert np.max(np.abs(_run(comp, u2) - y_c2)) < 0.005 * 0.1


def test_reset_starts_at_steady_state_per_axis() -> None:
    s = CompensatorSettings(omega_r_rad_s=W_R, xi_r=0.7, sample_time_s=T_S)
    comp = CartesianCompensator(s, n_axes=3)
    x0 = np.array([0.5, -0.2, 1.1])
    comp.reset(x0)
    for _ in range(50):
        np.testing.assert_allclose(comp.step(x0), x0, atol=1e-12)
    # axes are independent: moving one leaves the others at rest
    y = comp.step(x0 + np.array([0.01, 0.0, 0.0]))
    assert y[0] > x0[0] + 0.01  # lead: overshoots a step
    np.testing.assert_allclose(y[1:], x0[1:], atol=1e-12)
    fresh = CartesianCompensator(s, n_axes=3)
    np.testing.assert_allclose(fresh.step(x0), x0, atol=1e-12)  # first step resets: no jump
    with pytest.raises(DesignError, match="finite"):
        comp.step(np.array([math.nan, 0.0, 0.0]))
    with pytest.raises(DesignError, match="shape"):
        comp.step(np.zeros(2))
    with pytest.raises(DesignError, match="n_axes"):
        CartesianCompensator(s, n_axes=0)


def test_filtered_velocity_is_derivative_of_filtered_position() -> None:
    """The same LTI filter commutes with differentiation (position and velocity filtered apart)."""
    s = CompensatorSettings(omega_r_rad_s=W_R, xi_r=0.7, sample_time_s=T_S)
    pos, vel = CartesianCompensator(s, 1), CartesianCompensator(s, 1)
    t = np.arange(600) * T_S
    w = 2 * math.pi * 1.5
    p = 0.05 * (1.0 - np.cos(w * t))  # starts at rest, both filters reset at steady state
    v = 0.05 * w * np.sin(w * t)
    pos.reset(p[0])
    vel.reset(v[0])
    p_f = _run(pos, p)
    v_f = _run(vel, v)
    dp_f = np.gradient(p_f, T_S)
    assert np.max(np.abs(dp_f[5:-5] - v_f[5:-5])) < 0.01 * np.max(np.abs(v))
