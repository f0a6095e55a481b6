"""The IK step's policy (paper eq. 14-20, end of sec. 3): HARD -> SOFT -> HOLD.

Per control step `IkSolver.solve` finds the joint step ``dq`` [rad] of the QP that
`nullspace_balance.ik.problem.build_ik_problem` describes:

    1/2 sum_i w_i^2 ||A_i dq - a_i||^2 + 1/2 damping ||dq||^2          (eq. 14, 15, 20)
    s.t.  J_main dq = dx_main                                           (eq. 16, 21)
          dq_min <= dq <= dq_max                                        (eq. 18)

With no conditions, A = I, a = 0, w = 1: the minimum-norm (pseudo-inverse) step of eq. 11 with
q0_dot = 0 (remark after eq. 18). If the equality is ill-conditioned (smallest singular value of
J_main below a threshold) or the solver fails or its result is not acceptable, the main task is
moved into the cost with a heavy weight (SOFT, "main task into the cost if ill-posed", end of
sec. 3):

    1/2 w_main^2 ||J_main dq - dx_main||^2 + 1/2 sum_i w_i^2 ||A_i dq - a_i||^2
        + 1/2 soft_damping ||dq||^2      s.t.  dq_min <= dq <= dq_max

and if that fails too, the step is dq = clip(0, dq_min, dq_max) (HOLD). `IkSolver.solve` never
raises and never returns NaN; the returned dq always lies inside the bounds. The QP matrices are
filled in place (`ProblemWorkspace`) and handed to a preallocated backend (`ik.backends`);
`IkSolver.problem` returns the same QP as an inspectable `IkProblem`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nullspace_balance.errors import IkInputError
from nullspace_balance.ik.backends import SOLVER_NAMES, available_solvers, make_workspace
from nullspace_balance.ik.linear import IkMode, IkStep, LinearCondition, check_problem_size
from nullspace_balance.ik.problem import IkProblem, ProblemWorkspace, build_ik_problem
from nullspace_balance.kernels import use_numba, warm_up

_FLOAT64 = np.dtype(np.float64)
_IW_QP_ITER = 53  # ik.kernels.IW_QP_ITER (that module imports numba)

__all__ = [
    "SOLVER_NAMES",
    "IkSolver",
    "IkSolverSettings",
    "available_solvers",
    "solve_step",
]


@dataclass(frozen=True)
class IkSolverSettings:
    """Settings of `IkSolver`.

    solver: one of `SOLVER_NAMES`.
    damping: [cost]/[rad^2] Tikhonov term of the HARD problem (keeps the Hessian positive definite).
    soft_main_task_weight: w_main of the SOFT problem (main task in the cost).
    soft_damping: [cost]/[rad^2] damping of the SOFT problem (replaces `damping` there).
    singular_value_threshold: smallest singular value of J_main below which the equality is treated
        as ill-conditioned and SOFT is used directly; 0 disables the check (saves about 7 us).
    equality_tolerance: max |J dq - dx| accepted for a HARD step [task unit].
    bound_tolerance: max bound violation [rad] accepted from the solver before it is clipped.
    """

    solver: str = "daqp"
    damping: float = 1e-6
    soft_main_task_weight: float = 1e3
    soft_damping: float = 1e-3
    singular_value_threshold: float = 1e-3
    equality_tolerance: float = 1e-9
    bound_tolerance: float = 1e-9
    kernels: str = "python"  # `[performance] kernels`: "python", "numba" or "auto"

    def __post_init__(self) -> None:
        use_numba(self.kernels)  # refuses an unknown mode (and "numba" without numba)
        if self.solver not in SOLVER_NAMES:
            raise IkInputError(
                f"IkSolverSettings.solver: unknown solver {self.solver!r}; "
                f"valid names: {', '.join(SOLVER_NAMES)}"
            )
        checks: tuple[tuple[str, float, bool], ...] = (
            ("damping", self.damping, False),
            ("soft_main_task_weight", self.soft_main_task_weight, True),
            ("soft_damping", self.soft_damping, True),
            ("singular_value_threshold", self.singular_value_threshold, False),
            ("equality_tolerance", self.equality_tolerance, True),
            ("bound_tolerance", self.bound_tolerance, False),
        )
        for field, value, strictly_positive in checks:
            try:
                x = float(value)
            except (TypeError, ValueError) as exc:
                raise IkInputError(f"IkSolverSettings.{field}: not a number ({value!r})") from exc
            bad = not math.isfinite(x) or (x <= 0.0 if strictly_positive else x < 0.0)
            if bad:
                relation = "> 0" if strictly_positive else ">= 0"
                raise IkInputError(
                    f"IkSolverSettings.{field}: must be finite and {relation}, got {value!r}"
                )


def _singular_values_function() -> Callable[[np.ndarray], tuple[np.ndarray, int]]:
    """LAPACK dgesdd without U, V (about half the cost of np.linalg.svd on a 5x7 matrix)."""
    from scipy.linalg import lapack

    dgesdd = lapack.dgesdd

    def singular_values(J: np.ndarray) -> tuple[np.ndarray, int]:
        _u, s, _vt, info = dgesdd(J, compute_uv=0)
        return s, int(info)

    return singular_values


def _well_conditioned_function(m: int, threshold: float) -> Callable[[np.ndarray], bool]:
    """A cheap sufficient test of ``sigma_min(J) >= threshold`` for an (m, n) J, m <= n.

    sigma_min(J)^2 is the smallest eigenvalue of J J^T, so the test holds iff
    J J^T - threshold^2 I is positive definite: one 5x5 Cholesky (LAPACK dpotrf, about a third of
    the cost of the singular values). Where it fails the caller computes the singular values and
    decides on them exactly as before; rounding can only matter for sigma_min within about 1e-9
    (relative) of the threshold.
    """
    from scipy.linalg import lapack

    dpotrf = lapack.dpotrf
    shift = np.eye(m) * (threshold * threshold)
    gram = np.empty((m, m))

    def well_conditioned(J: np.ndarray) -> bool:
        np.dot(J, J.T, out=gram)
        np.subtract(gram, shift, out=gram)
        _c, info = dpotrf(gram, lower=0, clean=0)
        return int(info) == 0

    return well_conditioned


def _bounds_or_none(
    dq_min_rad: object, dq_max_rad: object, n: int
) -> tuple[np.ndarray | None, np.ndarray | None]:
    try:
        lo = np.asarray(dq_min_rad, dtype=np.float64)
        hi = np.asarray(dq_max_rad, dtype=np.float64)
    except Exception:
        return None, None
    if lo.shape != (n,) or hi.shape != (n,):
        return None, None
    return lo, hi


def _first_bad(name: str, x: np.ndarray, allow_inf: bool) -> str | None:
    """Precise non-finite check, run only when the cheap sum test failed."""
    bad = np.isnan(x) if allow_inf else ~np.isfinite(x)
    if bad.any():
        return f"{name} contains {'NaN' if allow_inf else 'NaN or inf'}"
    return None


class IkSolver:
    """Preallocated solver of the paper's IK problem (eq. 14-20) for n joints and m main-task rows.

    Build once, call `solve` every control step. Not thread-safe (shared workspaces).
    """

    def __init__(
        self, n_joints: int, n_main_rows: int, settings: IkSolverSettings | None = None
    ) -> None:
        check_problem_size("IkSolver", n_joints, n_main_rows)
        self.settings = settings if settings is not None else IkSolverSettings()
        if not isinstance(self.settings, IkSolverSettings):
            raise IkInputError("IkSolver.settings: must be an IkSolverSettings")
        n = int(n_joints)
        m = int(n_main_rows)
        self.n_joints = n
        self.n_main_rows = m
        s = self.settings
        self._backend = make_workspace(s.solver, n, m)
        self._w2_main = float(s.soft_main_task_weight) ** 2
        self._soft_extra_damping = float(s.soft_damping) - float(s.damping)
        self._sv_threshold = float(s.singular_value_threshold)
        self._eq_tol = float(s.equality_tolerance)
        self._bound_tol_sq = float(s.bound_tolerance) ** 2
        self._qp = ProblemWorkspace(n, float(s.damping))
        self._r = np.empty(m)
        self._tmp = np.empty(n)
        self._J = np.empty((m, n))
        self._singular_values = _singular_values_function()
        self._well_conditioned = _well_conditioned_function(m, self._sv_threshold)
        # `[performance] kernels`: the prepared path's checks in numba (ik/kernels.py), or None
        self._kernels: tuple[Any, Any] | None = None
        self._direct: tuple[Any, ...] | None = None  # `_setup_direct`
        if use_numba(s.kernels):
            from nullspace_balance.ik import kernels

            self._kernels = (kernels.well_conditioned, kernels.clip_and_residual)
            self._gram = np.empty((m, m))
            self._sv_threshold_sq = self._sv_threshold * self._sv_threshold
            warm_up(kernels.well_conditioned, self._J, self._sv_threshold_sq, self._gram)
            v = self._tmp
            warm_up(kernels.clip_and_residual, v, v, v, self._J, self._r, v, self._bound_tol_sq)
            self._setup_direct()

    def _setup_direct(self) -> None:
        """The HARD solve in one kernel with daqp_quadprog called directly (`kernels.hard_direct`;
        daqp 0.11.0's structs, `backends.daqp.quadprog_c`), for the daqp backend."""
        from nullspace_balance.ik import kernels
        from nullspace_balance.ik.backends.daqp import (
            DaqpWorkspace,
            problem_words,
            quadprog_c,
            result_words,
        )

        assert kernels.IW_QP_ITER == _IW_QP_ITER
        backend = self._backend
        c = quadprog_c()
        if c is None or type(backend) is not DaqpWorkspace:
            return
        n, m = self.n_joints, self.n_main_rows
        bu, bl = backend.hard_bounds
        # H, f, A: the addresses of each call's arrays (the kernel writes them)
        problem = problem_words(np.empty((n, n)), np.empty(n), self._J, bu, bl, backend.hard_sense)
        problem[2:5] = 0
        x, lam = np.empty(n), np.empty(n + m)
        result = result_words(x, lam)
        work = np.zeros(27, dtype=np.int64)
        iw = np.zeros(kernels.IW_SIZE, dtype=np.int64)
        fw = np.zeros(kernels.FW_SIZE)
        iw[kernels.IW_GRAM] = self._gram.ctypes.data
        iw[kernels.IW_BU] = bu.ctypes.data
        iw[kernels.IW_BL] = bl.ctypes.data
        iw[kernels.IW_QP_FN] = c.function
        iw[kernels.IW_QP_PROBLEM] = problem.ctypes.data
        iw[kernels.IW_QP_SETTINGS] = c.settings.ctypes.data
        iw[kernels.IW_QP_WORK] = work.ctypes.data
        iw[kernels.IW_QP_RESULT] = result.ctypes.data
        iw[kernels.IW_QP_X] = x.ctypes.data
        fw[kernels.FW_SV_ON] = 1.0 if self._sv_threshold > 0.0 else 0.0
        fw[kernels.FW_SV_SQ] = self._sv_threshold_sq
        fw[kernels.FW_BOUND_TOL_SQ] = self._bound_tol_sq
        v = self._tmp
        H = np.empty((n, n))
        warm_up(kernels.hard_direct, self._J, self._r, H, v, v, v, v, iw, fw)
        # the kernel and everything its workspace points to (kept alive here)
        self._direct = (kernels.hard_direct, iw, fw, c, problem, x, lam, result, work)

    # ------------------------------------------------------------------------------------------
    def problem(
        self,
        J_main: np.ndarray,
        dx_main: np.ndarray,
        conditions: Sequence[LinearCondition],
        dq_min_rad: np.ndarray,
        dq_max_rad: np.ndarray,
        *,
        main_task_in_cost: bool = False,
    ) -> IkProblem:
        """The QP `solve` solves in HARD (or, with `main_task_in_cost`, in SOFT) mode, as data.

        Raises `IkInputError` on inputs `solve` would turn into HOLD."""
        s = self.settings
        main = LinearCondition(J_main, dx_main, s.soft_main_task_weight, "main_task")
        return build_ik_problem(
            main,
            conditions,
            dq_min_rad,
            dq_max_rad,
            damping=s.soft_damping if main_task_in_cost else s.damping,
            main_task_in_cost=main_task_in_cost,
        )

    def solve(
        self,
        J_main: np.ndarray,
        dx_main: np.ndarray,
        conditions: Sequence[LinearCondition],
        dq_min_rad: np.ndarray,
        dq_max_rad: np.ndarray,
    ) -> IkStep:
        """One IK step (eq. 14-20). J_main (m, n), dx_main (m,), bounds (n,) [rad].

        Never raises; a bad input (NaN, wrong shape) gives HOLD with `solver_status` naming it.
        """
        return self._policy(J_main, dx_main, conditions, None, dq_min_rad, dq_max_rad)

    def solve_cost(
        self,
        J_main: np.ndarray,
        dx_main: np.ndarray,
        H: np.ndarray,
        g: np.ndarray,
        dq_min_rad: np.ndarray,
        dq_max_rad: np.ndarray,
    ) -> IkStep:
        """`solve` with the cost of eq. 15/20 given as 1/2 dq'H dq + g'dq, H (n, n) positive
        definite, g (n,): for a caller that fills them in place (`ik.stepper`). H, g must already
        include the damping term (``ProblemWorkspace.fill`` does). Never raises."""
        return self._policy(J_main, dx_main, (), (H, g), dq_min_rad, dq_max_rad)

    def _policy(
        self,
        J_main: np.ndarray,
        dx_main: np.ndarray,
        conditions: Sequence[LinearCondition],
        cost: tuple[np.ndarray, np.ndarray] | None,
        dq_min_rad: np.ndarray,
        dq_max_rad: np.ndarray,
        *,
        fast: bool = True,
    ) -> IkStep:
        try:
            step = None
            if fast:
                step = self._solve_fast(J_main, dx_main, conditions, cost, dq_min_rad, dq_max_rad)
            if step is None:  # anything unusual: the checked path decides, naming the reason
                step = self._solve(J_main, dx_main, conditions, cost, dq_min_rad, dq_max_rad)
            return step
        except Exception as exc:  # last guard: the control loop must never see an exception
            reason = f"internal error ({type(exc).__name__}: {exc})"
            lo, hi = _bounds_or_none(dq_min_rad, dq_max_rad, self.n_joints)
            return self._hold(reason, None, None, lo, hi)

    def _solve_fast(
        self,
        J: np.ndarray,
        dx: np.ndarray,
        conditions: Sequence[LinearCondition],
        cost: tuple[np.ndarray, np.ndarray] | None,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> IkStep | None:
        """The usual step with no up-front checks: HARD with float64 inputs of the right shapes, or
        None, and then `_solve` runs every check in order. It returns a step only where `_solve`
        returns the same one: a non-finite input or solution makes a NaN-safe test below fail
        (NaN bounds or dq: the bound test; NaN or inf in J_main: the conditioning test or the
        residual; in dx_main: the residual)."""
        n = self.n_joints
        m = self.n_main_rows
        if (
            type(J) is not np.ndarray
            or type(dx) is not np.ndarray
            or type(lo) is not np.ndarray
            or type(hi) is not np.ndarray
            or J.dtype != _FLOAT64
            or dx.dtype != _FLOAT64
            or lo.dtype != _FLOAT64
            or hi.dtype != _FLOAT64
            or J.shape != (m, n)
            or dx.shape != (m,)
            or lo.shape != (n,)
            or hi.shape != (n,)
            or not J.flags.c_contiguous
        ):
            return None
        if cost is None:
            filled = self._qp.fill(conditions)
            if isinstance(filled, str):
                return None
            H, g = filled
        else:
            H, g = cost
        return self._solve_prepared(J, dx, H, g, lo, hi)

    def _solve_prepared(
        self,
        J: np.ndarray,
        dx: np.ndarray,
        H: np.ndarray,
        g: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> IkStep | None:
        """`_solve_fast` after its type and shape checks (float64 C-contiguous arrays)."""
        if self._kernels is not None:
            return self._solve_prepared_compiled(self._kernels, J, dx, H, g, lo, hi)
        if self._sv_threshold > 0.0 and not self._well_conditioned(J):
            return None
        if not J.flags.writeable:  # the solvers take writable buffers only
            np.copyto(self._J, J)
            J = self._J
        x, status, iterations = self._backend.solve_hard(H, g, J, dx, lo, hi)
        if x is None:
            return None
        dq = np.maximum(x, lo)
        np.minimum(dq, hi, out=dq)
        tmp = np.subtract(x, dq, out=self._tmp)
        if not np.vdot(tmp, tmp) <= self._bound_tol_sq:  # False for NaN
            return None
        r = np.dot(J, dq, out=self._r)
        r -= dx
        values = r.tolist()
        residual = max(map(abs, values))  # = max|r| (abs and max are exact)
        total = sum(values)
        if not residual <= self._eq_tol or total != total:  # max() skips NaN, sum() does not
            return None
        return IkStep.of(dq, IkMode.HARD, residual, status, iterations)

    def _solve_prepared_compiled(
        self,
        kernels: tuple[Any, Any],
        J: np.ndarray,
        dx: np.ndarray,
        H: np.ndarray,
        g: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> IkStep | None:
        """`_solve_prepared` with the conditioning test and the HARD checks in numba."""
        direct = self._direct
        n = self.n_joints
        if (
            direct is not None
            and type(H) is np.ndarray
            and type(g) is np.ndarray
            and H.dtype == _FLOAT64
            and g.dtype == _FLOAT64
            and H.shape == (n, n)
            and g.shape == (n,)
            and H.flags.c_contiguous
            and g.flags.c_contiguous
        ):  # the same in one call, daqp_quadprog called directly (it reads H, g as C arrays)
            if not J.flags.writeable:  # (daqp.solve takes writable buffers only)
                np.copyto(self._J, J)
                J = self._J
            dq = np.empty(n)
            iw = direct[1]
            residual = direct[0](J, dx, H, g, lo, hi, dq, iw, direct[2])
            if not 0.0 <= residual <= self._eq_tol:  # not conditioned, not optimal, violated
                return None
            return IkStep.of(dq, IkMode.HARD, residual, "daqp: optimal", int(iw[_IW_QP_ITER]))
        well_conditioned, clip_and_residual = kernels
        if self._sv_threshold > 0.0 and not well_conditioned(J, self._sv_threshold_sq, self._gram):
            return None
        if not J.flags.writeable:  # the solvers take writable buffers only
            np.copyto(self._J, J)
            J = self._J
        x, status, iterations = self._backend.solve_hard(H, g, J, dx, lo, hi)
        if x is None or type(x) is not np.ndarray or x.dtype != np.float64 or x.shape != lo.shape:
            return None
        dq = np.empty_like(x)
        residual = clip_and_residual(x, lo, hi, J, dx, dq, self._bound_tol_sq)
        if not 0.0 <= residual <= self._eq_tol:  # -1: bound violation; NaN: non-finite
            return None
        return IkStep.of(dq, IkMode.HARD, residual, status, iterations)

    def solve_prepared(
        self,
        J_main: np.ndarray,
        dx_main: np.ndarray,
        H: np.ndarray,
        g: np.ndarray,
        dq_min_rad: np.ndarray,
        dq_max_rad: np.ndarray,
    ) -> IkStep:
        """`solve_cost` for a caller's own preallocated float64 C-contiguous arrays of the right
        shapes (`ik.stepper`): their types and shapes are not checked again; their values are,
        as in `solve`. Never raises."""
        try:
            step = self._solve_prepared(J_main, dx_main, H, g, dq_min_rad, dq_max_rad)
        except Exception:
            step = None
        if step is None:  # the checked path decides, naming the reason
            return self._policy(J_main, dx_main, (), (H, g), dq_min_rad, dq_max_rad, fast=False)
        return step

    def solve_native(
        self,
        J_main: np.ndarray,
        dx_main: np.ndarray,
        H: np.ndarray,
        g: np.ndarray,
        dq_min_rad: np.ndarray,
        dq_max_rad: np.ndarray,
        conditioned: bool,
        bounds_written: bool,
        finish: Any,
        iw: np.ndarray,
        fw: np.ndarray,
    ) -> IkStep:
        """`solve_prepared` after `ik.kernels.native_rows` / `native_cost` (`ik.stepper`): they
        ran the conditioning test (`conditioned`) and, with `bounds_written`, wrote daqp's bound
        arrays; `finish` (`ik.kernels.native_finish`) clips and checks daqp's x on the workspaces
        `iw`, `fw`. The same step as `solve_prepared`: anything but an accepted HARD step goes
        through it. Never raises."""
        step = None
        if conditioned and self._direct is not None and self._kernels is not None:
            # daqp called directly (`_solve_prepared_compiled`: the same solve and checks)
            step = self._solve_prepared_compiled(
                self._kernels, J_main, dx_main, H, g, dq_min_rad, dq_max_rad
            )
        elif conditioned:
            try:
                backend = self._backend
                if bounds_written:
                    x, status, iterations = backend.solve_hard_written(H, g, J_main)  # type: ignore[attr-defined]
                else:
                    x, status, iterations = backend.solve_hard(
                        H, g, J_main, dx_main, dq_min_rad, dq_max_rad
                    )
                if type(x) is np.ndarray and x.dtype == _FLOAT64 and x.shape == dq_min_rad.shape:
                    dq = np.empty(self.n_joints)
                    residual = finish(x, dq, iw, fw)
                    if 0.0 <= residual <= self._eq_tol:  # -1: bound violation; NaN: non-finite
                        step = IkStep.of(dq, IkMode.HARD, residual, status, iterations)
            except Exception:
                step = None
        if step is None:
            return self.solve_prepared(J_main, dx_main, H, g, dq_min_rad, dq_max_rad)
        return step

    def _solve(
        self,
        J_main: np.ndarray,
        dx_main: np.ndarray,
        conditions: Sequence[LinearCondition],
        cost: tuple[np.ndarray, np.ndarray] | None,
        dq_min_rad: np.ndarray,
        dq_max_rad: np.ndarray,
    ) -> IkStep:
        n = self.n_joints
        m = self.n_main_rows
        J = np.ascontiguousarray(J_main, dtype=np.float64)
        dx = np.asarray(dx_main, dtype=np.float64)
        lo = np.asarray(dq_min_rad, dtype=np.float64)
        hi = np.asarray(dq_max_rad, dtype=np.float64)

        # --- input checks (cheap sums first; precise checks only when a sum is not finite) ---
        if J.shape != (m, n) or dx.shape != (m,) or lo.shape != (n,) or hi.shape != (n,):
            return self._hold(
                f"bad input shape: J_main {J.shape}, dx_main {dx.shape}, dq_min_rad {lo.shape}, "
                f"dq_max_rad {hi.shape}; expected ({m}, {n}), ({m},), ({n},), ({n},)",
                None, None, lo if lo.shape == (n,) else None, hi if hi.shape == (n,) else None,
            )  # fmt: skip
        isfinite = math.isfinite
        vdot = np.vdot  # x.x is NaN/inf iff x holds a NaN/inf (or overflows: precise check then)
        # one test for all four inputs in the usual case; the precise ones only if it fails
        if not isfinite(vdot(J, J) + vdot(dx, dx) + vdot(lo, lo) + vdot(hi, hi)):
            if not isfinite(vdot(J, J)):
                msg = _first_bad("J_main", J, allow_inf=False)
                if msg is not None:
                    return self._hold(msg, None, None, lo, hi)
            if not isfinite(vdot(dx, dx)):
                msg = _first_bad("dx_main", dx, allow_inf=False)
                if msg is not None:
                    return self._hold(msg, J, None, lo, hi)
            if not isfinite(vdot(lo, lo)):
                msg = _first_bad("dq_min_rad", lo, allow_inf=True)
                if msg is not None:
                    return self._hold(msg, J, dx, lo, hi)
            if not isfinite(vdot(hi, hi)):
                msg = _first_bad("dq_max_rad", hi, allow_inf=True)
                if msg is not None:
                    return self._hold(msg, J, dx, lo, hi)

        # --- cost of eq. 15/20, filled in place ---
        if cost is None:
            filled = self._qp.fill(conditions)
            if isinstance(filled, str):
                return self._hold(filled, J, dx, lo, hi)
            H, g = filled
        else:
            H, g = cost
            if H.shape != (n, n) or g.shape != (n,):
                return self._hold(
                    f"bad cost shape: H {H.shape}, g {g.shape}; expected ({n}, {n}), ({n},)",
                    J, dx, lo, hi,
                )  # fmt: skip

        # --- HARD: main task as equality (eq. 16), bounds (eq. 18) ---
        if self._sv_threshold > 0.0 and not self._well_conditioned(J):
            sv, info = self._singular_values(J)
            sigma_min = float(sv[-1]) if info == 0 else 0.0
            if sigma_min < self._sv_threshold:
                reason = f"J_main ill-conditioned (sigma_min {sigma_min:.3g})"
                return self._soft(reason, H, g, J, dx, lo, hi)
        if not J.flags.writeable:  # the solvers take writable buffers only
            np.copyto(self._J, J)
            J = self._J
        x, status, iterations = self._backend.solve_hard(H, g, J, dx, lo, hi)
        if x is None:
            return self._soft(f"hard failed: {status}", H, g, J, dx, lo, hi)
        if not isfinite(vdot(x, x)):
            return self._soft(f"hard failed: {status} but non-finite dq", H, g, J, dx, lo, hi)
        dq = np.minimum(np.maximum(x, lo), hi)
        tmp = np.subtract(x, dq, out=self._tmp)
        if vdot(tmp, tmp) > self._bound_tol_sq:  # ||.||_2 >= ||.||_inf: conservative
            violation = float(np.abs(tmp).max())
            return self._soft(f"hard bound violation {violation:.3g} rad", H, g, J, dx, lo, hi)
        r = np.dot(J, dq, out=self._r)
        r -= dx
        residual = float(np.abs(r, out=r).max())
        if residual > self._eq_tol:
            return self._soft(f"hard equality residual {residual:.3g}", H, g, J, dx, lo, hi)
        return IkStep(dq, IkMode.HARD, residual, status, iterations)

    # ------------------------------------------------------------------------------------------
    def _soft(
        self,
        reason: str,
        H: np.ndarray,
        g: np.ndarray,
        J: np.ndarray,
        dx: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> IkStep:
        """SOFT: + w_main^2 ||J dq - dx||^2 in the cost, damping -> soft_damping, bounds kept."""
        inverted = lo > hi
        if inverted.any():
            joints = np.flatnonzero(inverted).tolist()
            return self._hold(
                f"{reason}; dq_min_rad > dq_max_rad at joints {joints}", J, dx, lo, hi
            )
        Hs, gs = self._qp.soft(H, g, J, dx, self._w2_main, self._soft_extra_damping)
        x, status, iterations = self._backend.solve_soft(Hs, gs, lo, hi)
        if x is None or not math.isfinite(np.vdot(x, x)):
            what = status if x is None else f"{status} but non-finite dq"
            return self._hold(f"{reason}; soft failed: {what}", J, dx, lo, hi)
        dq = np.minimum(np.maximum(x, lo), hi)
        residual = float(np.abs(J @ dq - dx).max())
        return IkStep(dq, IkMode.SOFT, residual, f"{reason}; soft {status}", iterations)

    def _hold(
        self,
        reason: str,
        J: np.ndarray | None,
        dx: np.ndarray | None,
        lo: np.ndarray | None,
        hi: np.ndarray | None,
    ) -> IkStep:
        """dq = clip(0, dq_min, dq_max); 0 where a bound is NaN or dq_min > dq_max."""
        n = self.n_joints
        dq = np.zeros(n)
        if lo is not None and hi is not None:
            with np.errstate(invalid="ignore"):
                ok = lo <= hi  # False where NaN or inverted
                dq = np.where(ok, np.minimum(np.maximum(dq, lo), hi), 0.0)
        residual = math.inf
        if J is not None and dx is not None:
            with np.errstate(all="ignore"):
                value = float(np.abs(J @ dq - dx).max())
            if math.isfinite(value):
                residual = value
        return IkStep(dq, IkMode.HOLD, residual, f"hold: {reason}", None)


def solve_step(
    J_main: np.ndarray,
    dx_main: np.ndarray,
    conditions: Sequence[LinearCondition],
    dq_min_rad: np.ndarray,
    dq_max_rad: np.ndarray,
    settings: IkSolverSettings | None = None,
) -> IkStep:
    """Convenience one-shot `IkSolver(...).solve(...)` (eq. 14-20); builds the workspaces each call.

    Raises `IkInputError` only if J_main is not 2-D or the settings are invalid; after that it
    behaves like `IkSolver.solve` (never raises).
    """
    shape = np.shape(J_main)
    if len(shape) != 2 or shape[0] < 1 or shape[1] < shape[0]:
        raise IkInputError(
            f"solve_step: J_main must have shape (m, n) with 1 <= m <= n, got {shape}"
        )
    return IkSolver(int(shape[1]), int(shape[0]), settings).solve(
        J_main, dx_main, conditions, dq_min_rad, dq_max_rad
    )
