"""daqp_quadprog called directly (`ik.backends.daqp.quadprog_c`, used by `ik.kernels.native_step`)
gives what `daqp.solve` gives, bit for bit.

The structs' layouts are daqp 0.11.0's; `quadprog_c` offers the call only for that version and
after checking the settings layout against the library's daqp_default_settings. Here the same
structs (`problem_words`, `result_words`, `QuadprogC.settings`) are passed through ctypes on
random problems of the IK's shape (7 joints, 5 equality rows): feasible, infeasible (bounds that
exclude the equality's solutions, inverted bounds), rank-deficient equality rows, nonconvex
costs; solution, cost, exit flag, iterations, nodes, multipliers and the senses after the solve
must be equal.
"""

from __future__ import annotations

import ctypes
from ctypes import c_int

import daqp
import numpy as np
import pytest

from nullspace_balance.ik.backends.daqp import (
    RESULT_EXITFLAG_INT,
    RESULT_ITER_INT,
    problem_words,
    quadprog_c,
    result_words,
)

N, M = 7, 5


@pytest.fixture(scope="module")
def direct():  # type: ignore[no-untyped-def]
    c = quadprog_c()
    if c is None:
        pytest.skip("daqp_quadprog is offered for daqp 0.11.0 only")
    function = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p)(c.function)

    def solve(H, f, A, bu, bl, sense):  # type: ignore[no-untyped-def]
        x, lam = np.empty(A.shape[1]), np.empty(bu.shape[0])
        problem = problem_words(H, f, A, bu, bl, sense)
        settings = c.settings.copy()
        result = result_words(x, lam)
        function(result.ctypes.data, problem.ctypes.data, settings.ctypes.data)
        ints = result.view(np.int32)
        fval = float(result.view(np.float64)[2])
        nodes = int(ints[10])
        return x, fval, int(ints[RESULT_EXITFLAG_INT]), int(ints[RESULT_ITER_INT]), nodes, lam

    return solve


def _problem(rng: np.random.Generator, trial: int):  # type: ignore[no-untyped-def]
    kind = trial % 6
    J = rng.standard_normal((M, N))
    if kind == 0:
        J[4] = J[3] + 1e-9 * rng.standard_normal(N)  # nearly dependent rows
    if kind == 4:
        J[4] = J[3]  # dependent rows
    W = rng.standard_normal((int(rng.integers(7, 20)), N)) * rng.uniform(0.1, 3.0)
    H = W.T @ W + 1e-6 * np.eye(N)
    if trial % 97 == 0:
        H = -H  # nonconvex
    g = 0.01 * rng.standard_normal(N)
    dx = (0.05 if kind == 1 else 0.002) * rng.standard_normal(M)  # kind 1: often infeasible
    width = 0.009 * rng.uniform(0.0 if kind == 3 else 0.3, 1.0, N)
    lo, hi = -width, width.copy()
    if kind == 2:
        lo[0], hi[0] = 0.001, 0.004  # bounds excluding 0
    if trial % 53 == 0:
        lo[1], hi[1] = 0.002, -0.001  # inverted
    bu = np.concatenate([hi, dx])
    bl = np.concatenate([lo, dx])
    sense = np.zeros(N + M, dtype=c_int)
    sense[N:] = 5
    return H, g, J, bu, bl, sense


def test_direct_call_equals_daqp_solve_bitwise(direct) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(0)
    flags: dict[int, int] = {}
    for trial in range(3000):
        H, g, J, bu, bl, sense = _problem(rng, trial)
        s1, s2 = sense.copy(), sense.copy()
        x1, f1, e1, info = daqp.solve(H, g, J, bu.copy(), bl.copy(), s1)
        x2, f2, e2, it2, nodes2, lam2 = direct(H, g, J, bu.copy(), bl.copy(), s2)
        assert (e1, info["iterations"], info["nodes"]) == (e2, it2, nodes2), trial
        assert np.array_equal(s1, s2)
        if e1 in (1, 2):  # a solution: x, cost and multipliers bit for bit
            assert np.array_equal(x1, x2) and f1 == f2, trial
            assert np.array_equal(info["lam"], lam2), trial
        flags[e1] = flags.get(e1, 0) + 1
    assert flags.get(1, 0) > 500 and flags.get(-1, 0) > 100, flags  # optimal and infeasible
    assert set(flags) - {1, -1} != set(), flags  # and other exit flags (nonconvex, ...)


def test_settings_are_daqp_solve_defaults() -> None:
    c = quadprog_c()
    if c is None:
        pytest.skip("daqp_quadprog is offered for daqp 0.11.0 only")
    words = c.settings
    doubles, ints = words.view(np.float64), words.view(np.int32)
    assert doubles[0] == 1e-6 and doubles[1] == 1e-12  # primal_tol, dual_tol
    assert (ints[10], ints[11]) == (10, 10000)  # cycle_tol, iter_limit
    assert doubles[6] == 1e30 and doubles[7] == -1e-6  # fval_bound, eps_prox
    assert (ints[32], ints[33]) == (0, 1)  # eq_reduction, presolve


def test_solver_direct_path_equals_daqp_solve_path_bitwise() -> None:
    """`IkSolver` with numba kernels: the HARD solve in `kernels.hard_direct` (daqp_quadprog
    from the kernel) gives the step of the `daqp.solve` path bit for bit (HARD, SOFT, HOLD;
    status, iterations, residual), on random problems of test_fast_path's kinds."""
    pytest.importorskip("numba")
    if quadprog_c() is None:
        pytest.skip("daqp_quadprog is offered for daqp 0.11.0 only")
    from nullspace_balance.ik.solve import IkSolver, IkSolverSettings

    direct = IkSolver(N, M, IkSolverSettings(kernels="numba"))
    plain = IkSolver(N, M, IkSolverSettings(kernels="numba"))
    assert direct._direct is not None
    plain._direct = None  # the daqp.solve path
    rng = np.random.default_rng(3)
    modes: dict[str, int] = {}
    for trial in range(1500):
        H, g, J, bu, bl, _sense = _problem(rng, trial)
        if trial % 97 == 0:
            H = -H  # back to convex: the solver's cost is
        lo, hi = bl[:N], bu[:N]
        dx = bu[N:]
        a = direct.solve_cost(J, dx, H, g, lo, hi)
        b = plain.solve_cost(J, dx, H, g, lo, hi)
        assert a.mode is b.mode and a.solver_status == b.solver_status, trial
        assert np.array_equal(a.dq_rad, b.dq_rad) and a.iterations == b.iterations, trial
        assert a.main_task_residual == b.main_task_residual, trial
        modes[a.mode.name] = modes.get(a.mode.name, 0) + 1
    assert min(modes.get(k, 0) for k in ("HARD", "SOFT", "HOLD")) > 0, modes
