"""Plane model (eq. 1-3) and its sign convention, checked against an independent rigid-body model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from nullspace_balance.errors import DesignError
from nullspace_balance.pendulum.model import PlaneModel, RodParameters, alpha_plane, beta_plane

ROD = RodParameters(length_m=0.5, mass_kg=0.11)


def test_derived_parameters_of_paper_rod() -> None:
    assert ROD.com_distance_m == pytest.approx(0.25)
    assert ROD.pivot_inertia_kg_m2 == pytest.approx(9.1667e-3, rel=1e-4)
    assert ROD.gravity_gain_1_s2 == pytest.approx(29.43, rel=1e-12)
    assert ROD.input_gain_1_m == pytest.approx(3.0, rel=1e-12)  # l m / J = 3 / (2 * 2l)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"length_m": 0.0, "mass_kg": 0.1},
        {"length_m": -0.5, "mass_kg": 0.1},
        {"length_m": math.nan, "mass_kg": 0.1},
        {"length_m": 0.5, "mass_kg": math.inf},
        {"length_m": 0.5, "mass_kg": 0.1, "gravity_m_s2": 0.0},
        {"length_m": "long", "mass_kg": 0.1},
    ],
)
def test_rod_refuses_bad_values(kwargs: dict[str, object]) -> None:
    with pytest.raises(DesignError, match="positive finite"):
        RodParameters(**kwargs)  # type: ignore[arg-type]


def test_matrices_and_coupling_signs() -> None:
    a, b = alpha_plane(ROD), beta_plane(ROD)
    expected_A = np.array([[0, 1, 0, 0], [29.43, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 0]])
    np.testing.assert_allclose(a.A, expected_A)
    np.testing.assert_allclose(b.A, expected_A)
    np.testing.assert_allclose(a.B.ravel(), [0, 3.0, 0, 1])
    np.testing.assert_allclose(b.B.ravel(), [0, -3.0, 0, 1])
    assert (a.axis, b.axis) == ("y", "x")
    # the paper's literal eq. 1: opposite coupling in both planes
    assert alpha_plane(ROD, paper_signs=True).coupling_sign == -1.0
    assert beta_plane(ROD, paper_signs=True).coupling_sign == 1.0
    assert a.unstable_pole_rad_s == pytest.approx(math.sqrt(29.43))
    with pytest.raises(DesignError, match="coupling_sign"):
        PlaneModel(rod=ROD, coupling_sign=0.5, axis="x", angle_name="beta")


# --- independent nonlinear model: rigid rod on a hinge, pivot accelerated in the world frame ------
# Lagrange with the hinge angle th as coordinate, COM c = p(t) + l R(axis, th) e_z:
#   T = 1/2 m |p_dot + c' th_dot|^2 + 1/2 I_c th_dot^2,  V = m g c_z
#   (m l^2 + I_c) th_dd = -m c'(th) . p_dd - m g c'_z(th)       (|c'| = l, c' . c'' = 0)
# The sign of the coupling follows from the hinge axis alone, not from the model under test.


def _com_derivative(axis: np.ndarray, th: float, l_m: float) -> np.ndarray:
    r = Rotation.from_rotvec(axis * th).apply(np.array([0.0, 0.0, l_m]))
    return np.cross(axis, r)  # d/dth of R(axis, th) l e_z


def _simulate_hinge(axis: np.ndarray, accel_world: np.ndarray, th0: float, t_end: float) -> float:
    m, length, g = ROD.mass_kg, ROD.length_m, ROD.gravity_m_s2
    l_m = length / 2.0
    J = m * length**2 / 12.0 + m * l_m**2

    def rhs(_t: float, x: np.ndarray) -> list[float]:
        dc = _com_derivative(axis, x[0], l_m)
        return [x[1], (-m * dc @ accel_world - m * g * dc[2]) / J]

    sol = solve_ivp(rhs, (0.0, t_end), [th0, 0.0], rtol=1e-10, atol=1e-12)
    return float(sol.y[0, -1])


def _simulate_linear(plane: PlaneModel, u: float, th0: float, t_end: float) -> float:
    sol = solve_ivp(
        lambda _t, x: plane.A @ x + plane.B[:, 0] * u,
        (0.0, t_end),
        [th0, 0.0, 0.0, 0.0],
        rtol=1e-10,
        atol=1e-12,
    )
    return float(sol.y[0, -1])


def test_positive_angles_tilt_top_as_documented() -> None:
    ez = np.array([0.0, 0.0, 1.0])
    top_alpha = Rotation.from_rotvec([0.1, 0.0, 0.0]).apply(ez)
    top_beta = Rotation.from_rotvec([0.0, 0.1, 0.0]).apply(ez)
    assert top_alpha[1] < 0.0  # alpha > 0: top toward -y
    assert top_beta[0] > 0.0  # beta > 0: top toward +x


@pytest.mark.parametrize(
    ("plane_fn", "axis", "world_dir"),
    [
        (alpha_plane, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])),
        (beta_plane, np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])),
    ],
)
@pytest.mark.parametrize("u", [2.0, -1.5])
def test_linear_model_matches_nonlinear_rod_near_upright(
    plane_fn: object, axis: np.ndarray, world_dir: np.ndarray, u: float
) -> None:
    plane = plane_fn(ROD)  # type: ignore[operator]
    t_end = 0.08
    th_nl = _simulate_hinge(axis, u * world_dir, 0.0, t_end)
    th_lin = _simulate_linear(plane, u, 0.0, t_end)
    assert np.sign(th_nl) == np.sign(th_lin) != 0.0
    assert th_lin == pytest.approx(th_nl, rel=2e-3)
    # the paper's literal signs predict the opposite motion
    th_paper = _simulate_linear(plane_fn(ROD, paper_signs=True), u, 0.0, t_end)  # type: ignore[operator]
    assert np.sign(th_paper) == -np.sign(th_nl)


def test_accelerating_pivot_plus_y_increases_alpha_plus_x_decreases_beta() -> None:
    assert _simulate_hinge(np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), 0.0, 0.05) > 0.0
    assert _simulate_hinge(np.array([0, 1.0, 0]), np.array([1.0, 0, 0]), 0.0, 0.05) < 0.0


def test_gravity_term_matches_free_fall_from_small_angle() -> None:
    th0 = 0.01
    t_end = 0.2
    for plane, axis in ((alpha_plane(ROD), [1.0, 0, 0]), (beta_plane(ROD), [0, 1.0, 0])):
        nl = _simulate_hinge(np.array(axis), np.zeros(3), th0, t_end)
        lin = _simulate_linear(plane, 0.0, th0, t_end)
        assert lin == pytest.approx(th0 * math.cosh(plane.unstable_pole_rad_s * t_end), rel=1e-6)
        assert lin == pytest.approx(nl, rel=1e-3)
