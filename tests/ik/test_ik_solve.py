"""Tests of the IK step (paper eq. 11, 14-20): the math first, then the fallback chain."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from nullspace_balance.errors import IkInputError, NullspaceBalanceError
from nullspace_balance.ik.linear import IkMode, IkStep, LinearCondition
from nullspace_balance.ik.solve import (
    SOLVER_NAMES,
    IkSolver,
    IkSolverSettings,
    available_solvers,
    solve_step,
)

N, M = 7, 5
SOLVERS = [name for name in ("daqp", "quadprog") if name in available_solvers()]


def well_conditioned_jacobian(rng: np.random.Generator, m: int = M, n: int = N) -> np.ndarray:
    while True:
        J = rng.standard_normal((m, n))
        s = np.linalg.svd(J, compute_uv=False)
        if s[-1] > 0.3 and s[0] / s[-1] < 20.0:
            return J


def random_conditions(
    rng: np.random.Generator, count: int = 3, rows: int = N, scale: float = 0.01
) -> list[LinearCondition]:
    return [
        LinearCondition(
            rng.standard_normal((rows, N)),
            scale * rng.standard_normal(rows),
            float(rng.uniform(0.1, 2.0)),
            name=f"sub{i}",
        )
        for i in range(count)
    ]


def hessian_and_gradient(
    conditions: list[LinearCondition], damping: float
) -> tuple[np.ndarray, np.ndarray]:
    """Independent assembly of eq. 15/20 as 0.5 x'Hx + f'x (H, f twice the LSQ normal equations)."""
    if not conditions:
        conditions = [LinearCondition(np.eye(N), np.zeros(N), 1.0)]
    A = np.vstack([c.weight * c.A for c in conditions])
    a = np.concatenate([c.weight * c.a for c in conditions])
    return A.T @ A + damping * np.eye(N), -A.T @ a


def bounds(width: float) -> tuple[np.ndarray, np.ndarray]:
    return -width * np.ones(N), width * np.ones(N)


def assert_in_bounds(step: IkStep, lo: np.ndarray, hi: np.ndarray) -> None:
    assert step.dq_rad.shape == (N,)
    assert np.isfinite(step.dq_rad).all()
    assert (step.dq_rad >= lo).all() and (step.dq_rad <= hi).all()


# --------------------------------------------------------------------------------------------------
# HARD mode: eq. 16 as equality
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("solver", SOLVERS)
def test_hard_mode_meets_main_task_equality(solver: str) -> None:
    rng = np.random.default_rng(1)
    ik = IkSolver(N, M, IkSolverSettings(solver=solver))
    lo, hi = bounds(0.05)
    for _ in range(20):
        J = well_conditioned_jacobian(rng)
        dx = 0.005 * rng.standard_normal(M)
        step = ik.solve(J, dx, random_conditions(rng), lo, hi)
        assert step.mode is IkMode.HARD, step.solver_status
        residual = np.abs(J @ step.dq_rad - dx).max()
        assert residual <= 1e-9
        assert step.main_task_residual == pytest.approx(residual, abs=1e-15)
        assert_in_bounds(step, lo, hi)


@pytest.mark.parametrize("solver", SOLVERS)
def test_identity_condition_gives_pseudo_inverse(solver: str) -> None:
    """Eq. 11 with q0_dot = 0: A = I, a = 0 (and the empty list) give pinv(J) dx."""
    rng = np.random.default_rng(2)
    ik = IkSolver(N, M, IkSolverSettings(solver=solver))
    lo, hi = bounds(10.0)
    identity = [LinearCondition(np.eye(N), np.zeros(N), 1.0, name="min norm")]
    for _ in range(10):
        J = well_conditioned_jacobian(rng)
        dx = 0.01 * rng.standard_normal(M)
        expected = np.linalg.pinv(J) @ dx
        for conditions in ([], identity):
            step = ik.solve(J, dx, conditions, lo, hi)
            assert step.mode is IkMode.HARD
            np.testing.assert_allclose(step.dq_rad, expected, rtol=0, atol=1e-8)


def kkt_violation(
    J: np.ndarray,
    dx: np.ndarray,
    conditions: list[LinearCondition],
    lo: np.ndarray,
    hi: np.ndarray,
    x: np.ndarray,
    damping: float,
) -> dict[str, float]:
    """KKT residuals of min 0.5x'Hx + f'x s.t. Jx = dx, lo <= x <= hi, multipliers by least squares.

    Stationarity: Hx + f + J'y + sum_upper mu_i e_i - sum_lower nu_i e_i = 0, mu, nu >= 0.
    """
    H, f = hessian_and_gradient(conditions, damping)
    g = H @ x + f
    tol = 1e-9
    upper = np.flatnonzero(np.abs(x - hi) <= tol)
    lower = np.flatnonzero(np.abs(x - lo) <= tol)
    eye = np.eye(N)
    C = np.hstack([J.T, eye[:, upper], -eye[:, lower]])
    z, *_ = np.linalg.lstsq(C, -g, rcond=None)
    mu = z[M : M + upper.size]
    nu = z[M + upper.size :]
    inactive = np.setdiff1d(np.arange(N), np.concatenate([upper, lower]))
    return {
        "stationarity": float(np.abs(g + C @ z).max()),
        "equality": float(np.abs(J @ x - dx).max()),
        "bounds": float(max(0.0, (lo - x).max(), (x - hi).max())),
        "dual_sign": float(max(0.0, -mu.min(initial=0.0), -nu.min(initial=0.0))),
        # complementarity: a bound with a non-zero multiplier is active by construction; check the
        # inactive bounds have slack (so their multipliers, omitted above, are zero)
        "complementarity": float(
            0.0
            if inactive.size == 0
            else max(0.0, tol - np.minimum(x - lo, hi - x)[inactive].min())
        ),
        "n_active": float(upper.size + lower.size),
    }


@pytest.mark.parametrize("solver", SOLVERS)
def test_kkt_conditions_hold_with_active_bounds(solver: str) -> None:
    rng = np.random.default_rng(3)
    settings = IkSolverSettings(solver=solver)
    ik = IkSolver(N, M, settings)
    lo, hi = bounds(0.02)
    n_active_total = 0
    for _ in range(30):
        J = well_conditioned_jacobian(rng)
        dx = 0.005 * rng.standard_normal(M)
        conditions = random_conditions(rng, scale=0.2)  # pulls dq beyond the bounds
        step = ik.solve(J, dx, conditions, lo, hi)
        if step.mode is not IkMode.HARD:
            continue
        kkt = kkt_violation(J, dx, conditions, lo, hi, step.dq_rad, settings.damping)
        n_active_total += int(kkt["n_active"])
        scale = 1.0 + np.abs(hessian_and_gradient(conditions, settings.damping)[1]).max()
        assert kkt["stationarity"] <= 1e-7 * scale, kkt
        assert kkt["equality"] <= 1e-9
        assert kkt["bounds"] == 0.0
        assert kkt["dual_sign"] <= 1e-7 * scale, kkt
        assert kkt["complementarity"] == 0.0
    assert n_active_total >= 10  # the test really exercised active bounds


def test_daqp_and_quadprog_agree_with_active_bounds() -> None:
    if not {"daqp", "quadprog"} <= set(available_solvers()):
        pytest.skip("needs daqp and quadprog")
    rng = np.random.default_rng(4)
    ik_daqp = IkSolver(N, M, IkSolverSettings(solver="daqp"))
    ik_quadprog = IkSolver(N, M, IkSolverSettings(solver="quadprog"))
    lo, hi = bounds(0.02)
    compared = 0
    for _ in range(40):
        J = well_conditioned_jacobian(rng)
        dx = 0.005 * rng.standard_normal(M)
        conditions = random_conditions(rng, scale=0.2)
        a = ik_daqp.solve(J, dx, conditions, lo, hi)
        b = ik_quadprog.solve(J, dx, conditions, lo, hi)
        assert a.mode is b.mode
        np.testing.assert_allclose(a.dq_rad, b.dq_rad, rtol=0, atol=1e-8)
        compared += int(np.any(np.isclose(np.abs(a.dq_rad), 0.02, rtol=0, atol=1e-12)))
    assert compared >= 10


def test_subtasks_move_only_the_nullspace_in_hard_mode() -> None:
    rng = np.random.default_rng(5)
    ik = IkSolver(N, M)
    lo, hi = bounds(1.0)
    for _ in range(10):
        J = well_conditioned_jacobian(rng)
        dx = 0.01 * rng.standard_normal(M)
        plain = ik.solve(J, dx, [], lo, hi)
        with_subtask = ik.solve(J, dx, random_conditions(rng, count=1, scale=0.1), lo, hi)
        assert plain.mode is with_subtask.mode is IkMode.HARD
        np.testing.assert_allclose(J @ plain.dq_rad, J @ with_subtask.dq_rad, rtol=0, atol=1e-9)
        nullspace = np.eye(N) - np.linalg.pinv(J) @ J
        assert np.linalg.norm(nullspace @ (with_subtask.dq_rad - plain.dq_rad)) > 1e-4
        assert np.linalg.norm(nullspace @ plain.dq_rad) < 1e-9  # min-norm step has none


def test_empty_condition_list_and_solve_step() -> None:
    rng = np.random.default_rng(6)
    J = well_conditioned_jacobian(rng)
    dx = 0.01 * rng.standard_normal(M)
    lo, hi = bounds(1.0)
    step = solve_step(J, dx, [], lo, hi)
    assert step.mode is IkMode.HARD
    np.testing.assert_allclose(step.dq_rad, np.linalg.pinv(J) @ dx, atol=1e-10)
    assert step.iterations is not None


def test_many_condition_rows_grow_the_workspace() -> None:
    rng = np.random.default_rng(7)
    ik = IkSolver(N, M)
    J = well_conditioned_jacobian(rng)
    dx = 0.01 * rng.standard_normal(M)
    lo, hi = bounds(1.0)
    conditions = random_conditions(rng, count=8)  # 56 rows > preallocated
    step = ik.solve(J, dx, conditions, lo, hi)
    H, f = hessian_and_gradient(conditions, ik.settings.damping)
    # equality-constrained optimum from the KKT system
    K = np.block([[H, J.T], [J, np.zeros((M, M))]])
    expected = np.linalg.solve(K, np.concatenate([-f, dx]))[:N]
    np.testing.assert_allclose(step.dq_rad, expected, atol=1e-10)
    again = ik.solve(J, dx, conditions[:1], lo, hi)  # smaller after larger
    H1, f1 = hessian_and_gradient(conditions[:1], ik.settings.damping)
    K1 = np.block([[H1, J.T], [J, np.zeros((M, M))]])
    np.testing.assert_allclose(
        again.dq_rad, np.linalg.solve(K1, np.concatenate([-f1, dx]))[:N], atol=1e-10
    )


def test_results_do_not_alias_workspaces_and_inputs_unchanged() -> None:
    rng = np.random.default_rng(8)
    ik = IkSolver(N, M)
    J = well_conditioned_jacobian(rng)
    dx = 0.01 * rng.standard_normal(M)
    lo, hi = bounds(0.02)
    conditions = random_conditions(rng, scale=0.2)
    copies = [x.copy() for x in (J, dx, lo, hi)]
    first = ik.solve(J, dx, conditions, lo, hi)
    kept = first.dq_rad.copy()
    ik.solve(well_conditioned_jacobian(rng), -dx, random_conditions(rng), lo, hi)
    np.testing.assert_array_equal(first.dq_rad, kept)
    for before, after in zip(copies, (J, dx, lo, hi), strict=True):
        np.testing.assert_array_equal(before, after)


# --------------------------------------------------------------------------------------------------
# SOFT mode: main task into the cost (end of sec. 3)
# --------------------------------------------------------------------------------------------------


def soft_reference(
    J: np.ndarray,
    dx: np.ndarray,
    conditions: list[LinearCondition],
    lo: np.ndarray,
    hi: np.ndarray,
    settings: IkSolverSettings,
) -> np.ndarray:
    """Bounded least squares of the stacked weighted problem, solved by scipy."""
    w = settings.soft_main_task_weight
    blocks = (
        [w * J]
        + [c.weight * c.A for c in conditions]
        + [np.sqrt(settings.soft_damping) * np.eye(N)]
    )
    rhs = [w * dx] + [c.weight * c.a for c in conditions] + [np.zeros(N)]
    result = lsq_linear(
        np.vstack(blocks), np.concatenate(rhs), bounds=(lo, hi), method="bvls", tol=1e-14
    )
    return np.asarray(result.x)


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_main_task_falls_back_to_least_squares_compromise(solver: str) -> None:
    rng = np.random.default_rng(9)
    settings = IkSolverSettings(solver=solver)
    ik = IkSolver(N, M, settings)
    lo, hi = bounds(0.01)
    for _ in range(10):
        J = well_conditioned_jacobian(rng)
        dx = 0.5 * rng.standard_normal(M)  # far more than 0.01 rad steps allow
        conditions = random_conditions(rng)
        step = ik.solve(J, dx, conditions, lo, hi)
        assert step.mode is IkMode.SOFT, step.solver_status
        assert "hard failed" in step.solver_status
        assert_in_bounds(step, lo, hi)
        expected = soft_reference(J, dx, conditions, lo, hi, settings)
        np.testing.assert_allclose(step.dq_rad, expected, rtol=0, atol=1e-7)
        assert step.main_task_residual == pytest.approx(np.abs(J @ step.dq_rad - dx).max())


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("kind", ["identical rows", "rank 4"])
def test_singular_jacobian_goes_soft(solver: str, kind: str) -> None:
    rng = np.random.default_rng(10)
    settings = IkSolverSettings(solver=solver)
    J = well_conditioned_jacobian(rng)
    if kind == "identical rows":
        J[3] = J[1]
    else:
        U, s, Vt = np.linalg.svd(J, full_matrices=False)
        s[-1] = 0.0
        J = U @ np.diag(s) @ Vt
    dx = 0.005 * rng.standard_normal(M)
    lo, hi = bounds(0.05)
    conditions = random_conditions(rng)
    step = IkSolver(N, M, settings).solve(J, dx, conditions, lo, hi)
    assert step.mode is IkMode.SOFT
    assert "ill-conditioned" in step.solver_status
    assert_in_bounds(step, lo, hi)
    np.testing.assert_allclose(
        step.dq_rad, soft_reference(J, dx, conditions, lo, hi, settings), atol=1e-7
    )


def test_singular_jacobian_without_threshold_still_never_raises() -> None:
    rng = np.random.default_rng(11)
    J = well_conditioned_jacobian(rng)
    J[3] = J[1]
    dx = 0.005 * rng.standard_normal(M)  # rows 1 and 3 inconsistent: equality infeasible
    lo, hi = bounds(0.05)
    for solver in SOLVERS:
        ik = IkSolver(N, M, IkSolverSettings(solver=solver, singular_value_threshold=0.0))
        step = ik.solve(J, dx, random_conditions(rng), lo, hi)
        assert step.mode is IkMode.SOFT, step.solver_status
        assert_in_bounds(step, lo, hi)


# --------------------------------------------------------------------------------------------------
# HOLD mode and invalid inputs: never raise, never NaN, always inside the bounds
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("target", "value", "named"),
    [
        ("dx", np.nan, "dx_main"),
        ("J", np.nan, "J_main"),
        ("J", np.inf, "J_main"),
        ("lo", np.nan, "dq_min_rad"),
        ("hi", np.nan, "dq_max_rad"),
    ],
)
def test_non_finite_input_gives_hold(target: str, value: float, named: str) -> None:
    rng = np.random.default_rng(12)
    J = well_conditioned_jacobian(rng)
    dx = 0.005 * rng.standard_normal(M)
    lo, hi = -0.02 + 0.01 * rng.random(N), 0.01 + 0.01 * rng.random(N)
    lo[0], hi[0] = 0.003, 0.01  # HOLD must respect bounds not containing 0
    arrays = {"J": J, "dx": dx, "lo": lo, "hi": hi}
    arrays[target].flat[2] = value
    step = IkSolver(N, M).solve(J, dx, random_conditions(rng), lo, hi)
    assert step.mode is IkMode.HOLD
    assert named in step.solver_status
    assert np.isfinite(step.dq_rad).all()
    ok = ~(np.isnan(lo) | np.isnan(hi))
    assert (step.dq_rad[ok] >= lo[ok]).all() and (step.dq_rad[ok] <= hi[ok]).all()
    assert step.dq_rad[0] == pytest.approx(0.003)
    assert step.main_task_residual >= 0.0


def test_infinite_bounds_are_allowed() -> None:
    rng = np.random.default_rng(13)
    J = well_conditioned_jacobian(rng)
    dx = 0.01 * rng.standard_normal(M)
    lo, hi = bounds(np.inf)
    step = IkSolver(N, M).solve(J, dx, [], lo, hi)
    assert step.mode is IkMode.HARD
    np.testing.assert_allclose(step.dq_rad, np.linalg.pinv(J) @ dx, atol=1e-10)


def test_inverted_bounds_give_hold() -> None:
    rng = np.random.default_rng(14)
    J = well_conditioned_jacobian(rng)
    lo, hi = bounds(0.02)
    lo[4], hi[4] = 0.01, -0.01
    step = IkSolver(N, M).solve(J, np.zeros(M), [], lo, hi)
    assert step.mode is IkMode.HOLD
    assert "dq_min_rad > dq_max_rad at joints [4]" in step.solver_status
    assert np.isfinite(step.dq_rad).all()


def test_wrong_shapes_give_hold_not_exception() -> None:
    rng = np.random.default_rng(15)
    ik = IkSolver(N, M)
    lo, hi = bounds(0.02)
    step = ik.solve(rng.standard_normal((M, N - 1)), np.zeros(M), [], lo, hi)
    assert step.mode is IkMode.HOLD and "shape" in step.solver_status
    bad_condition = LinearCondition(np.eye(N - 1), np.zeros(N - 1), 1.0, name="wrong")
    step = ik.solve(well_conditioned_jacobian(rng), np.zeros(M), [bad_condition], lo, hi)
    assert step.mode is IkMode.HOLD and "'wrong'" in step.solver_status
    lo[0] = 0.001
    step = ik.solve(well_conditioned_jacobian(rng), ["a"] * M, [], lo, hi)  # type: ignore[arg-type]
    assert step.mode is IkMode.HOLD and "internal error" in step.solver_status
    assert_in_bounds(step, lo, hi)


@pytest.mark.parametrize("solver", SOLVERS)
def test_fuzz_every_step_finite_and_inside_bounds(solver: str) -> None:
    rng = np.random.default_rng(16)
    ik = IkSolver(N, M, IkSolverSettings(solver=solver))
    modes = set()
    for _ in range(200):
        J = rng.standard_normal((M, N)) * rng.choice([1e-6, 1.0, 10.0])
        if rng.random() < 0.2:
            J[rng.integers(M)] = 0.0
        dx = rng.standard_normal(M) * rng.choice([1e-4, 1e-2, 1.0])
        lo = -rng.uniform(0.0, 0.05, N)
        hi = rng.uniform(0.0, 0.05, N)
        shift = rng.uniform(-0.03, 0.03, N) * (rng.random(N) < 0.2)
        lo, hi = lo + shift, hi + shift  # some intervals exclude 0
        step = ik.solve(J, dx, random_conditions(rng, count=int(rng.integers(0, 4))), lo, hi)
        assert_in_bounds(step, lo, hi)
        assert np.isfinite(step.main_task_residual)
        modes.add(step.mode)
    assert {IkMode.HARD, IkMode.SOFT} <= modes


# --------------------------------------------------------------------------------------------------
# Construction-time validation
# --------------------------------------------------------------------------------------------------


def test_unknown_solver_lists_valid_names() -> None:
    with pytest.raises(IkInputError) as info:
        IkSolverSettings(solver="gurobi")
    for name in SOLVER_NAMES:
        assert name in str(info.value)
    assert isinstance(info.value, NullspaceBalanceError)


@pytest.mark.parametrize("name", ["proxsuite", "osqp"])
def test_optional_qpsolvers_backends(name: str) -> None:
    settings = IkSolverSettings(solver=name)
    if name not in available_solvers():
        with pytest.raises(IkInputError, match=r"not installed|not importable"):
            IkSolver(N, M, settings)
        return
    rng = np.random.default_rng(17)
    J = well_conditioned_jacobian(rng)
    dx = 0.005 * rng.standard_normal(M)
    lo, hi = bounds(0.05)
    step = IkSolver(N, M, settings).solve(J, dx, [], lo, hi)
    assert_in_bounds(step, lo, hi)
    np.testing.assert_allclose(step.dq_rad, np.linalg.pinv(J) @ dx, atol=1e-4)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"damping": -1.0},
        {"damping": float("nan")},
        {"soft_main_task_weight": 0.0},
        {"soft_damping": 0.0},
        {"singular_value_threshold": -1e-3},
        {"equality_tolerance": float("inf")},
        {"bound_tolerance": "x"},
    ],
)
def test_invalid_settings_are_refused(kwargs: dict[str, object]) -> None:
    with pytest.raises(IkInputError, match=next(iter(kwargs))):
        IkSolverSettings(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(("n", "m"), [(0, 0), (7, 0), (5, 7), (7.0, 5)])
def test_invalid_solver_sizes_are_refused(n: object, m: object) -> None:
    with pytest.raises(IkInputError):
        IkSolver(n, m)  # type: ignore[arg-type]


def test_solve_step_refuses_non_matrix_jacobian() -> None:
    with pytest.raises(IkInputError, match="J_main"):
        solve_step(np.zeros(7), np.zeros(1), [], *bounds(0.1))


@pytest.mark.parametrize(
    ("A", "a", "weight", "match"),
    [
        (np.eye(3), np.zeros(2), 1.0, r"\.a: expected shape"),
        (np.zeros(3), np.zeros(3), 1.0, r"\.A: expected a 2-D"),
        (np.full((2, 3), np.nan), np.zeros(2), 1.0, "NaN"),
        (np.eye(3), np.array([0.0, np.inf, 0.0]), 1.0, "NaN or inf"),
        (np.eye(3), np.zeros(3), float("nan"), "weight"),
        (np.eye(3), np.zeros(3), -1.0, "weight"),
        (np.zeros((0, 3)), np.zeros(0), 1.0, "at least one row"),
    ],
)
def test_linear_condition_validation(A: object, a: object, weight: float, match: str) -> None:
    with pytest.raises(IkInputError, match=match):
        LinearCondition(A, a, weight, name="c")  # type: ignore[arg-type]


def test_linear_condition_is_an_immutable_copy() -> None:
    A = np.eye(3)
    condition = LinearCondition(A, [1, 2, 3], 2)  # type: ignore[arg-type]
    A[0, 0] = 5.0
    assert condition.A[0, 0] == 1.0
    assert condition.a.dtype == np.float64 and condition.weight == 2.0
    assert (condition.n_rows, condition.n_joints) == (3, 3)
    with pytest.raises(ValueError):
        condition.A[0, 0] = 3.0
