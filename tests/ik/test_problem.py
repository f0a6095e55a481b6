"""The inspectable QP of one IK step (eq. 14-20) and its backends: structure, KKT, agreement."""

from __future__ import annotations

import numpy as np
import pytest

from nullspace_balance.errors import IkInputError
from nullspace_balance.ik import backends
from nullspace_balance.ik.linear import IkMode, LinearCondition
from nullspace_balance.ik.problem import (
    DAMPING_ROWS,
    DEFAULT_MINIMUM_NORM,
    MAIN_TASK_ROWS,
    IkProblem,
    QpFailure,
    QpSolution,
    build_ik_problem,
)
from nullspace_balance.ik.solve import IkSolver, IkSolverSettings

N, M = 7, 5
SOLVERS = [name for name in ("daqp", "quadprog") if name in backends.available_solvers()]


def _random_problem_inputs(
    rng: np.random.Generator, rows: tuple[int, ...] = (7, 1, 3), width: float = 0.01
) -> tuple[LinearCondition, list[LinearCondition], np.ndarray, np.ndarray]:
    main = LinearCondition(rng.standard_normal((M, N)), 0.003 * rng.standard_normal(M), 1e3, "mt")
    conditions = [
        LinearCondition(
            rng.standard_normal((k, N)),
            0.01 * rng.standard_normal(k),
            float(rng.uniform(0.1, 2.0)),
            f"sub{i}",
        )
        for i, k in enumerate(rows)
    ]
    lo = -width * rng.uniform(0.5, 1.0, N)
    hi = width * rng.uniform(0.5, 1.0, N)
    return main, conditions, lo, hi


def test_problem_rows_are_eq_20_stack_and_h_g_its_normal_equations() -> None:
    rng = np.random.default_rng(1)
    main, conditions, lo, hi = _random_problem_inputs(rng)
    damping = 1e-4
    p = build_ik_problem(main, conditions, lo, hi, damping=damping)
    # shapes and the row map
    assert p.R.shape == (N + 7 + 1 + 3, N) and p.s.shape == (N + 11,)
    assert p.H.shape == (N, N) and p.g.shape == (N,)
    assert p.C.shape == (M, N) and p.d.shape == (M,) and p.n_equality_rows == M
    assert [b.name for b in p.blocks] == [DAMPING_ROWS, "sub0", "sub1", "sub2"]
    assert p.subtask_names == ("sub0", "sub1", "sub2")
    assert p.row_names[:N] == (DAMPING_ROWS,) * N and p.row_names[-3:] == ("sub2",) * 3
    # eq. 20: every block is w_i [A_i | a_i]; the damping block sqrt(damping) I, 0
    R0, s0 = p.block(DAMPING_ROWS)
    np.testing.assert_allclose(R0, np.sqrt(damping) * np.eye(N), rtol=1e-15)
    assert not s0.any()
    for c in conditions:
        Ri, si = p.block(c.name)
        np.testing.assert_allclose(Ri, c.weight * c.A, rtol=1e-15)
        np.testing.assert_allclose(si, c.weight * c.a, rtol=1e-15)
    # eq. 15: H = sum w^2 A'A + damping I, g = -sum w^2 A'a (independent sum)
    H = damping * np.eye(N) + sum(c.weight**2 * c.A.T @ c.A for c in conditions)
    g = -sum(c.weight**2 * c.A.T @ c.a for c in conditions)
    np.testing.assert_allclose(p.H, H, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(p.g, g, rtol=1e-12, atol=1e-16)
    # the cost in both forms: 1/2||R dq - s||^2 = 1/2 dq'H dq + g'dq + 1/2 ||s||^2
    for _ in range(5):
        dq = 0.01 * rng.standard_normal(N)
        quadratic = 0.5 * dq @ p.H @ dq + p.g @ dq + 0.5 * p.s @ p.s
        assert p.cost(dq) == pytest.approx(quadratic, rel=1e-10)
        direct = 0.5 * damping * dq @ dq + 0.5 * sum(
            c.weight**2 * np.sum((c.A @ dq - c.a) ** 2) for c in conditions
        )
        assert p.cost(dq) == pytest.approx(direct, rel=1e-10)
    # equality and bounds as given, all read-only
    np.testing.assert_array_equal(p.C, main.A)
    np.testing.assert_array_equal(p.d, main.a)
    np.testing.assert_array_equal(p.lb, lo)
    np.testing.assert_array_equal(p.ub, hi)
    for arr in (p.R, p.s, p.H, p.g, p.C, p.d, p.lb, p.ub):
        assert not arr.flags.writeable
    assert not p.main_task_in_cost and p.damping == damping


def test_soft_problem_moves_the_main_task_into_the_cost() -> None:
    rng = np.random.default_rng(2)
    main, conditions, lo, hi = _random_problem_inputs(rng, rows=(7,))
    p = build_ik_problem(main, conditions, lo, hi, damping=1e-3, main_task_in_cost=True)
    assert p.main_task_in_cost and p.n_equality_rows == 0 and p.C.shape == (0, N)
    assert [b.name for b in p.blocks] == [DAMPING_ROWS, MAIN_TASK_ROWS, "sub0"]
    Rm, sm = p.block(MAIN_TASK_ROWS)
    np.testing.assert_allclose(Rm, 1e3 * main.A, rtol=1e-15)
    np.testing.assert_allclose(sm, 1e3 * main.a, rtol=1e-15)
    c = conditions[0]
    H = 1e-3 * np.eye(N) + 1e6 * main.A.T @ main.A + c.weight**2 * c.A.T @ c.A
    np.testing.assert_allclose(p.H, H, rtol=1e-12)


def test_no_subtask_gives_the_minimum_norm_cost() -> None:
    rng = np.random.default_rng(3)
    main, _conditions, lo, hi = _random_problem_inputs(rng)
    p = build_ik_problem(main, [], lo, hi, damping=1e-6)
    assert p.subtask_names == (DEFAULT_MINIMUM_NORM,)
    np.testing.assert_allclose(p.H, (1.0 + 1e-6) * np.eye(N), rtol=1e-15)
    assert not p.g.any()


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"damping": -1.0}, "damping"),
        ({"damping": float("nan")}, "damping"),
        ({"lo": np.full(N, np.nan)}, "dq_min_rad"),
        ({"hi": np.zeros(N + 1)}, "dq_max_rad"),
        ({"extra": LinearCondition(np.eye(6), np.zeros(6), 1.0, "narrow")}, "'narrow' has 6"),
    ],
)
def test_bad_problem_input_names_the_field(change: dict[str, object], match: str) -> None:
    rng = np.random.default_rng(4)
    main, conditions, lo, hi = _random_problem_inputs(rng)
    if "extra" in change:
        conditions.append(change["extra"])  # type: ignore[arg-type]
    with pytest.raises(IkInputError, match=match):
        build_ik_problem(
            main,
            conditions,
            change.get("lo", lo),  # type: ignore[arg-type]
            change.get("hi", hi),  # type: ignore[arg-type]
            damping=change.get("damping", 1e-6),  # type: ignore[arg-type]
        )


