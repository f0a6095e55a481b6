"""Incremental constrained least-squares IK (paper eq. 14-20), HARD -> SOFT -> HOLD fallback.

Per control step the solver finds the joint step ``dq`` [rad] minimising

    sum_i w_i^2 ||A_i dq - a_i||^2 + damping ||dq||^2                  (eq. 14, 15, 20)
    s.t.  J_main dq = dx_main                                           (eq. 16, 21)
          dq_min <= dq <= dq_max                                        (eq. 18)

With no conditions, A = I, a = 0, w = 1: the minimum-norm (pseudo-inverse) step of eq. 11 with
q0_dot = 0 (remark after eq. 18). If the equality is ill-conditioned (smallest singular value of
J_main below a threshold) or the solver fails or its result is not acceptable, the main task is
moved into the cost with a heavy weight (SOFT, "main task into the cost if ill-posed", end of
sec. 3):

    w_main^2 ||J_main dq - dx_main||^2 + sum_i w_i^2 ||A_i dq - a_i||^2 + soft_damping ||dq||^2
    s.t.  dq_min <= dq <= dq_max

and if that fails too, the step is dq = clip(0, dq_min, dq_max) (HOLD). `IkSolver.solve` never
raises and never returns NaN; the returned dq always lies inside the bounds.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from ctypes import c_int
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from nullspace_balance.ik.linear import IkInputError, IkMode, IkStep, LinearCondition

__all__ = [
    "SOLVER_NAMES",
    "IkSolver",
    "IkSolverSettings",
    "available_solvers",
    "solve_step",
]

SOLVER_NAMES: tuple[str, ...] = ("daqp", "quadprog", "proxsuite", "osqp")
"""Solver names `IkSolverSettings.solver` accepts ("proxsuite"/"osqp" go through qpsolvers)."""

_DAQP_EXITFLAGS: dict[int, str] = {
    1: "optimal",
    2: "soft optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "nonconvex",
    -6: "overdetermined initial active set",
}


def available_solvers() -> tuple[str, ...]:
    """Names from `SOLVER_NAMES` whose backend can be imported in this environment."""
    found: list[str] = []
    for name in SOLVER_NAMES:
        try:
            _make_backend(name, 1, 1)
        except IkInputError:
            continue
        found.append(name)
    return tuple(found)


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

    def __post_init__(self) -> None:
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


# --------------------------------------------------------------------------------------------------
# Backends: each solves the HARD (equality + bounds) and the SOFT (bounds only) QP
#   min 0.5 x' H x + f' x.  They return (x or None, status, iterations) and never raise.
# --------------------------------------------------------------------------------------------------

_SolveResult = tuple[np.ndarray | None, str, int | None]


class _Backend(Protocol):
    name: str

    def solve_hard(
        self,
        H: np.ndarray,
        f: np.ndarray,
        J: np.ndarray,
        dx: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> _SolveResult: ...

    def solve_soft(
        self, H: np.ndarray, f: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> _SolveResult: ...


class _DaqpBackend:
    """daqp called directly: simple bounds first in bupper/blower, then equality rows (sense 5)."""

    name = "daqp"

    def __init__(self, daqp_module: Any, n: int, m: int) -> None:
        self._solve = daqp_module.solve
        self._n = n
        self._bu_hard = np.empty(n + m)
        self._bl_hard = np.empty(n + m)
        self._sense_hard = np.zeros(n + m, dtype=c_int)
        self._sense_hard[n:] = 5
        self._bu_soft = np.empty(n)
        self._bl_soft = np.empty(n)
        self._sense_soft = np.zeros(n, dtype=c_int)
        self._A_soft = np.zeros((0, n))

    def _run(self, H: np.ndarray, f: np.ndarray, A: np.ndarray, bu: np.ndarray,
             bl: np.ndarray, sense: np.ndarray) -> _SolveResult:  # fmt: skip
        try:
            x, _fval, exitflag, info = self._solve(H, f, A, bu, bl, sense)
        except Exception as exc:  # daqp raises on malformed input only; never let it escape
            return None, f"daqp: error ({exc})", None
        iterations = info.get("iterations") if isinstance(info, dict) else None
        if exitflag == 1:
            return x, "daqp: optimal", iterations
        text = _DAQP_EXITFLAGS.get(int(exitflag), "failed")
        return None, f"daqp: {text} (exitflag {exitflag})", iterations

    def solve_hard(
        self,
        H: np.ndarray,
        f: np.ndarray,
        J: np.ndarray,
        dx: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> _SolveResult:
        n = self._n
        bu = self._bu_hard
        bl = self._bl_hard
        bu[:n] = hi  # slice copies: cheaper than np.concatenate(..., out=) on these sizes
        bu[n:] = dx
        bl[:n] = lo
        bl[n:] = dx
        return self._run(H, f, J, bu, bl, self._sense_hard)

    def solve_soft(
        self, H: np.ndarray, f: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> _SolveResult:
        self._bu_soft[:] = hi
        self._bl_soft[:] = lo
        return self._run(H, f, self._A_soft, self._bu_soft, self._bl_soft, self._sense_soft)


class _QuadprogBackend:
    """quadprog (Goldfarb-Idnani): min 0.5 x'Gx - a'x s.t. C'x >= b, first meq rows equalities."""

    name = "quadprog"

    def __init__(self, quadprog_module: Any, n: int, m: int) -> None:
        self._solve_qp = quadprog_module.solve_qp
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
        self, H: np.ndarray, f: np.ndarray, C: np.ndarray, b: np.ndarray, meq: int
    ) -> _SolveResult:
        np.negative(f, out=self._a)
        try:
            result = self._solve_qp(H, self._a, C, b, meq)
        except Exception as exc:  # ValueError: inconsistent constraints / not positive definite
            return None, f"quadprog: failed ({exc})", None
        return result[0], "quadprog: optimal", int(result[3][0])

    def solve_hard(
        self,
        H: np.ndarray,
        f: np.ndarray,
        J: np.ndarray,
        dx: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> _SolveResult:
        n, m = self._n, self._m
        self._C_hard[:, :m] = J.T
        b = self._b_hard
        b[:m] = dx
        b[m : m + n] = lo
        np.negative(hi, out=b[m + n :])
        return self._run(H, f, self._C_hard, b, m)

    def solve_soft(
        self, H: np.ndarray, f: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> _SolveResult:
        n = self._n
        b = self._b_soft
        b[:n] = lo
        np.negative(hi, out=b[n:])
        return self._run(H, f, self._C_soft, b, 0)


class _QpsolversBackend:
    """Any other solver through qpsolvers.solve_qp (slower: generic problem assembly)."""

    def __init__(self, qpsolvers_module: Any, name: str) -> None:
        self._solve_qp = qpsolvers_module.solve_qp
        self.name = name

    def _run(self, **kwargs: Any) -> _SolveResult:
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
        f: np.ndarray,
        J: np.ndarray,
        dx: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> _SolveResult:
        return self._run(P=H, q=f, A=J, b=dx, lb=lo, ub=hi)

    def solve_soft(
        self, H: np.ndarray, f: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> _SolveResult:
        return self._run(P=H, q=f, lb=lo, ub=hi)


def _make_backend(name: str, n: int, m: int) -> _Backend:
    if name not in SOLVER_NAMES:
        raise IkInputError(f"unknown solver {name!r}; valid names: {', '.join(SOLVER_NAMES)}")
    if name == "daqp":
        try:
            import daqp
        except ImportError as exc:
            raise IkInputError(f"solver 'daqp' is not importable ({exc})") from exc
        return _DaqpBackend(daqp, n, m)
    if name == "quadprog":
        try:
            import quadprog
        except ImportError as exc:
            raise IkInputError(
                f"solver 'quadprog' is not importable ({exc}); install the 'solvers' extra"
            ) from exc
        return _QuadprogBackend(quadprog, n, m)
    try:
        import qpsolvers
    except ImportError as exc:
        raise IkInputError(f"solver {name!r} needs qpsolvers, which is not importable") from exc
    if name not in qpsolvers.available_solvers:
        raise IkInputError(
            f"solver {name!r} is not installed; qpsolvers has: "
            f"{', '.join(sorted(qpsolvers.available_solvers)) or 'none'}"
        )
    return _QpsolversBackend(qpsolvers, name)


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
        if not isinstance(n_joints, int | np.integer) or n_joints < 1:
            raise IkInputError(f"IkSolver.n_joints: must be an int >= 1, got {n_joints!r}")
        if not isinstance(n_main_rows, int | np.integer) or not 1 <= n_main_rows <= n_joints:
            raise IkInputError(
                f"IkSolver.n_main_rows: must be an int in [1, n_joints={n_joints}], "
                f"got {n_main_rows!r}"
            )
        self.settings = settings if settings is not None else IkSolverSettings()
        if not isinstance(self.settings, IkSolverSettings):
            raise IkInputError("IkSolver.settings: must be an IkSolverSettings")
        n = int(n_joints)
        m = int(n_main_rows)
        self.n_joints = n
        self.n_main_rows = m
        self._backend: _Backend = _make_backend(self.settings.solver, n, m)
        s = self.settings
        self._damping = float(s.damping)
        self._w2_main = float(s.soft_main_task_weight) ** 2
        self._soft_extra_damping = float(s.soft_damping) - float(s.damping)
        self._sv_threshold = float(s.singular_value_threshold)
        self._eq_tol = float(s.equality_tolerance)
        self._bound_tol_sq = float(s.bound_tolerance) ** 2
        # workspaces
        self._diag = np.arange(n) * (n + 1)  # flat indices of the diagonal
        self._H = np.empty((n, n))
        self._f = np.empty(n)
        self._H_empty = np.eye(n) * (1.0 + self._damping)  # A = I, a = 0, w = 1
        self._f_empty = np.zeros(n)
        self._H_soft = np.empty((n, n))
        self._f_soft = np.empty(n)
        self._JtJ = np.empty((n, n))
        self._Jtdx = np.empty(n)
        self._W = np.empty((0, n))  # [sqrt(damping) I; w_1 A_1; ...; w_l A_l] (eq. 20)
        self._Wa = np.empty(0)  # [0; -w_1 a_1; ...; -w_l a_l]
        self._allocate_stack(4 * n)
        self._r = np.empty(m)
        self._singular_values = _singular_values_function()
        self._well_conditioned = _well_conditioned_function(m, self._sv_threshold)
        # the condition stacked in each slot of `_W` last step: an unchanged (immutable)
        # condition object, e.g. MinimumNorm's, need not be written again
        self._stacked: list[tuple[LinearCondition, int]] = []
        self._tmp = np.empty(n)

    def _allocate_stack(self, rows: int) -> None:
        n = self.n_joints
        self._stacked = []
        self._W = np.zeros((rows, n))
        self._W.flat[: n * n : n + 1] = math.sqrt(self._damping)
        self._Wa = np.zeros(rows)

    # ------------------------------------------------------------------------------------------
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
        try:
            return self._solve(J_main, dx_main, conditions, dq_min_rad, dq_max_rad)
        except Exception as exc:  # last guard: the control loop must never see an exception
            reason = f"internal error ({type(exc).__name__}: {exc})"
            lo, hi = _bounds_or_none(dq_min_rad, dq_max_rad, self.n_joints)
            return self._hold(reason, None, None, lo, hi)

    def _solve(
        self,
        J_main: np.ndarray,
        dx_main: np.ndarray,
        conditions: Sequence[LinearCondition],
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

        # --- cost of eq. 15/20: H = sum w_i^2 A_i'A_i + damping I, f = -sum w_i^2 A_i'a_i ---
        if len(conditions) == 0:
            H = self._H_empty
            f = self._f_empty
        else:
            total = 0
            for c in conditions:
                shape = c.A.shape
                if shape[1] != n:
                    return self._hold(
                        f"condition {c.name!r} has {shape[1]} columns, expected {n}", J, dx, lo, hi
                    )
                total += shape[0]
            rows = n + total  # the first n rows hold sqrt(damping) I (damping term of eq. 14)
            if rows > self._W.shape[0]:
                self._allocate_stack(rows)
            W = self._W[:rows]
            Wa = self._Wa[:rows]
            r0 = n
            multiply = np.multiply
            stacked = self._stacked
            for i, c in enumerate(conditions):
                r1 = r0 + c.A.shape[0]
                if i < len(stacked):
                    if stacked[i][0] is c and stacked[i][1] == r0:
                        r0 = r1
                        continue  # the same frozen condition with read-only arrays: rows as is
                    stacked[i] = (c, r0)
                else:
                    stacked.append((c, r0))
                w = c.weight
                multiply(c.A, w, out=W[r0:r1])
                multiply(c.a, -w, out=Wa[r0:r1])  # -w a: gives f = -sum w^2 A'a directly
                r0 = r1
            H = self._H
            f = self._f
            np.dot(W.T, W, out=H)
            np.dot(Wa, W, out=f)

        # --- HARD: main task as equality (eq. 16), bounds (eq. 18) ---
        reason: str
        if self._sv_threshold > 0.0 and not self._well_conditioned(J):
            sv, info = self._singular_values(J)
            sigma_min = float(sv[-1]) if info == 0 else 0.0
            if sigma_min < self._sv_threshold:
                reason = f"J_main ill-conditioned (sigma_min {sigma_min:.3g})"
                return self._soft(reason, H, f, J, dx, lo, hi)
        x, status, iterations = self._backend.solve_hard(H, f, J, dx, lo, hi)
        if x is None:
            return self._soft(f"hard failed: {status}", H, f, J, dx, lo, hi)
        if not isfinite(vdot(x, x)):
            return self._soft(f"hard failed: {status} but non-finite dq", H, f, J, dx, lo, hi)
        dq = np.minimum(np.maximum(x, lo), hi)
        tmp = np.subtract(x, dq, out=self._tmp)
        if vdot(tmp, tmp) > self._bound_tol_sq:  # ||.||_2 >= ||.||_inf: conservative
            violation = float(np.abs(tmp).max())
            return self._soft(f"hard bound violation {violation:.3g} rad", H, f, J, dx, lo, hi)
        r = np.dot(J, dq, out=self._r)
        r -= dx
        residual = float(np.abs(r, out=r).max())
        if residual > self._eq_tol:
            return self._soft(f"hard equality residual {residual:.3g}", H, f, J, dx, lo, hi)
        return IkStep(dq, IkMode.HARD, residual, status, iterations)

    # ------------------------------------------------------------------------------------------
    def _soft(
        self,
        reason: str,
        H: np.ndarray,
        f: np.ndarray,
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
        Hs = self._H_soft
        fs = self._f_soft
        np.dot(J.T, J, out=self._JtJ)
        np.multiply(self._JtJ, self._w2_main, out=Hs)
        Hs += H
        Hs.flat[self._diag] += self._soft_extra_damping
        np.dot(dx, J, out=self._Jtdx)
        np.multiply(self._Jtdx, -self._w2_main, out=fs)
        fs += f
        x, status, iterations = self._backend.solve_soft(Hs, fs, lo, hi)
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
