"""Any other solver through qpsolvers.solve_qp (proxsuite, osqp): slower, generic assembly.

OSQP at its default tolerance is off by up to 1.5e-3 rad per step (DESIGN.md sec. 8).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nullspace_balance.errors import IkInputError
from nullspace_balance.ik.backends.base import RawResult, solve_with
from nullspace_balance.ik.problem import IkProblem, QpFailure, QpSolution

NAMES: tuple[str, ...] = ("proxsuite", "osqp")
"""The solvers this module reaches through qpsolvers."""


class QpsolversWorkspace:
    """qpsolvers.solve_qp(solver=name); nothing to preallocate."""

    def __init__(self, name: str, n: int, m: int) -> None:
        if name not in NAMES:
            raise IkInputError(
                f"via_qpsolvers: unknown solver {name!r}; valid names: {', '.join(NAMES)}"
            )
        try:
            import qpsolvers
        except ImportError as exc:
            raise IkInputError(f"solver {name!r} needs qpsolvers, which is not importable") from exc
        if name not in qpsolvers.available_solvers:
            raise IkInputError(
                f"solver {name!r} is not installed; qpsolvers has: "
                f"{', '.join(sorted(qpsolvers.available_solvers)) or 'none'}"
            )
        self._solve_qp = qpsolvers.solve_qp
        self.name = name
        del n, m

    def _run(self, **kwargs: Any) -> RawResult:
        try:
            x = self._solve_qp(solver=self.name, **kwargs)
        except Exception as exc:
            return None, f"{self.name}: error ({exc})", None
        if x is None:
            return None, f"{self.name}: no solution found", None
        return np.asarray(x, dtype=np.float64), f"{self.name}: found", None

    def solve_hard(
        self,
        H: np.ndarray,
        g: np.ndarray,
        C: np.ndarray,
        d: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
    ) -> RawResult:
        return self._run(P=H, q=g, A=C, b=d, lb=lb, ub=ub)

    def solve_soft(self, H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> RawResult:
        return self._run(P=H, q=g, lb=lb, ub=ub)


def workspace(name: str, n: int, m: int) -> QpsolversWorkspace:
    """A qpsolvers workspace for `name` (`IkInputError` if qpsolvers or the solver is missing)."""
    return QpsolversWorkspace(name, n, m)


def solve(problem: IkProblem, name: str) -> QpSolution | QpFailure:
    """Solve an `IkProblem` with solver `name` through qpsolvers."""
    return solve_with(QpsolversWorkspace(name, problem.n_joints, problem.n_equality_rows), problem)