def test_unknown_block_lists_the_blocks() -> None:
    rng = np.random.default_rng(5)
    main, conditions, lo, hi = _random_problem_inputs(rng)
    p = build_ik_problem(main, conditions, lo, hi, damping=1e-6)
    with pytest.raises(IkInputError, match="'sub0'"):
        p.block("touch")


def _kkt_violation(p: IkProblem, x: np.ndarray, tol: float = 1e-9) -> float:
    """Largest violation of the KKT conditions of p at x (primal feasibility, stationarity with
    multipliers of the right sign): min 1/2 x'Hx + g'x s.t. Cx = d, lb <= x <= ub."""
    grad = p.H @ x + p.g
    at_lo = x <= p.lb + tol
    at_hi = x >= p.ub - tol
    free = ~(at_lo | at_hi)
    # grad + C'lambda - nu_lo + nu_hi = 0, nu >= 0: lambda from the free joints
    m = p.n_equality_rows
    if m:
        lam = np.linalg.lstsq(p.C[:, free].T, -grad[free], rcond=None)[0] if free.any() else None
        if lam is None:
            lam = np.zeros(m)
        reduced = grad + p.C.T @ lam
    else:
        reduced = grad
    violation = float(np.abs(reduced[free]).max(initial=0.0))
    violation = max(violation, float(np.maximum(-reduced[at_lo], 0.0).max(initial=0.0)))
    violation = max(violation, float(np.maximum(reduced[at_hi], 0.0).max(initial=0.0)))
    violation = max(violation, float(np.maximum(p.lb - x, 0.0).max()))
    violation = max(violation, float(np.maximum(x - p.ub, 0.0).max()))
    if m:
        violation = max(violation, float(np.abs(p.C @ x - p.d).max()))
    return violation


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("in_cost", [False, True])
def test_backend_solution_meets_kkt_with_active_bounds(solver: str, in_cost: bool) -> None:
    rng = np.random.default_rng(6)
    active = 0
    for _ in range(40):
        main, conditions, lo, hi = _random_problem_inputs(rng, width=0.004)
        p = build_ik_problem(
            main, conditions, lo, hi, damping=1e-3 if in_cost else 1e-6, main_task_in_cost=in_cost
        )
        result = backends.solve(p, solver)
        if isinstance(result, QpFailure):
            assert not in_cost, result.status  # the bounds-only problem is always feasible
            continue
        assert isinstance(result, QpSolution)
        x = result.dq_rad
        scale = 1.0 + float(np.abs(p.H).max()) * 0.01
        assert _kkt_violation(p, x) < 1e-8 * scale
        active += int(np.any(np.isclose(x, p.lb, atol=1e-12) | np.isclose(x, p.ub, atol=1e-12)))
    assert active >= 10  # the bounds really were active in many of them


