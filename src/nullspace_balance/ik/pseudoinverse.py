"""The classic baseline of eq. 11: damped pseudo-inverse of the main task + nullspace projection.

    dq = J^+ dx + (I - J^+ J) dq0                                             (eq. 11, T_a dq/dt)

with J = J_main (5 rows, eq. 21), dx = dx_main (eq. 17/22) and, from one SVD J = U S V',

    J^+ = V diag(s / (s^2 + lambda^2)) U'     (damped least squares; lambda = 0: numpy's pinv)
    N   = I - V_r V_r'                         (V_r: singular vectors with s > rank tolerance)

N is the exact projector onto the nullspace of J (J N = 0 up to rounding, also when lambda > 0).
dq0 is the subtasks' combined least-squares step: the minimiser of the QP's own cost (eq. 15/20,
damping included) without the main task and without bounds, dq0 = -H^{-1} g. No bound enters the
solve (that is the point of the baseline): the step is clipped to the eq. 18 bounds afterwards, and
every clipped step says so (`CLIPPED_STATUS`, `PseudoInverseSolver.clipped_steps`).

Modes: HARD, the step was not clipped (the main task is met up to lambda's bias); SOFT, the step was
clipped (the main task was traded against the bounds without the solver knowing); HOLD, an input was
not finite or of the wrong shape (dq = clip(0, bounds)). With H = c I (only A = I subtasks, e.g.
minimum norm, touch, joint-limit gradient) and no bound active, the step equals the QP's (remark
after eq. 18); otherwise the QP minimises the subtask cost inside the nullspace, eq. 11 does not.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from nullspace_balance.errors import IkInputError
from nullspace_balance.ik.linear import (
    IkMode,
    IkStep,
    LinearCondition,
    check_problem_size,
    hold_step,
)
from nullspace_balance.ik.problem import ProblemWorkspace
from nullspace_balance.ik.solve import IkSolverSettings

__all__ = [
    "CLIPPED_STATUS",
    "PseudoInverseSolver",
    "damped_pseudoinverse",
    "nullspace_projector",
    "pseudoinverse_step",
]

CLIPPED_STATUS = "pseudoinverse: clipped"
"""Prefix of `IkStep.solver_status` for a step clipped to the eq. 18 bounds after the fact."""
RANK_TOLERANCE = 1e-10
"""Singular values of J_main below this (relative to the largest) span no main-task direction."""


def _svd(J: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    U, s, Vt = np.linalg.svd(J, full_matrices=True)
    return U, s, Vt


def _rank(s: np.ndarray) -> int:
    if s.size == 0 or s[0] <= 0.0:
        return 0
    return int(np.count_nonzero(s > RANK_TOLERANCE * s[0]))


def damped_pseudoinverse(J: np.ndarray, damping: float) -> np.ndarray:
    """J^+ = V diag(s / (s^2 + damping)) U' (n, m); damping = lambda^2 >= 0 (0: Moore-Penrose)."""
    U, s, Vt = _svd(np.asarray(J, dtype=np.float64))
    m = s.size
    r = _rank(s)
    inv = np.zeros(m)
    inv[:r] = s[:r] / (s[:r] ** 2 + damping)
    return Vt[:m].T @ (inv[:, None] * U.T)


def nullspace_projector(J: np.ndarray) -> np.ndarray:
    """N = I - V_r V_r' (n, n): the orthogonal projector onto the nullspace of J (eq. 11)."""
    J = np.asarray(J, dtype=np.float64)
    _U, s, Vt = _svd(J)
    Vr = Vt[: _rank(s)]
    return np.eye(J.shape[1]) - Vr.T @ Vr


def pseudoinverse_step(
    J: np.ndarray, dx: np.ndarray, dq0: np.ndarray, damping: float
) -> np.ndarray:
    """Eq. 11 without bounds: J^+ dx + N dq0 [rad] (J (m, n), dx (m,), dq0 (n,), damping lambda^2)."""
    J = np.asarray(J, dtype=np.float64)
    U, s, Vt = _svd(J)
    m = s.size
    r = _rank(s)
    inv = np.zeros(m)
    inv[:r] = s[:r] / (s[:r] ** 2 + damping)
    Vm = Vt[:m]
    Vr = Vt[:r]
    dq0 = np.asarray(dq0, dtype=np.float64)
    return Vm.T @ (inv * (U.T @ dx)) + (dq0 - Vr.T @ (Vr @ dq0))


