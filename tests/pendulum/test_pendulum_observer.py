"""Steady-state Kalman filter: python-control dlqe oracle, convergence, NaN handling, refusals."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from nullspace_balance.errors import DesignError
from nullspace_balance.pendulum.lqr import design_lqr, zoh_discretize
from nullspace_balance.pendulum.model import RodParameters, alpha_plane, beta_plane
from nullspace_balance.pendulum.observer import (
    MEASUREMENT_MATRIX,
    KalmanDesign,
    NoiseParameters,
    PlaneObserver,
    design_kalman,
    measurement_noise_matrix,
    process_noise_model,
)

T_S = 0.006
ROD = RodParameters(length_m=0.5, mass_kg=0.11)
NOISE = NoiseParameters(angle_std_rad=2e-3, position_std_m=2e-4, angle_accel_std_rad_s2=1.0)


def _design(plane_fn: object = alpha_plane, noise: NoiseParameters = NOISE) -> KalmanDesign:
    plane = plane_fn(ROD)  # type: ignore[operator]
    A_d, B_d = zoh_discretize(plane.A, plane.B, T_S)
    G, Qn = process_noise_model(plane.A, plane.B, T_S, noise)
    return design_kalman(A_d, B_d, MEASUREMENT_MATRIX, Qn, measurement_noise_matrix(noise), G)


@pytest.mark.parametrize("plane_fn", [alpha_plane, beta_plane])
def test_gains_match_dlqe(plane_fn: object) -> None:
    plane = plane_fn(ROD)  # type: ignore[operator]
    A_d, B_d = zoh_discretize(plane.A, plane.B, T_S)
    G, Qn = process_noise_model(plane.A, plane.B, T_S, NOISE)
    Rn = measurement_noise_matrix(NOISE)
    d = design_kalman(A_d, B_d, MEASUREMENT_MATRIX, Qn, Rn, G)
    L, P, E = control.dlqe(A_d, G, MEASUREMENT_MATRIX, Qn, Rn)
    # python-control's dlqe returns the PREDICTOR gain A P C^T (C P C^T + R)^-1
    np.testing.assert_allclose(d.predictor_gain, L, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(d.P_prior, P, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(np.sort_complex(d.estimator_poles), np.sort_complex(E), atol=1e-8)
    C = MEASUREMENT_MATRIX
    M_expected = P @ C.T @ np.linalg.inv(C @ P @ C.T + Rn)
    np.testing.assert_allclose(d.filter_gain, M_expected, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(d.filter_gain, np.linalg.solve(A_d, L), rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(d.P_posterior, (np.eye(4) - M_expected @ C) @ P, atol=1e-12)
    # G = None means G = I with a full Qn
    d_full = design_kalman(A_d, B_d, C, G @ Qn @ G.T, Rn)
    np.testing.assert_allclose(d_full.filter_gain, d.filter_gain, rtol=1e-8, atol=1e-10)


def test_process_noise_enters_through_input_column() -> None:
    plane = alpha_plane(ROD)
    _, B_d = zoh_discretize(plane.A, plane.B, T_S)
    G, Qn = process_noise_model(plane.A, plane.B, T_S, NOISE)
    np.testing.assert_allclose(G[:, 0], B_d[:, 0], atol=1e-15)
    np.testing.assert_allclose(G[2:, 1], 0.0)  # rod torque disturbance does not move the arm
    np.testing.assert_allclose(np.diag(Qn), [0.5**2, 1.0**2])


@pytest.mark.parametrize(
    "kwargs",
    [
        {"angle_std_rad": 0.0},
        {"position_std_m": -1e-4},
        {"angle_std_rad": math.nan},
        {"input_accel_std_m_s2": -0.1},
        {"input_accel_std_m_s2": 0.0, "angle_accel_std_rad_s2": 0.0},
    ],
)
def test_noise_parameters_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(DesignError, match="_std_"):
        NoiseParameters(**kwargs)


def test_design_refusals() -> None:
    plane = alpha_plane(ROD)
    A_d, B_d = zoh_discretize(plane.A, plane.B, T_S)
    G, Qn = process_noise_model(plane.A, plane.B, T_S, NOISE)
    Rn = measurement_noise_matrix(NOISE)
    C = MEASUREMENT_MATRIX
    with pytest.raises(DesignError, match="Rn must be positive definite"):
        design_kalman(A_d, B_d, C, Qn, np.diag([1e-6, 0.0]), G)
    with pytest.raises(DesignError, match="Qn must be symmetric"):
        design_kalman(A_d, B_d, C, np.array([[1.0, 0.5], [0.0, 1.0]]), Rn, G)
    with pytest.raises(DesignError, match="Qn must be positive semidefinite"):
        design_kalman(A_d, B_d, C, np.diag([1.0, -1.0]), Rn, G)
    with pytest.raises(DesignError, match="finite"):
        design_kalman(A_d, B_d, C, Qn, np.diag([math.nan, 1.0]), G)
    with pytest.raises(DesignError, match="not detectable"):
        rates_only = np.array([[0.0, 1, 0, 0], [0, 0, 0, 1.0]])
        design_kalman(A_d, B_d, rates_only, Qn, Rn, G)
    with pytest.raises(DesignError, match="input_accel_std_m_s2"):
        _design(
            noise=NoiseParameters(input_accel_std_m_s2=0.0, angle_accel_std_rad_s2=1.0)
        )  # position modes unexcited
    with pytest.raises(DesignError, match="shape"):
        design_kalman(A_d, B_d, C, Qn, np.eye(3), G)


def _simulate(
    observer: PlaneObserver, design: KalmanDesign, n: int, seed: int, x0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Noisy linear plant, stabilised by LQR on the estimate; returns true and estimated states."""
    rng = np.random.default_rng(seed)
    plane = alpha_plane(ROD)
    G, _ = process_noise_model(plane.A, plane.B, T_S, NOISE)
    k = design_lqr(design.A_d, design.B_d, np.diag([100.0, 1, 10, 1]), 0.1).k
    x = x0.copy()
    u = 0.0
    xs, xhs = [], []
    for _ in range(n):
        y = MEASUREMENT_MATRIX @ x + rng.normal(0.0, [NOISE.angle_std_rad, NOISE.position_std_m])
        xh = observer.update(y, u)
        xs.append(x.copy())
        xhs.append(xh)
        u = float(k @ xh)
        w = rng.normal(0.0, [NOISE.input_accel_std_m_s2, NOISE.angle_accel_std_rad_s2])
        x = design.A_d @ x + design.B_d[:, 0] * u + G @ w
    return np.array(xs), np.array(xhs)