def test_kkt_check_rejects_a_wrong_point() -> None:
    rng = np.random.default_rng(7)
    main, conditions, lo, hi = _random_problem_inputs(rng, width=0.004)
    p = build_ik_problem(main, conditions, lo, hi, damping=1e-3, main_task_in_cost=True)
    result = backends.solve(p, "daqp")
    assert isinstance(result, QpSolution)
    wrong = np.clip(result.dq_rad + 1e-4 * rng.standard_normal(N), lo, hi)
    assert _kkt_violation(p, wrong) > 1e-6


@pytest.mark.skipif(len(SOLVERS) < 2, reason="needs daqp and quadprog")
def test_two_backends_agree_on_the_same_problem() -> None:
    rng = np.random.default_rng(8)
    compared = 0
    for in_cost in (False, True):
        for _ in range(30):
            main, conditions, lo, hi = _random_problem_inputs(rng, width=0.004)
            p = build_ik_problem(main, conditions, lo, hi, damping=1e-3, main_task_in_cost=in_cost)
            a, b = backends.solve(p, "daqp"), backends.solve(p, "quadprog")
            if isinstance(a, QpFailure) or isinstance(b, QpFailure):
                assert type(a) is type(b) and not in_cost  # both see the same infeasibility
                continue
            np.testing.assert_allclose(a.dq_rad, b.dq_rad, atol=1e-10)
            compared += 1
    assert compared >= 40


def test_solver_problem_is_what_solve_solves() -> None:
    """IkSolver.problem (plain) and IkSolver.solve (in-place workspace) are the same QP."""
    rng = np.random.default_rng(9)
    solver = IkSolver(N, M)
    settings = IkSolverSettings()
    for _ in range(20):
        main, conditions, lo, hi = _random_problem_inputs(rng, width=0.01)
        step = solver.solve(main.A, main.a, conditions, lo, hi)
        in_cost = step.mode is IkMode.SOFT
        p = solver.problem(main.A, main.a, conditions, lo, hi, main_task_in_cost=in_cost)
        assert p.damping == (settings.soft_damping if in_cost else settings.damping)
        result = backends.solve(p, settings.solver)
        assert isinstance(result, QpSolution)
        np.testing.assert_allclose(step.dq_rad, np.clip(result.dq_rad, lo, hi), atol=1e-10)
        # the workspace's H, g are the plain (HARD) ones up to rounding
        H, g = solver._qp.fill(conditions)  # type: ignore[misc]
        hard = solver.problem(main.A, main.a, conditions, lo, hi)
        np.testing.assert_allclose(H, hard.H, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(g, hard.g, rtol=1e-12, atol=1e-17)


def test_unknown_backend_lists_names() -> None:
    with pytest.raises(IkInputError, match="valid names: daqp, quadprog"):
        backends.make_workspace("cvxopt", N, M)


def test_solve_cost_with_the_problems_cost_equals_solve() -> None:
    """`IkSolver.solve_cost` on (H, g) of the inspectable problem gives `solve`'s step."""
    rng = np.random.default_rng(10)
    solver = IkSolver(N, M)
    for _ in range(20):
        main, conditions, lo, hi = _random_problem_inputs(rng, width=0.01)
        p = solver.problem(main.A, main.a, conditions, lo, hi)
        a = solver.solve(main.A, main.a, conditions, lo, hi)
        b = solver.solve_cost(np.array(main.A), np.array(main.a), np.array(p.H), np.array(p.g),
                              lo, hi)  # fmt: skip
        assert a.mode is b.mode
        np.testing.assert_allclose(a.dq_rad, b.dq_rad, atol=1e-10)
