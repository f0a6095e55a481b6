"""QP backends of the IK, one a module: `daqp`, `quadprog`, `via_qpsolvers` (proxsuite, osqp).

`make_workspace(name, n, m)` gives the preallocated solver the hot path uses; `solve(problem,
name)` solves an inspectable `IkProblem` with the same code.
"""

from __future__ import annotations

from nullspace_balance.errors import IkInputError
from nullspace_balance.ik.backends import daqp as _daqp
from nullspace_balance.ik.backends import quadprog as _quadprog
from nullspace_balance.ik.backends import via_qpsolvers as _via_qpsolvers
from nullspace_balance.ik.backends.base import Workspace, solve_with
from nullspace_balance.ik.problem import IkProblem, QpFailure, QpSolution

__all__ = ["SOLVER_NAMES", "available_solvers", "make_workspace", "solve"]

SOLVER_NAMES: tuple[str, ...] = (_daqp.NAME, _quadprog.NAME, *_via_qpsolvers.NAMES)
"""Solver names the IK accepts ("proxsuite"/"osqp" go through qpsolvers)."""


def make_workspace(name: str, n: int, m: int) -> Workspace:
    """The backend `name`'s workspace for n joints and m equality rows.

    Raises `IkInputError` naming the valid names, or saying what is not installed."""
    if name == _daqp.NAME:
        return _daqp.workspace(n, m)
    if name == _quadprog.NAME:
        return _quadprog.workspace(n, m)
    if name in _via_qpsolvers.NAMES:
        return _via_qpsolvers.workspace(name, n, m)
    raise IkInputError(f"unknown solver {name!r}; valid names: {', '.join(SOLVER_NAMES)}")


def available_solvers() -> tuple[str, ...]:
    """Names from `SOLVER_NAMES` whose backend can be imported in this environment."""
    found: list[str] = []
    for name in SOLVER_NAMES:
        try:
            make_workspace(name, 1, 1)
        except IkInputError:
            continue
        found.append(name)
    return tuple(found)


def solve(problem: IkProblem, name: str = _daqp.NAME) -> QpSolution | QpFailure:
    """Solve an `IkProblem` with the backend `name` (`IkInputError` if it is not available)."""
    workspace = make_workspace(name, problem.n_joints, problem.n_equality_rows)
    return solve_with(workspace, problem)
