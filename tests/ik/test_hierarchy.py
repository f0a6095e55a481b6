"""Strict priorities (hierarchical least squares): optimality per level against a brute-force
solve, and a lower level that cannot degrade a higher one where the weighted stack (eq. 20) does."""

from __future__ import annotations

import numpy as np
import pytest
import quadprog

from nullspace_balance.config import Config
from nullspace_balance.controller.stack import StackRequest, build_stack
from nullspace_balance.devices.base import ScriptedDevice
from nullspace_balance.ik.hierarchy import (
    LEVEL_AVOIDANCE,
    LEVEL_FREE_COORDINATE,
    LEVEL_REGULARISATION,
    LEVEL_USER,
    StrictHierarchySolver,
    priority_level,
)
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.linear import IkMode, LinearCondition
from nullspace_balance.ik.solve import IkSolver, IkSolverSettings
from nullspace_balance.model.build import build_model
from nullspace_balance.sim.plant import SimulatedRobot

N, M = 7, 5
SETTINGS = IkSolverSettings(damping=1e-10)


def jacobian(rng: np.random.Generator) -> np.ndarray:
    while True:
        J = rng.standard_normal((M, N))
        if np.linalg.svd(J, compute_uv=False)[-1] > 0.3:
            return J


def stacked(level: list[LinearCondition]) -> tuple[np.ndarray, np.ndarray]:
    return (
        np.vstack([c.weight * c.A for c in level]),
        np.concatenate([c.weight * c.a for c in level]),
    )


def brute_force_level_cost(
    J: np.ndarray,
    dx: np.ndarray,
    higher: list[tuple[np.ndarray, np.ndarray]],
    level: tuple[np.ndarray, np.ndarray],
    lo: np.ndarray,
    hi: np.ndarray,
) -> float:
    """min ||A dq - a||^2 over {J dq = dx, A_j dq = values_j (j < k), lo <= dq <= hi} with
    quadprog on the full dq (the equality rows reduced to an independent set by an SVD)."""
    E = np.vstack([J, *(A for A, _v in higher)])
    e = np.concatenate([dx, *(v for _A, v in higher)])
    U, s, Vt = np.linalg.svd(E, full_matrices=False)
    r = int(np.count_nonzero(s > 1e-9 * s[0]))
    C_eq = Vt[:r]
    b_eq = (U[:, :r].T @ e) / s[:r]
    A, a = level
    H = A.T @ A + 1e-12 * np.eye(N)
    f = A.T @ a
    C = np.vstack([C_eq, np.eye(N), -np.eye(N)]).T
    slack = 1e-10  # dq* may sit on a bound: keep the reduced set non-empty despite rounding
    b = np.concatenate([b_eq, lo - slack, -(hi + slack)])
    x = quadprog.solve_qp(H, f, C, b, r)[0]
    res = A @ x - a
    return float(res @ res)


def random_levels(rng: np.random.Generator) -> list[list[LinearCondition]]:
    return [
        [LinearCondition(rng.standard_normal((1, N)), [0.01 * rng.standard_normal()], 1.0, "l1")],
        [LinearCondition(rng.standard_normal((2, N)), 0.01 * rng.standard_normal(2), 2.0, "l2")],
        [
            LinearCondition(np.eye(N), 0.01 * rng.standard_normal(N), 0.5, "l3a"),
            LinearCondition(np.eye(N), np.zeros(N), 0.1, "l3b"),
        ],
    ]


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("width", [10.0, 0.004])  # no bound active / bounds active
def test_each_level_is_optimal_given_the_higher_ones(seed: int, width: float) -> None:
    rng = np.random.default_rng(seed)
    J = jacobian(rng)
    dx = 0.002 * rng.standard_normal(M)
    lo, hi = -width * np.ones(N), width * np.ones(N)
    levels = random_levels(rng)
    result = StrictHierarchySolver(N, M, SETTINGS).solve_levels(J, dx, levels, lo, hi)
    step = result.step
    if step.mode is not IkMode.HARD:
        pytest.skip("the bounds make the main task infeasible for this draw")
    dq = step.dq_rad
    assert step.main_task_residual <= 1e-9
    assert (dq >= lo - 1e-12).all() and (dq <= hi + 1e-12).all()
    higher: list[tuple[np.ndarray, np.ndarray]] = []
    for k, level in enumerate(levels):
        A, a = stacked(level)
        best = brute_force_level_cost(J, dx, higher, (A, a), lo, hi)
        achieved = float(np.sum((A @ dq - a) ** 2))
        assert achieved <= best + 1e-6 * best + 1e-10, f"level {k + 1}: {achieved} > {best}"
        assert result.level_residuals[k] == pytest.approx(np.sqrt(achieved), abs=1e-12)
        higher.append((A, A @ dq))  # its optimum is kept as an equality below


