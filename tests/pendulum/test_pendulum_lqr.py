"""ZOH discretisation and discrete LQR (eq. 4) against python-control, plus refusals."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from nullspace_balance.errors import DesignError
from nullspace_balance.pendulum.lqr import default_weights_for_rod, design_lqr, zoh_discretize
from nullspace_balance.pendulum.model import RodParameters, alpha_plane, beta_plane

T_S = 0.006
ROD = RodParameters(length_m=0.5, mass_kg=0.11)
Q = np.diag([100.0, 1.0, 10.0, 1.0])
QU = 0.1


@pytest.mark.parametrize("plane_fn", [alpha_plane, beta_plane])
def test_zoh_matches_python_control(plane_fn: object) -> None:
    plane = plane_fn(ROD)  # type: ignore[operator]
    A_d, B_d = zoh_discretize(plane.A, plane.B, T_S)
    sysd = control.c2d(control.ss(plane.A, plane.B, np.eye(4), np.zeros((4, 1))), T_S, "zoh")
    np.testing.assert_allclose(A_d, sysd.A, rtol=0, atol=1e-12)
    np.testing.assert_allclose(B_d, sysd.B, rtol=0, atol=1e-12)


@pytest.mark.parametrize("plane_fn", [alpha_plane, beta_plane])
@pytest.mark.parametrize("paper_signs", [False, True])
def test_lqr_matches_dlqr(plane_fn: object, paper_signs: bool) -> None:
    plane = plane_fn(ROD, paper_signs=paper_signs)  # type: ignore[operator]
    A_d, B_d = zoh_discretize(plane.A, plane.B, T_S)
    design = design_lqr(A_d, B_d, Q, QU)
    K, S, E = control.dlqr(A_d, B_d, Q, np.array([[QU]]))
    assert design.k.shape == (4,)
    np.testing.assert_allclose(design.k, -np.asarray(K).ravel(), rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(design.riccati_P, S, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(
        np.sort_complex(design.closed_loop_poles), np.sort_complex(E), atol=1e-8
    )
    assert design.spectral_radius < 1.0
    # u = k^T x stabilises: the angle gain opposes the coupling sign
    assert np.sign(design.k[0]) == -plane.coupling_sign


def _plant() -> tuple[np.ndarray, np.ndarray]:
    plane = alpha_plane(ROD)
    return zoh_discretize(plane.A, plane.B, T_S)


@pytest.mark.parametrize(
    ("Q_x", "q_u", "match"),
    [
        (np.diag([100.0, 1, 10, 1]) + np.triu(np.ones((4, 4)), 1), QU, "symmetric"),
        (np.diag([100.0, -1, 10, 1]), QU, "positive semidefinite"),
        (Q, 0.0, "q_u"),
        (Q, -0.1, "q_u"),
        (Q, math.nan, "q_u"),
        (np.diag([100.0, 1, 10, math.nan]), QU, "finite"),
        (np.eye(3), QU, "shape"),
        (np.zeros((4, 4)), QU, "stabilising|stable"),
        # position modes unweighted: marginal; on some CPUs' LAPACK rounding the Riccati solver
        # already refuses (eigenvalues on the unit circle), on others the closed loop is unstable
        (np.diag([100.0, 1, 0, 0]), QU, "not stable|stabilising"),
    ],
)
def test_design_refusals(Q_x: np.ndarray, q_u: float, match: str) -> None:
    A_d, B_d = _plant()
    with pytest.raises(DesignError, match=match):
        design_lqr(A_d, B_d, Q_x, q_u)


def test_refuses_unstabilisable_pair_and_bad_plant() -> None:
    A_d, _ = _plant()
    B_no_rod = np.array([0.0, 0.0, 0.0, 1.0])  # input does not reach the pendulum
    with pytest.raises(DesignError, match="not stabilisable"):
        design_lqr(A_d, B_no_rod, Q, QU)
    with pytest.raises(DesignError, match="A_d"):
        design_lqr(np.full((4, 4), math.inf), B_no_rod, Q, QU)
    with pytest.raises(DesignError, match="sample_time_s"):
        zoh_discretize(A_d, B_no_rod, 0.0)
    with pytest.raises(DesignError, match="B_d"):
        design_lqr(A_d, np.ones((4, 2)), Q, QU)


def test_default_weights() -> None:
    Q_x, q_u = default_weights_for_rod(ROD)
    np.testing.assert_allclose(Q_x, np.diag([100.0, 1.0, 10.0, 1.0]))
    assert q_u == 0.1
    with pytest.raises(DesignError, match="rod"):
        default_weights_for_rod("rod")  # type: ignore[arg-type]


@pytest.mark.parametrize("length_m", np.linspace(0.3, 1.2, 6))
@pytest.mark.parametrize("mass_kg", [0.05, 0.11, 0.25, 0.5])
def test_default_weights_stabilise_rod_grid(length_m: float, mass_kg: float) -> None:
    rod = RodParameters(length_m=float(length_m), mass_kg=mass_kg)
    Q_x, q_u = default_weights_for_rod(rod)
    for plane in (alpha_plane(rod), beta_plane(rod)):
        A_d, B_d = zoh_discretize(plane.A, plane.B, T_S)
        design = design_lqr(A_d, B_d, Q_x, q_u)
        assert design.spectral_radius < 1.0 - 1e-6
        assert np.max(np.abs(np.linalg.eigvals(A_d + B_d @ design.k[None, :]))) < 1.0
