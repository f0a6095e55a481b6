"""Strict task priorities: the subtask levels solved in sequence (hierarchical least squares).

Level 0 is the main task (eq. 16, 21) with the joint-step bounds (eq. 18). Level k >= 1 minimises
its own weighted least-squares cost (eq. 15/20 over the level's conditions) among the steps that
keep every higher level at its optimum:

    min_z  1/2 ||A_k (dq_{k-1} + Z z) - a_k||^2 + 1/2 damping ||z||^2
    s.t.   dq_min - dq_{k-1} <= Z z <= dq_max - dq_{k-1}

where the columns of Z (orthonormal) span the steps that change no higher level's rows
(J_main Z = 0, A_j Z = 0 for j < k); then dq_k = dq_{k-1} + Z z and Z <- Z null(A_k Z). Each
level's optimum is thereby kept as an equality for the lower ones (the standard scheme, Kanoun et
al. 2011, as a sequence of small QPs with daqp), so no lower level can degrade a higher one; the
bounds hold at every level. Level 0 follows the same HARD -> SOFT -> HOLD policy as `IkSolver`:
HARD, the main task as an equality (min damping ||dq||^2 s.t. J dq = dx and the bounds); SOFT if
J_main is ill-conditioned or that QP fails, the main task's own bounded least squares
(soft_damping) kept as the level-0 optimum; HOLD if that fails too or an input is invalid. A level
whose QP fails is left out (its step is zero), the levels above stay as they were.

Levels of the stack (`priority_level`), highest first:
    0  height hold: the coordinate eq. 21 frees (z); it completes the main task (the rod is
       balanced at a fixed height), so no subtask may move the flange height;
    1  collision avoidance (eq. 26-28): safety before anything the user asks for;
    2  the user's subtasks (command eq. 23-24, touch eq. 25, any other subtask), weighted together;
    3  regularisation: minimum norm (eq. 19 remark) and the joint-limit gradient (eq. 19).
(With the avoidance above the height hold, `avoid` measured a 66 mm height drift: the avoidance
took the height as its second degree of freedom.)
"""

from __future__ import annotations

from collections.abc import Sequence
from ctypes import c_int
from dataclasses import dataclass

import numpy as np

from nullspace_balance.ik.backends import make_workspace
from nullspace_balance.ik.bounds import JointStepBounds
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.linear import (
    IkMode,
    IkStep,
    LinearCondition,
    check_problem_size,
    hold_step,
)
from nullspace_balance.ik.main_task import MainTask
from nullspace_balance.ik.solve import IkSolverSettings
from nullspace_balance.ik.stepper import BoundsFunction, IkStepper, ObstaclesFunction
from nullspace_balance.ik.subtasks import (
    CollisionAvoidance,
    HeightHold,
    JointLimitAvoidance,
    MinimumNorm,
    Subtask,
)
from nullspace_balance.robot import SensorFrame

__all__ = [
    "LEVEL_AVOIDANCE",
    "LEVEL_FREE_COORDINATE",
    "LEVEL_REGULARISATION",
    "LEVEL_USER",
    "HierarchyStep",
    "StrictHierarchySolver",
    "StrictIkStepper",
    "priority_level",
]

LEVEL_FREE_COORDINATE = 0
LEVEL_AVOIDANCE = 1
LEVEL_USER = 2
LEVEL_REGULARISATION = 3
RANK_TOLERANCE = 1e-9
"""Singular values of A_k Z below this (relative to the largest, or absolutely) fix no direction."""


def priority_level(subtask: object) -> int:
    """The strict level of a subtask of `controller.stack` (see the module text); wrappers
    (`YieldToAvoidance`, `PausedWhileDeviceActive`) take their inner subtask's level; a subtask
    may set its own with an int attribute `priority_level`."""
    inner = subtask
    while True:
        explicit = getattr(type(inner), "priority_level", None)
        if isinstance(explicit, int):
            return explicit
        nested = inner.__dict__.get("inner") if hasattr(inner, "__dict__") else None
        if nested is None:
            break
        inner = nested
    if isinstance(inner, CollisionAvoidance):
        return LEVEL_AVOIDANCE
    if isinstance(inner, HeightHold):
        return LEVEL_FREE_COORDINATE
    if isinstance(inner, MinimumNorm | JointLimitAvoidance):
        return LEVEL_REGULARISATION
    return LEVEL_USER


@dataclass(frozen=True, eq=False)
class HierarchyStep:
    """The strict step and what each level achieved: `level_residuals[k]` is ||A_k dq - a_k|| of
    the k-th non-empty subtask level (weighted rows), `level_dims[k]` the dimension of the freedom
    left to it (columns of Z)."""

    step: IkStep
    level_residuals: tuple[float, ...]
    level_dims: tuple[int, ...]


def _nullspace(M: np.ndarray) -> np.ndarray:
    """Orthonormal basis (columns) of the nullspace of M (k, r)."""
    r = M.shape[1]
    if M.shape[0] == 0:
        return np.eye(r)
    _U, s, Vt = np.linalg.svd(M, full_matrices=True)
    rank = int(np.count_nonzero(s > RANK_TOLERANCE * max(1.0, float(s[0]) if s.size else 0.0)))
    return Vt[rank:].T


