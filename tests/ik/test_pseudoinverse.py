"""The eq. 11 baseline against independent oracles: numpy's pinv, the QP without bounds, J N = 0."""

from __future__ import annotations

import numpy as np
import pytest

from nullspace_balance.errors import IkInputError
from nullspace_balance.ik.linear import IkMode, LinearCondition
from nullspace_balance.ik.pseudoinverse import (
    CLIPPED_STATUS,
    PseudoInverseSolver,
    damped_pseudoinverse,
    nullspace_projector,
    pseudoinverse_step,
)
from nullspace_balance.ik.solve import IkSolver, IkSolverSettings

N, M = 7, 5
WIDE = 10.0  # [rad] bounds that are never active


def jacobian(rng: np.random.Generator) -> np.ndarray:
    while True:
        J = rng.standard_normal((M, N))
        if np.linalg.svd(J, compute_uv=False)[-1] > 0.3:
            return J


def identity_stack(rng: np.random.Generator) -> list[LinearCondition]:
    """Only A = I rows (minimum norm, touch, joint-limit gradient): H = c I."""
    return [
        LinearCondition(np.eye(N), 0.01 * rng.standard_normal(N), w, f"eye{i}")
        for i, w in enumerate((0.1, 3.0, 0.5))
    ]


def general_stack(rng: np.random.Generator) -> list[LinearCondition]:
    return [
        LinearCondition(np.eye(N), np.zeros(N), 0.1, "minimum_norm"),
        LinearCondition(rng.standard_normal((1, N)), [0.004], 10.0, "height_hold"),
        LinearCondition(rng.standard_normal((3, N)), 0.01 * rng.standard_normal(3), 3.0, "cmd"),
    ]


def qp_cost(conditions: list[LinearCondition], damping: float) -> tuple[np.ndarray, np.ndarray]:
    A = np.vstack([c.weight * c.A for c in conditions])
    a = np.concatenate([c.weight * c.a for c in conditions])
    return A.T @ A + damping * np.eye(N), -A.T @ a


@pytest.mark.parametrize("seed", range(5))
def test_undamped_pseudoinverse_is_numpys_pinv(seed: int) -> None:
    rng = np.random.default_rng(seed)
    J = jacobian(rng)
    np.testing.assert_allclose(damped_pseudoinverse(J, 0.0), np.linalg.pinv(J), atol=1e-12)


@pytest.mark.parametrize("lam2", [1e-6, 1e-3, 0.1])
def test_damped_pseudoinverse_is_the_least_squares_of_the_augmented_system(lam2: float) -> None:
    """J'(JJ' + lambda^2 I)^-1 = the first m columns of pinv([J; lambda I]) (Tikhonov)."""
    J = jacobian(np.random.default_rng(1))
    augmented = np.linalg.pinv(np.vstack([J, np.sqrt(lam2) * np.eye(N)]))[:, :M]
    np.testing.assert_allclose(damped_pseudoinverse(J, lam2), augmented, atol=1e-12)
    explicit = J.T @ np.linalg.inv(J @ J.T + lam2 * np.eye(M))
    np.testing.assert_allclose(damped_pseudoinverse(J, lam2), explicit, atol=1e-10)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("lam2", [0.0, 1e-6, 1e-2])
def test_nullspace_projection_leaves_the_main_task_untouched(seed: int, lam2: float) -> None:
    rng = np.random.default_rng(seed)
    J = jacobian(rng)
    Nproj = nullspace_projector(J)
    assert np.abs(J @ Nproj).max() <= 1e-12
    np.testing.assert_allclose(Nproj @ Nproj, Nproj, atol=1e-12)  # a projector
    np.testing.assert_allclose(Nproj, Nproj.T, atol=1e-14)  # orthogonal
    assert round(float(np.trace(Nproj))) == N - M  # onto the 2-D self motion
    # the nullspace part of eq. 11 moves no main-task coordinate, whatever dq0 and damping
    dx = 0.002 * rng.standard_normal(M)
    dq0 = rng.standard_normal(N)
    delta = pseudoinverse_step(J, dx, dq0, lam2) - pseudoinverse_step(J, dx, np.zeros(N), lam2)
    assert np.abs(J @ delta).max() <= 1e-12


