"""What every QP backend module provides (one backend a module, as in qpsolvers).

A backend module has a `workspace(n, m) -> Workspace` (preallocated for n joints and m equality rows;
raises `IkInputError` if its solver cannot be imported) and a `solve(problem) -> QpSolution |
QpFailure` for an `IkProblem`. A `Workspace` solves 1/2 x'Hx + g'x subject to C x = d (HARD) or
not (SOFT), and lb <= x <= ub; it returns (x or None, status, iterations) and never raises.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from nullspace_balance.ik.problem import IkProblem, QpFailure, QpSolution

__all__ = ["RawResult", "Workspace", "solve_with"]

RawResult = tuple[np.ndarray | None, str, int | None]
"""(x or None, status text, iterations or None) of one solve."""


class Workspace(Protocol):
    """A backend's preallocated solver for one problem size."""

    name: str

    def solve_hard(
        self,
        H: np.ndarray,
        g: np.ndarray,
        C: np.ndarray,
        d: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
    ) -> RawResult:
        """min 1/2 x'Hx + g'x  s.t.  C x = d, lb <= x <= ub."""
        ...

    def solve_soft(self, H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> RawResult:
        """min 1/2 x'Hx + g'x  s.t.  lb <= x <= ub."""
        ...


def solve_with(workspace: Workspace, problem: IkProblem) -> QpSolution | QpFailure:
    """Solve `problem` (with or without equality rows) with `workspace`.

    The solvers take writable buffers only, so the problem's read-only arrays are copied."""
    H, g, lb, ub = (np.array(x) for x in (problem.H, problem.g, problem.lb, problem.ub))
    if problem.n_equality_rows:
        C, d = np.array(problem.C), np.array(problem.d)
        x, status, iterations = workspace.solve_hard(H, g, C, d, lb, ub)
    else:
        x, status, iterations = workspace.solve_soft(H, g, lb, ub)
    if x is None:
        return QpFailure(status, iterations)
    return QpSolution(np.asarray(x, dtype=np.float64), status, iterations)