class StrictHierarchySolver:
    """Hierarchical least squares over priority levels (see the module text); daqp per level."""

    def __init__(
        self, n_joints: int, n_main_rows: int, settings: IkSolverSettings | None = None
    ) -> None:
        check_problem_size("StrictHierarchySolver", n_joints, n_main_rows)
        self.settings = settings if settings is not None else IkSolverSettings()
        self.n_joints = int(n_joints)
        self.n_main_rows = int(n_main_rows)
        self._main = make_workspace(self.settings.solver, self.n_joints, self.n_main_rows)
        import daqp

        self._daqp_solve = daqp.solve
        self._sense = np.zeros(self.n_joints, dtype=c_int)

    # ------------------------------------------------------------------------------------------
    def solve(
        self,
        J_main: np.ndarray,
        dx_main: np.ndarray,
        conditions: Sequence[LinearCondition],
        dq_min_rad: np.ndarray,
        dq_max_rad: np.ndarray,
    ) -> IkStep:
        """All `conditions` as one level (then strict = weighted up to the main task's handling)."""
        return self.solve_levels(J_main, dx_main, [list(conditions)], dq_min_rad, dq_max_rad).step

    def solve_levels(
        self,
        J_main: np.ndarray,
        dx_main: np.ndarray,
        levels: Sequence[Sequence[LinearCondition]],
        dq_min_rad: np.ndarray,
        dq_max_rad: np.ndarray,
    ) -> HierarchyStep:
        """The strict step for `levels` (highest first; empty levels are skipped). Never raises."""
        try:
            return self._solve(J_main, dx_main, levels, dq_min_rad, dq_max_rad)
        except Exception as exc:  # the control loop must never see an exception
            return HierarchyStep(
                self._hold(f"internal error ({type(exc).__name__}: {exc})", dq_min_rad, dq_max_rad),
                (), (),
            )  # fmt: skip

    def _solve(
        self,
        J_main: np.ndarray,
        dx_main: np.ndarray,
        levels: Sequence[Sequence[LinearCondition]],
        dq_min_rad: np.ndarray,
        dq_max_rad: np.ndarray,
    ) -> HierarchyStep:
        n, m = self.n_joints, self.n_main_rows
        s = self.settings
        J = np.ascontiguousarray(J_main, dtype=np.float64)
        dx = np.array(dx_main, dtype=np.float64)
        lo = np.array(dq_min_rad, dtype=np.float64)
        hi = np.array(dq_max_rad, dtype=np.float64)
        if J.shape != (m, n) or dx.shape != (m,) or lo.shape != (n,) or hi.shape != (n,):
            reason = (
                f"bad input shape: J_main {J.shape}, dx_main {dx.shape}, bounds {lo.shape}, "
                f"{hi.shape}; expected ({m}, {n}), ({m},), ({n},), ({n},)"
            )
            return HierarchyStep(self._hold(reason, lo, hi), (), ())
        for name, arr in (("J_main", J), ("dx_main", dx)):
            if not np.isfinite(arr).all():
                return HierarchyStep(self._hold(f"{name} contains NaN or inf", lo, hi), (), ())
        if np.isnan(lo).any() or np.isnan(hi).any() or (lo > hi).any():
            reason = "dq bounds contain NaN or dq_min_rad > dq_max_rad"
            return HierarchyStep(self._hold(reason, lo, hi), (), ())
        stacked: list[tuple[np.ndarray, np.ndarray]] = []
        for level in levels:
            rows = [c for c in level if c.weight > 0.0]
            if not rows:
                continue
            for c in rows:
                if c.n_joints != n:
                    reason = f"condition {c.name!r} has {c.n_joints} columns, expected {n}"
                    return HierarchyStep(self._hold(reason, lo, hi), (), ())
            A = np.vstack([c.weight * c.A for c in rows])
            a = np.concatenate([c.weight * c.a for c in rows])
            stacked.append((A, a))

        # --- level 0: the main task (HARD -> SOFT -> HOLD) ---
        mode = IkMode.HARD
        status = "strict"
        U, sv, Vt = np.linalg.svd(J, full_matrices=True)
        sigma_min = float(sv[-1])
        x: np.ndarray | None = None
        if sigma_min >= s.singular_value_threshold:
            # without bounds the level-0 QP's optimum is J^+ dx (minimum norm); daqp only if a
            # bound is active
            x = Vt[:m].T @ ((U.T @ dx) / sv)
            if not ((x >= lo).all() and (x <= hi).all()):
                x, st, _it = self._main.solve_hard(
                    float(s.damping) * np.eye(n), np.zeros(n), J.copy(), dx.copy(), lo.copy(),
                    hi.copy(),
                )  # fmt: skip
                reason = f"hard failed: {st}"
            if x is not None and np.isfinite(x).all():
                r = float(np.abs(J @ x - dx).max())
                if r > s.equality_tolerance:
                    x, reason = None, f"hard equality residual {r:.3g}"
        else:
            reason = f"J_main ill-conditioned (sigma_min {sigma_min:.3g})"
        if x is None or not np.isfinite(x).all():
            mode = IkMode.SOFT
            H = J.T @ J + float(s.soft_damping) * np.eye(n)
            x, st, _it = self._main.solve_soft(H, -(J.T @ dx), lo.copy(), hi.copy())
            if x is None or not np.isfinite(x).all():
                return HierarchyStep(self._hold(f"{reason}; soft failed: {st}", lo, hi), (), ())
            status = f"{reason}; strict soft"
        dq = np.minimum(np.maximum(np.asarray(x, dtype=np.float64), lo), hi)
        rank = int(np.count_nonzero(sv > RANK_TOLERANCE * max(1.0, float(sv[0]))))
        Z = Vt[rank:].T  # the nullspace of J_main (the same SVD)

        # --- levels 1..: each in the freedom the higher ones left ---
        residuals: list[float] = []
        dims: list[int] = []
        damping = float(s.damping)
        for A, a in stacked:
            r = Z.shape[1]
            dims.append(r)
            if r > 0:
                AZ = A @ Z
                e = a - A @ dq
                Hz = AZ.T @ AZ + damping * np.eye(r)
                gz = -(AZ.T @ e)
                z: np.ndarray | None = np.linalg.solve(Hz, -gz)  # the optimum without bounds ...
                step = Z @ np.asarray(z)
                if not ((step >= lo - dq).all() and (step <= hi - dq).all()):
                    z = self._level_qp(Hz, gz, Z, lo - dq, hi - dq)  # ... or with them (daqp)
                if z is not None:
                    dq = np.minimum(np.maximum(dq + Z @ z, lo), hi)
                    Z = Z @ _nullspace(AZ)
                else:
                    status += f"; level {len(dims)} failed"
            residuals.append(float(np.linalg.norm(A @ dq - a)))
        residual = float(np.abs(J @ dq - dx).max())
        return HierarchyStep(
            IkStep(dq, mode, residual, status, None), tuple(residuals), tuple(dims)
        )

    def _level_qp(
        self, H: np.ndarray, g: np.ndarray, Z: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> np.ndarray | None:
        """min 1/2 z'Hz + g'z s.t. lower <= Z z <= upper (daqp, n general rows, no simple bounds)."""
        lower = np.minimum(lower, 0.0)  # z = 0 is feasible: dq lies inside the bounds
        upper = np.maximum(upper, 0.0)
        try:
            z, _f, exitflag, _info = self._daqp_solve(
                np.ascontiguousarray(H), np.ascontiguousarray(g), np.ascontiguousarray(Z),
                np.ascontiguousarray(upper), np.ascontiguousarray(lower), self._sense,
            )  # fmt: skip
        except Exception:
            return None
        if exitflag != 1 or not np.isfinite(z).all():
            return None
        return np.asarray(z, dtype=np.float64)

    def _hold(self, reason: str, lo: object, hi: object) -> IkStep:
        return hold_step(self.n_joints, reason, lo, hi)


class StrictIkStepper(IkStepper):
    """`IkStepper` for a `StrictHierarchySolver`: the stack's conditions grouped by
    `priority_level` (stack order kept inside a level), always on the general path."""

    def __init__(
        self,
        kinematics: ArmKinematics,
        solver: StrictHierarchySolver,
        bounds: JointStepBounds | BoundsFunction,
        sample_time_s: float,
    ) -> None:
        super().__init__(kinematics, solver, bounds, sample_time_s)  # type: ignore[arg-type]
        self.strict_solver = solver
        self.last: HierarchyStep | None = None

    def prepare(
        self,
        q_rad: np.ndarray,
        subtasks: Sequence[Subtask],
        frame: SensorFrame,
        tau_ext_nm: np.ndarray | None = None,
        obstacles: ObstaclesFunction | None = None,
    ) -> None:
        """Nothing to prepare: every strict step builds its levels anew."""

    def step(
        self,
        q_rad: np.ndarray,
        main_task: MainTask,
        subtasks: Sequence[Subtask],
        frame: SensorFrame,
        x_d_xy_m: np.ndarray,
        xd_dot_xy_m_s: np.ndarray,
        tau_ext_nm: np.ndarray | None = None,
        obstacles: ObstaclesFunction | None = None,
    ) -> IkStep:
        """The strict step [rad] from `q_rad` toward (x_d, x_d_dot) with the given stack."""
        kin = self.kinematics
        kin.update(q_rad)
        rows = main_task.rows(kin, x_d_xy_m, xd_dot_xy_m_s)
        ctx = self._context(frame, q_rad, tau_ext_nm, obstacles)
        by_level: dict[int, list[LinearCondition]] = {}
        for s in subtasks:
            c = s.rows(ctx)
            if c is not None:
                by_level.setdefault(priority_level(s), []).append(c)
        lo, hi = self.bounds(q_rad)
        levels = [by_level[k] for k in sorted(by_level)]
        result = self.strict_solver.solve_levels(rows.J_main, rows.dx_main, levels, lo, hi)
        self.last = result
        return result.step
