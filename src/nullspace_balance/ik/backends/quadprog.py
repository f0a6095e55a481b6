"""quadprog (Goldfarb-Idnani): min 1/2 x'Gx - a'x s.t. C'x >= b, the first meq rows equalities.

It needs a positive definite Hessian (the damping of eq. 14 provides it, DESIGN.md sec. 8).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nullspace_balance.errors import IkInputError
from nullspace_balance.ik.backends.base import RawResult, solve_with
from nullspace_balance.ik.problem import IkProblem, QpFailure, QpSolution

NAME = "quadprog"


def _module() -> Any:
    try:
        import quadprog
    except ImportError as exc:
        raise IkInputError(
            f"solver 'quadprog' is not importable ({exc}); install the 'solvers' extra"
        ) from exc
    return quadprog


class QuadprogWorkspace:
    """quadprog.solve_qp on constraint matrices allocated once for n joints, m equality rows."""

    name = NAME

    def __init__(self, n: int, m: int) -> None:
        self._solve_qp = _module().solve_qp
        self._n = n
        self._m = m
        eye = np.eye(n)
        self._C_hard = np.zeros((n, m + 2 * n))
        self._C_hard[:, m : m + n] = eye
        self._C_hard[:, m + n :] = -eye
        self._b_hard = np.empty(m + 2 * n)
        self._C_soft = np.ascontiguousarray(np.hstack([eye, -eye]))
        self._b_soft = np.empty(2 * n)
        self._a = np.empty(n)

    def _run(
        self, H: np.ndarray, g: np.ndarray, C: np.ndarray, b: np.ndarray, meq: int
    ) -> RawResult:
        np.negative(g, out=self._a)
        try:
            result = self._solve_qp(H, self._a, C, b, meq)
        except Exception as exc:  # ValueError: inconsistent constraints / not positive definite
            return None, f"quadprog: failed ({exc})", None
        return result[0], "quadprog: optimal", int(result[3][0])

    def solve_hard(
        self,
        H: np.ndarray,
        g: np.ndarray,
        C: np.ndarray,
        d: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
    ) -> RawResult:
        n, m = self._n, self._m
        if C.shape[0] != m:
            return None, f"quadprog: {C.shape[0]} equality rows, workspace made for {m}", None
        self._C_hard[:, :m] = C.T
        b = self._b_hard
        b[:m] = d
        b[m : m + n] = lb
        np.negative(ub, out=b[m + n :])
        return self._run(H, g, self._C_hard, b, m)

    def solve_soft(self, H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> RawResult:
        n = self._n
        b = self._b_soft
        b[:n] = lb
        np.negative(ub, out=b[n:])
        return self._run(H, g, self._C_soft, b, 0)


def workspace(n: int, m: int) -> QuadprogWorkspace:
    """A quadprog workspace for n joints and m equality rows (`IkInputError` if missing)."""
    return QuadprogWorkspace(n, m)


def solve(problem: IkProblem) -> QpSolution | QpFailure:
    """Solve an `IkProblem` with quadprog."""
    return solve_with(QuadprogWorkspace(problem.n_joints, problem.n_equality_rows), problem)