@pytest.mark.parametrize("seed", range(5))
def test_a_lower_level_cannot_change_a_higher_ones_result(seed: int) -> None:
    rng = np.random.default_rng(seed)
    J = jacobian(rng)
    dx = 0.002 * rng.standard_normal(M)
    lo, hi = -0.01 * np.ones(N), 0.01 * np.ones(N)
    levels = random_levels(rng)
    solver = StrictHierarchySolver(N, M, SETTINGS)
    base = solver.solve_levels(J, dx, levels[:2], lo, hi)
    strong_low = LinearCondition(rng.standard_normal((N, N)), rng.standard_normal(N), 1e3, "strong")
    with_low = solver.solve_levels(J, dx, [*levels[:2], [strong_low]], lo, hi)
    assert with_low.level_residuals[:2] == pytest.approx(base.level_residuals, abs=1e-10)
    assert with_low.step.main_task_residual <= 1e-9


def test_a_strong_minimum_norm_row_fights_the_avoidance_only_in_the_weighted_stack() -> None:
    """Avoidance (one row, eq. 28) above a heavy minimum-norm row (eq. 19 remark): weighted, the
    avoidance gets a fraction of its requested motion; strict, all of it, whatever the weight."""
    rng = np.random.default_rng(7)
    J = jacobian(rng)
    dx = 0.002 * rng.standard_normal(M)
    lo, hi = -0.02 * np.ones(N), 0.02 * np.ones(N)
    avoid = LinearCondition(rng.standard_normal((1, N)), [0.005], 1.0, "avoid")
    A_av, a_av = stacked([avoid])
    weighted_res, strict_res = [], []
    for w_posture in (0.1, 10.0, 100.0):
        posture = LinearCondition(np.eye(N), np.zeros(N), w_posture, "minimum_norm")
        weighted = IkSolver(N, M, SETTINGS).solve(J, dx, [avoid, posture], lo, hi)
        strict = StrictHierarchySolver(N, M, SETTINGS).solve_levels(
            J, dx, [[avoid], [posture]], lo, hi
        )
        assert weighted.mode is IkMode.HARD and strict.step.mode is IkMode.HARD
        weighted_res.append(float(np.abs(A_av @ weighted.dq_rad - a_av)[0]))
        strict_res.append(strict.level_residuals[0])
    assert max(strict_res) <= 1e-9  # the avoidance row is met exactly (2-D self motion)
    assert weighted_res[2] >= 0.5 * abs(a_av[0])  # the posture row eats most of it
    assert weighted_res[0] < weighted_res[1] < weighted_res[2]


def test_levels_of_the_stack(default_config: Config) -> None:
    robot = SimulatedRobot(default_config, seed=0)
    kin = ArmKinematics(build_model(default_config))
    kin.update(robot.read().q_rad)
    device = ScriptedDevice("teach", lambda t: np.zeros(6), period_s=0.01)
    stack = build_stack(
        default_config,
        kin,
        robot.description,
        StackRequest(teach_device=device, touch=True, tracker=device),
    )
    levels = {s.name: priority_level(s) for s in stack}
    assert levels == {
        "minimum_norm": LEVEL_REGULARISATION,
        "height_hold": LEVEL_FREE_COORDINATE,
        "avoid": LEVEL_AVOIDANCE,
        "command_yielding": LEVEL_USER,
        "touch_yielding": LEVEL_USER,
    }


def test_ill_conditioned_main_task_goes_soft_and_keeps_its_optimum() -> None:
    rng = np.random.default_rng(2)
    J = jacobian(rng)
    J[4] = J[3]  # rank 4: the equality is ill-posed
    dx = 0.002 * rng.standard_normal(M)
    lo, hi = -0.01 * np.ones(N), 0.01 * np.ones(N)
    levels = random_levels(rng)
    step = StrictHierarchySolver(N, M, SETTINGS).solve_levels(J, dx, levels, lo, hi).step
    assert step.mode is IkMode.SOFT
    alone = StrictHierarchySolver(N, M, SETTINGS).solve_levels(J, dx, [], lo, hi).step
    assert step.main_task_residual == pytest.approx(alone.main_task_residual, abs=1e-9)
    nan = StrictHierarchySolver(N, M, SETTINGS).solve_levels(J * np.nan, dx, levels, lo, hi)
    assert nan.step.mode is IkMode.HOLD
