"""Time one IK step of the paper's size (n = 7 joints, m = 5 main-task rows, 3 subtasks of 7 rows).

Paths, all solving the same problem (eq. 14-20) from the same `LinearCondition` list:
  - IkSolver, daqp called directly (preallocated workspaces), with and without the SVD check
  - IkSolver, quadprog
  - build_ik_problem + ik.backends.solve (the inspectable problem, plain; HARD only)
  - qpsolvers.solve_ls(..., solver="daqp"): the generic peer path, stacking R, s with numpy
  - ik.method = "pseudoinverse": eq. 11 (damped J^+ + nullspace projection, clipped; not the same
    problem: its dq differs wherever the cost is not isotropic or a bound is active)
  - ik.priorities = "strict": the three subtasks as three levels (hierarchical least squares, one
    daqp QP per level; not the same problem either)

Run:  python benchmarks/bench_ik_solve.py [--problems 2000] [--seed 0]
Prints the median and p99 time in microseconds per call (time.perf_counter_ns, after a warm-up)
and each path's ratio to IkSolver/daqp, plus the largest dq difference to IkSolver/daqp over the
problems IkSolver solved in HARD mode (the peer paths return no solution for the infeasible ones).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nullspace_balance.ik import backends
from nullspace_balance.ik.hierarchy import StrictHierarchySolver
from nullspace_balance.ik.linear import IkMode, LinearCondition
from nullspace_balance.ik.problem import QpSolution, build_ik_problem
from nullspace_balance.ik.pseudoinverse import PseudoInverseSolver
from nullspace_balance.ik.solve import IkSolver, IkSolverSettings, available_solvers

N, M, N_SUBTASKS = 7, 5, 3


@dataclass(frozen=True)
class Problem:
    J: np.ndarray
    dx: np.ndarray
    conditions: list[LinearCondition]
    lo: np.ndarray
    hi: np.ndarray


def make_problems(count: int, seed: int) -> list[Problem]:
    rng = np.random.default_rng(seed)
    problems = []
    for _ in range(count):
        J = rng.standard_normal((M, N))
        conditions = [
            LinearCondition(rng.standard_normal((N, N)), 0.05 * rng.standard_normal(N), w)
            for w in (1.0, 0.3, 0.1)
        ]
        v = 1.5 * 0.006  # qd_max * Ta [rad]
        problems.append(
            Problem(J, 0.002 * rng.standard_normal(M), conditions, -v * np.ones(N), v * np.ones(N))
        )
    return problems


def ik_solver_path(settings: IkSolverSettings) -> Callable[[Problem], np.ndarray]:
    solver = IkSolver(N, M, settings)

    def run(p: Problem) -> np.ndarray:
        return solver.solve(p.J, p.dx, p.conditions, p.lo, p.hi).dq_rad

    return run


def pseudoinverse_path(settings: IkSolverSettings) -> Callable[[Problem], np.ndarray]:
    solver = PseudoInverseSolver(N, M, settings)

    def run(p: Problem) -> np.ndarray:
        return solver.solve(p.J, p.dx, p.conditions, p.lo, p.hi).dq_rad

    return run


def strict_path(settings: IkSolverSettings) -> Callable[[Problem], np.ndarray]:
    solver = StrictHierarchySolver(N, M, settings)

    def run(p: Problem) -> np.ndarray:
        levels = [[c] for c in p.conditions]
        return solver.solve_levels(p.J, p.dx, levels, p.lo, p.hi).step.dq_rad

    return run


def problem_path(damping: float) -> Callable[[Problem], np.ndarray]:
    zeros = np.zeros(N)

    def run(p: Problem) -> np.ndarray:
        main = LinearCondition(p.J, p.dx, 1.0, "main_task")
        problem = build_ik_problem(main, p.conditions, p.lo, p.hi, damping=damping)
        result = backends.solve(problem, "daqp")
        return result.dq_rad if isinstance(result, QpSolution) else zeros

    return run


def qpsolvers_path(damping: float) -> Callable[[Problem], np.ndarray]:
    import qpsolvers

    sqrt_damping_eye = np.sqrt(damping) * np.eye(N)
    zeros = np.zeros(N)

    def run(p: Problem) -> np.ndarray:
        R = np.vstack([c.weight * c.A for c in p.conditions] + [sqrt_damping_eye])
        s = np.concatenate([c.weight * c.a for c in p.conditions] + [zeros])
        x = qpsolvers.solve_ls(R, s, A=p.J, b=p.dx, lb=p.lo, ub=p.hi, solver="daqp")
        return zeros if x is None else np.asarray(x)

    return run


def time_path(
    run: Callable[[Problem], np.ndarray], problems: list[Problem], warmup: int
) -> tuple[np.ndarray, list[np.ndarray]]:
    for p in problems[:warmup]:
        run(p)
    clock = time.perf_counter_ns
    times = np.empty(len(problems))
    results = []
    for i, p in enumerate(problems):
        t0 = clock()
        dq = run(p)
        times[i] = clock() - t0
        results.append(dq)
    return times / 1e3, results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--warmup", type=int, default=300)
    args = parser.parse_args()
    problems = make_problems(args.problems, args.seed)

    settings = IkSolverSettings()
    paths: dict[str, Callable[[Problem], np.ndarray]] = {
        "IkSolver daqp (direct)": ik_solver_path(settings),
        "IkSolver daqp, no SVD check": ik_solver_path(
            IkSolverSettings(singular_value_threshold=0.0)
        ),
    }
    if "quadprog" in available_solvers():
        paths["IkSolver quadprog"] = ik_solver_path(IkSolverSettings(solver="quadprog"))
    paths["build_ik_problem + backends.solve"] = problem_path(settings.damping)
    try:
        import qpsolvers

        if "daqp" in qpsolvers.available_solvers:
            paths["qpsolvers.solve_ls daqp (peer)"] = qpsolvers_path(settings.damping)
    except ImportError:
        pass

    paths["eq. 11 pinv (other problem)"] = pseudoinverse_path(settings)
    paths["strict 3 levels (other problem)"] = strict_path(settings)

    reference_solver = IkSolver(N, M, settings)
    modes = [reference_solver.solve(p.J, p.dx, p.conditions, p.lo, p.hi).mode for p in problems]
    hard = sum(mode is IkMode.HARD for mode in modes)
    active = sum(
        bool(np.any(np.isclose(np.abs(dq), p.hi[0], rtol=0, atol=1e-12)))
        for p, dq in zip(
            problems,
            (reference_solver.solve(p.J, p.dx, p.conditions, p.lo, p.hi).dq_rad for p in problems),
            strict=True,
        )
    )
    print(
        f"{len(problems)} problems, n={N}, m={M}, {N_SUBTASKS} subtasks x {N} rows; "
        f"HARD {hard}, SOFT/HOLD {len(problems) - hard}, with an active bound {active}"
    )

    rows = []
    base_median = None
    base_results: list[np.ndarray] | None = None
    for name, run in paths.items():
        times, results = time_path(run, problems, args.warmup)
        median = float(np.median(times))
        p99 = float(np.percentile(times, 99))
        if base_median is None:
            base_median, base_results = median, results
        assert base_results is not None
        diff = max(  # HARD problems only: the peer path has no SOFT fallback
            float(np.abs(a - b).max())
            for a, b, mode in zip(results, base_results, modes, strict=True)
            if mode is IkMode.HARD
        )
        rows.append((name, median, p99, median / base_median, diff))

    print(f"{'path':34s} {'median_us':>10s} {'p99_us':>10s} {'ratio':>7s} {'max|ddq|_rad':>13s}")
    for name, median, p99, ratio, diff in rows:
        print(f"{name:34s} {median:10.1f} {p99:10.1f} {ratio:7.2f} {diff:13.2e}")


if __name__ == "__main__":
    main()