def test_observer_converges_on_noisy_plant() -> None:
    design = _design()
    obs = PlaneObserver(design)
    x0 = np.array([math.radians(3.0), 0.2, 0.01, 0.0])
    obs.reset(np.zeros(4))  # wrong initial estimate
    xs, xhs = _simulate(obs, design, 1500, seed=1, x0=x0)
    err = (xhs - xs)[200:]
    rms = np.sqrt(np.mean(err**2, axis=0))
    rate_fd_noise = math.sqrt(2.0) * NOISE.angle_std_rad / T_S  # finite-difference rate noise
    assert rms[0] < NOISE.angle_std_rad  # filtered angle better than the raw measurement
    assert rms[1] < 0.1 * rate_fd_noise  # rate far better than differentiating the sensor
    assert rms[2] < NOISE.position_std_m
    assert np.all(np.isfinite(xhs))
    assert obs.predict_only_count == 0 and obs.last_measurement_used


def test_nan_measurement_predicts_only_and_keeps_state_finite() -> None:
    design = _design()
    obs = PlaneObserver(design, x0=np.array([0.01, 0.0, 0.0, 0.0]))
    x_ref = obs.state
    out = obs.update(np.array([math.nan, 0.0]), 0.5)
    expected = design.A_d @ x_ref + design.B_d[:, 0] * 0.5
    np.testing.assert_allclose(out, expected, atol=1e-15)
    assert not obs.last_measurement_used
    obs.update(np.array([0.0, math.inf]), 0.0)
    obs.update(np.array([0.0]), 0.0)  # wrong length: not used either
    assert obs.predict_only_count == 3 and obs.consecutive_predict_only == 3
    obs.update(np.array([0.0, 0.0]), math.nan)  # bad input: replaced by 0, counted
    assert obs.bad_input_count == 1
    assert obs.last_measurement_used and obs.consecutive_predict_only == 0
    assert np.all(np.isfinite(obs.state))
    with pytest.raises(DesignError, match="x0"):
        obs.reset(np.array([math.nan, 0, 0, 0]))
    obs.reset(np.ones(4))
    np.testing.assert_allclose(obs.state, np.ones(4))
    assert obs.predict_only_count == 0