@pytest.mark.parametrize("seed", range(5))
def test_step_is_the_textbook_formula(seed: int) -> None:
    """Eq. 11 with numpy's pinv: J^+ dx + (I - J^+ J) dq0, dq0 = the subtasks' LSQ step."""
    rng = np.random.default_rng(seed)
    J = jacobian(rng)
    dx = 0.002 * rng.standard_normal(M)
    conditions = general_stack(rng)
    H, g = qp_cost(conditions, 1e-6)
    dq0 = np.linalg.lstsq(  # independent: least squares of the stacked rows with the damping rows
        np.vstack([*(c.weight * c.A for c in conditions), 1e-3 * np.eye(N)]),
        np.concatenate([*(c.weight * c.a for c in conditions), np.zeros(N)]),
        rcond=None,
    )[0]
    Jp = np.linalg.pinv(J)
    expected = Jp @ dx + (np.eye(N) - Jp @ J) @ dq0
    solver = PseudoInverseSolver(N, M, IkSolverSettings(damping=1e-6), pinv_damping=0.0)
    step = solver.solve(J, dx, conditions, -WIDE * np.ones(N), WIDE * np.ones(N))
    assert step.mode is IkMode.HARD
    np.testing.assert_allclose(step.dq_rad, expected, atol=1e-12)
    assert step.main_task_residual <= 1e-14
    np.testing.assert_allclose(-np.linalg.solve(H, g), dq0, atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_equals_the_qp_when_no_bound_is_active_and_the_cost_is_isotropic(seed: int) -> None:
    """H = c I: the QP's nullspace optimum is the projected LSQ step (remark after eq. 18)."""
    rng = np.random.default_rng(seed)
    J = jacobian(rng)
    dx = 0.002 * rng.standard_normal(M)
    conditions = identity_stack(rng)
    lo, hi = -WIDE * np.ones(N), WIDE * np.ones(N)
    settings = IkSolverSettings(damping=1e-6)
    qp = IkSolver(N, M, settings).solve(J, dx, conditions, lo, hi)
    pinv = PseudoInverseSolver(N, M, settings, pinv_damping=0.0).solve(J, dx, conditions, lo, hi)
    assert qp.mode is IkMode.HARD and pinv.mode is IkMode.HARD
    np.testing.assert_allclose(pinv.dq_rad, qp.dq_rad, atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_differs_from_the_qp_for_a_general_stack_and_the_qp_is_the_better_one(seed: int) -> None:
    """Not isotropic (height hold, command rows): the projection is not the nullspace optimum;
    the H-weighted pseudo-inverse (eq. 11's "weighted" J^+) is, and equals the QP."""
    rng = np.random.default_rng(seed)
    J = jacobian(rng)
    dx = 0.002 * rng.standard_normal(M)
    conditions = general_stack(rng)
    lo, hi = -WIDE * np.ones(N), WIDE * np.ones(N)
    settings = IkSolverSettings(damping=1e-6)
    qp = IkSolver(N, M, settings).solve(J, dx, conditions, lo, hi)
    pinv = PseudoInverseSolver(N, M, settings, pinv_damping=0.0).solve(J, dx, conditions, lo, hi)
    H, g = qp_cost(conditions, 1e-6)
    Hi = np.linalg.inv(H)
    J_w = Hi @ J.T @ np.linalg.inv(J @ Hi @ J.T)  # H-weighted pseudo-inverse
    dq0 = -Hi @ g
    weighted = J_w @ dx + (np.eye(N) - J_w @ J) @ dq0
    np.testing.assert_allclose(qp.dq_rad, weighted, atol=1e-10)

    def cost(dq: np.ndarray) -> float:
        return 0.5 * dq @ H @ dq + g @ dq

    assert np.abs(pinv.dq_rad - qp.dq_rad).max() > 1e-6
    assert cost(qp.dq_rad) < cost(pinv.dq_rad)
    assert np.abs(J @ pinv.dq_rad - dx).max() <= 1e-14  # both meet the main task


def test_clipping_is_after_the_fact_counted_and_breaks_the_main_task() -> None:
    rng = np.random.default_rng(3)
    J = jacobian(rng)
    dx = 0.002 * rng.standard_normal(M)
    conditions = identity_stack(rng)
    solver = PseudoInverseSolver(N, M, IkSolverSettings(damping=1e-6), pinv_damping=0.0)
    free = solver.solve(J, dx, conditions, -WIDE * np.ones(N), WIDE * np.ones(N))
    j = int(np.argmax(np.abs(free.dq_rad)))
    hi = WIDE * np.ones(N)
    lo = -WIDE * np.ones(N)
    limit = 0.5 * abs(free.dq_rad[j])
    if free.dq_rad[j] > 0:
        hi[j] = limit
    else:
        lo[j] = -limit
    clipped = solver.solve(J, dx, conditions, lo, hi)
    expected = free.dq_rad.copy()
    expected[j] = np.sign(free.dq_rad[j]) * limit
    np.testing.assert_array_equal(clipped.dq_rad, expected)  # only that joint changed
    assert clipped.mode is IkMode.SOFT
    assert clipped.solver_status.startswith(CLIPPED_STATUS)
    assert clipped.main_task_residual > 1e-5  # the main task pays for the clip
    assert solver.clipped_steps == 1
    assert solver.clipped_joint_steps.tolist() == [int(i == j) for i in range(N)]
    # the QP with the same bound keeps the main task exactly, using the other self motion
    qp = IkSolver(N, M, IkSolverSettings(damping=1e-6)).solve(J, dx, conditions, lo, hi)
    assert qp.mode is IkMode.HARD
    assert qp.main_task_residual <= 1e-9
    assert qp.dq_rad[j] <= hi[j] + 1e-12 and qp.dq_rad[j] >= lo[j] - 1e-12


def test_bad_inputs_hold_and_bad_settings_are_refused() -> None:
    solver = PseudoInverseSolver(N, M)
    J = jacobian(np.random.default_rng(0))
    step = solver.solve(J * np.nan, np.zeros(M), [], -np.ones(N), np.ones(N))
    assert step.mode is IkMode.HOLD and "J_main" in step.solver_status
    np.testing.assert_array_equal(step.dq_rad, np.zeros(N))
    with pytest.raises(IkInputError, match="pinv_damping"):
        PseudoInverseSolver(N, M, pinv_damping=-1.0)


def test_config_selects_the_method_and_refuses_strict_with_the_pseudoinverse() -> None:
    from nullspace_balance.config import load_config
    from nullspace_balance.errors import ConfigError

    assert load_config().ik.method == "qp" and load_config().ik.priorities == "weighted"
    with pytest.raises(ConfigError, match=r"ik.*strict.*needs ik.method = 'qp'"):
        load_config(overrides=("ik.method=pseudoinverse", "ik.priorities=strict"))
    with pytest.raises(ConfigError, match=r"ik.method.*'qp' or 'pseudoinverse'"):
        load_config(overrides=("ik.method=pinv",))