class PseudoInverseSolver:
    """Eq. 11 behind the interface of `IkSolver` (`solve`, `solve_prepared`, `solve_cost`).

    `settings.damping` is the damping of the subtask cost (as in the QP); `pinv_damping` is
    lambda^2 of J^+. Counts `clipped_steps` (steps changed by the clip) and, per joint,
    `clipped_joint_steps`. Never raises from a solve; not thread-safe.
    """

    def __init__(
        self,
        n_joints: int,
        n_main_rows: int,
        settings: IkSolverSettings | None = None,
        pinv_damping: float = 1e-6,
    ) -> None:
        check_problem_size("PseudoInverseSolver", n_joints, n_main_rows)
        pinv_damping = float(pinv_damping)
        if not (math.isfinite(pinv_damping) and pinv_damping >= 0.0):
            raise IkInputError(
                f"PseudoInverseSolver.pinv_damping: must be finite and >= 0, got {pinv_damping!r}"
            )
        self.settings = settings if settings is not None else IkSolverSettings()
        self.n_joints = int(n_joints)
        self.n_main_rows = int(n_main_rows)
        self.pinv_damping = pinv_damping
        self._qp = ProblemWorkspace(self.n_joints, float(self.settings.damping))
        self.clipped_steps = 0
        self.clipped_joint_steps = np.zeros(self.n_joints, dtype=np.int64)

    def solve(
        self,
        J_main: np.ndarray,
        dx_main: np.ndarray,
        conditions: Sequence[LinearCondition],
        dq_min_rad: np.ndarray,
        dq_max_rad: np.ndarray,
    ) -> IkStep:
        """Eq. 11 with dq0 the least-squares step of `conditions` (eq. 15/20), then the clip."""
        try:
            filled = self._qp.fill(conditions)
        except Exception as exc:  # the control loop never sees an exception
            filled = f"internal error ({type(exc).__name__}: {exc})"
        if isinstance(filled, str):
            return self._hold(filled, dq_min_rad, dq_max_rad)
        H, g = filled
        return self.solve_prepared(J_main, dx_main, H, g, dq_min_rad, dq_max_rad)

    def solve_cost(
        self,
        J_main: np.ndarray,
        dx_main: np.ndarray,
        H: np.ndarray,
        g: np.ndarray,
        dq_min_rad: np.ndarray,
        dq_max_rad: np.ndarray,
    ) -> IkStep:
        """`solve` with the cost given as 1/2 dq'H dq + g'dq (damping included)."""
        return self.solve_prepared(J_main, dx_main, H, g, dq_min_rad, dq_max_rad)

    def solve_prepared(
        self,
        J_main: np.ndarray,
        dx_main: np.ndarray,
        H: np.ndarray,
        g: np.ndarray,
        dq_min_rad: np.ndarray,
        dq_max_rad: np.ndarray,
    ) -> IkStep:
        """One eq. 11 step from the cost (H, g); never raises."""
        try:
            return self._step(J_main, dx_main, H, g, dq_min_rad, dq_max_rad)
        except Exception as exc:  # last guard
            return self._hold(
                f"internal error ({type(exc).__name__}: {exc})", dq_min_rad, dq_max_rad
            )

    def _step(
        self,
        J_main: np.ndarray,
        dx_main: np.ndarray,
        H: np.ndarray,
        g: np.ndarray,
        dq_min_rad: np.ndarray,
        dq_max_rad: np.ndarray,
    ) -> IkStep:
        n, m = self.n_joints, self.n_main_rows
        J = np.asarray(J_main, dtype=np.float64)
        dx = np.asarray(dx_main, dtype=np.float64)
        lo = np.asarray(dq_min_rad, dtype=np.float64)
        hi = np.asarray(dq_max_rad, dtype=np.float64)
        if J.shape != (m, n) or dx.shape != (m,) or lo.shape != (n,) or hi.shape != (n,):
            return self._hold(
                f"bad input shape: J_main {J.shape}, dx_main {dx.shape}, bounds {lo.shape}, "
                f"{hi.shape}; expected ({m}, {n}), ({m},), ({n},), ({n},)",
                lo, hi,
            )  # fmt: skip
        for name, x in (("J_main", J), ("dx_main", dx), ("H", H), ("g", g)):
            if not np.isfinite(x).all():
                return self._hold(f"{name} contains NaN or inf", lo, hi)
        if np.isnan(lo).any() or np.isnan(hi).any() or (lo > hi).any():
            return self._hold("dq bounds contain NaN or dq_min_rad > dq_max_rad", lo, hi)
        dq0 = -np.linalg.solve(H, g)  # the subtasks' least-squares step (eq. 15/20), no bounds
        free = pseudoinverse_step(J, dx, dq0, self.pinv_damping)
        dq = np.minimum(np.maximum(free, lo), hi)  # joint limits only by clipping, after the fact
        clipped = np.abs(free - dq) > self.settings.bound_tolerance
        residual = float(np.abs(J @ dq - dx).max())
        if clipped.any():
            self.clipped_steps += 1
            self.clipped_joint_steps += clipped
            joints = (np.flatnonzero(clipped) + 1).tolist()
            status = f"{CLIPPED_STATUS} at joints {joints}"
            return IkStep(dq, IkMode.SOFT, residual, status, None)
        return IkStep(dq, IkMode.HARD, residual, "pseudoinverse: free", None)

    def _hold(self, reason: str, lo: object, hi: object) -> IkStep:
        return hold_step(self.n_joints, reason, lo, hi)
