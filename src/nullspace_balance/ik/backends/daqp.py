"""daqp (dual active-set, Arnstrom et al.) called directly on preallocated arrays.

Simple bounds go first in bupper/blower, then the equality rows with sense 5 (daqp's equality flag).
Calling it directly instead of through qpsolvers saves 25-55 us per solve (DESIGN.md sec. 8).
"""

from __future__ import annotations

from ctypes import c_int
from typing import Any

import numpy as np

from nullspace_balance.errors import IkInputError
from nullspace_balance.ik.backends.base import RawResult, solve_with
from nullspace_balance.ik.problem import IkProblem, QpFailure, QpSolution

NAME = "daqp"

EXITFLAGS: dict[int, str] = {
    1: "optimal",
    2: "soft optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "nonconvex",
    -6: "overdetermined initial active set",
}
"""daqp's exit flags and their meaning."""


def _module() -> Any:
    try:
        import daqp
    except ImportError as exc:
        raise IkInputError(f"solver 'daqp' is not importable ({exc})") from exc
    return daqp


class DaqpWorkspace:
    """daqp.solve on bound and sense arrays allocated once for n joints and m equality rows."""

    name = NAME

    def __init__(self, n: int, m: int) -> None:
        self._solve = _module().solve
        self._n = n
        self._m = m
        self._bu_hard = np.empty(n + m)
        self._bl_hard = np.empty(n + m)
        self._sense_hard = np.zeros(n + m, dtype=c_int)
        self._sense_hard[n:] = 5
        self._bu_soft = np.empty(n)
        self._bl_soft = np.empty(n)
        self._sense_soft = np.zeros(n, dtype=c_int)
        self._C_soft = np.zeros((0, n))

    def _run(self, H: np.ndarray, g: np.ndarray, C: np.ndarray, bu: np.ndarray,
             bl: np.ndarray, sense: np.ndarray) -> RawResult:  # fmt: skip
        try:
            x, _fval, exitflag, info = self._solve(H, g, C, bu, bl, sense)
        except Exception as exc:  # daqp raises on malformed input only; never let it escape
            return None, f"daqp: error ({exc})", None
        iterations = info.get("iterations") if isinstance(info, dict) else None
        if exitflag == 1:
            return x, "daqp: optimal", iterations
        text = EXITFLAGS.get(int(exitflag), "failed")
        return None, f"daqp: {text} (exitflag {exitflag})", iterations

    def solve_hard(
        self,
        H: np.ndarray,
        g: np.ndarray,
        C: np.ndarray,
        d: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
    ) -> RawResult:
        n = self._n
        if C.shape[0] != self._m:
            return None, f"daqp: {C.shape[0]} equality rows, workspace made for {self._m}", None
        bu = self._bu_hard
        bl = self._bl_hard
        bu[:n] = ub  # slice copies: cheaper than np.concatenate(..., out=) on these sizes
        bu[n:] = d
        bl[:n] = lb
        bl[n:] = d
        return self._run(H, g, C, bu, bl, self._sense_hard)

    def solve_hard_written(self, H: np.ndarray, g: np.ndarray, C: np.ndarray) -> RawResult:
        """`solve_hard` where the caller has written the bound arrays `hard_bounds` itself
        (bounds first, then the equality rows' d in both; `ik.kernels.native_rows`)."""
        return self._run(H, g, C, self._bu_hard, self._bl_hard, self._sense_hard)

    @property
    def hard_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(bupper, blower) of the HARD problem, (n + m,) each: [ub; d] and [lb; d]."""
        return self._bu_hard, self._bl_hard

    def solve_soft(self, H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> RawResult:
        self._bu_soft[:] = ub
        self._bl_soft[:] = lb
        return self._run(H, g, self._C_soft, self._bu_soft, self._bl_soft, self._sense_soft)


def workspace(n: int, m: int) -> DaqpWorkspace:
    """A daqp workspace for n joints and m equality rows (`IkInputError` if daqp is missing)."""
    return DaqpWorkspace(n, m)


def solve(problem: IkProblem) -> QpSolution | QpFailure:
    """Solve an `IkProblem` with daqp."""
    return solve_with(DaqpWorkspace(problem.n_joints, problem.n_equality_rows), problem)
