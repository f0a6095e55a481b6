"""One IK step from a configuration (eq. 12-22): kinematics, main task, subtasks, bounds, QP.

`IkStepper.step` runs, at q:
    kinematics.update(q) -> MainTask rows (J_main, dx_main, eq. 21-22) -> subtask conditions
    (eq. 19-20) -> joint-step bounds (eq. 18) -> IkSolver (eq. 14-20, HARD -> SOFT -> HOLD).

When every subtask of the stack is a `RowWriter` (active each step, fixed rows: e.g. minimum norm,
height hold, joint-limit avoidance) the step runs on arrays preallocated for that stack shape: the
main task writes J_main, dx_main in place, each subtask writes its rows into the QP's stacked rows,
H, g are formed in place and the bounds written in place; no `LinearCondition` is built. Any other
stack takes the general path (`rows` -> `IkSolver.solve`). Both give the same step, bit for bit
(the same operations on the same values in the same order); the one difference: at a non-finite
configuration the general path raises where a subtask refuses non-finite rows (`IkInputError`
from `LinearCondition`), the preallocated one holds (HOLD naming the non-finite J_main).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nullspace_balance.ik.bounds import JointStepBounds
from nullspace_balance.ik.distance import ObstacleDistance
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.linear import IkStep
from nullspace_balance.ik.main_task import MAIN_TASK_ROWS, MainTask
from nullspace_balance.ik.solve import IkSolver
from nullspace_balance.ik.subtasks import Subtask, SubtaskContext
from nullspace_balance.kernels import use_numba, warm_up
from nullspace_balance.robot import SensorFrame

__all__ = ["IkStepper"]

BoundsFunction = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
ObstaclesFunction = Callable[[float], tuple[ObstacleDistance, ...] | None]


@dataclass(frozen=True, eq=False)
class _Plan:
    """The preallocated rows of one stack shape: W = [sqrt(damping) I; w_i A_i], Ws = [0; w_i a_i]
    (R and s of `IkProblem`), H = W'W, g = -Ws W; `writers` are the subtasks whose rows change."""

    W: np.ndarray
    W_T: np.ndarray  # a view
    Ws: np.ndarray
    H: np.ndarray
    g: np.ndarray
    writers: tuple[tuple[object, np.ndarray, np.ndarray], ...]  # (subtask, w A rows, w a rows)


class IkStepper:
    """Runs one IK step at a configuration; preallocates per stack shape (see the module text)."""

    def __init__(
        self,
        kinematics: ArmKinematics,
        solver: IkSolver,
        bounds: JointStepBounds | BoundsFunction,
        sample_time_s: float,
    ) -> None:
        self.kinematics = kinematics
        self.solver = solver
        self.bounds = bounds
        self.sample_time_s = float(sample_time_s)
        n = solver.n_joints
        m = solver.n_main_rows
        self._n = n
        self._J = np.empty((m, n))
        self._dx = np.empty(m)
        self._lo = np.empty(n)
        self._hi = np.empty(n)
        self._sqrt_damping = math.sqrt(float(solver.settings.damping))
        self._fast_main = m == MAIN_TASK_ROWS.size
        self._stack: tuple[Subtask, ...] = ()  # keeps the planned subtasks alive: ids stay theirs
        self._stack_ids: tuple[int, ...] | None = None
        self._plan: _Plan | None = None
        # `[performance] kernels`: eq. 18's bounds of a `JointStepBounds` in numba (bit for bit)
        # and the main task's rows (eq. 21-22, to round-off)
        self._bounds_kernel: Any = None
        self._main_kernel: Any = None
        if use_numba(solver.settings.kernels):
            from nullspace_balance.ik.kernels import main_task_rows, step_bounds

            self._bounds_kernel = step_bounds
            self._main_kernel = main_task_rows
            q = np.zeros(n)  # q_cmd: owned float64
            if type(bounds) is JointStepBounds:
                b = bounds
                warm_up(step_bounds, q, b._soft_lo, b._soft_hi, b._v, b._step_back, q, q)
            # the flange's pose and Jacobian (`ArmKinematics.flange`): read-only C arrays
            R, p, J = np.zeros((3, 3)), np.zeros(3), np.zeros((6, n))
            for a in (R, p, J):
                a.setflags(write=False)
            f = 0.0  # x_d, v, gain, T: Python floats
            warm_up(main_task_rows, np.zeros((3, 3)), R, p, J, f, f, f, f, f, f, self._J,
                    self._dx, np.empty(3))  # fmt: skip

    def _plan_for(self, stack: tuple[Subtask, ...], ctx: SubtaskContext) -> _Plan | None:
        """The preallocated plan of `stack`, or None if one of its subtasks is not a RowWriter."""
        n = self._n
        counts = []
        if not stack:
            return None
        for s in stack:
            writes = callable(getattr(s, "write_rows", None))
            if not (writes and callable(getattr(s, "row_count", None))):
                return None
            counts.append(int(s.row_count(n)))  # type: ignore[attr-defined]
        rows = n + sum(counts)
        W = np.zeros((rows, n))
        W.flat[: n * n : n + 1] = self._sqrt_damping  # damping term of eq. 14
        Ws = np.zeros(rows)
        writers = []
        r0 = n
        for s, k in zip(stack, counts, strict=True):
            block = (s, W[r0 : r0 + k], Ws[r0 : r0 + k])
            if getattr(s, "rows_constant", False):
                s.write_rows(ctx, block[1], block[2])  # type: ignore[attr-defined]
            else:
                writers.append(block)
            r0 += k
        return _Plan(W, W.T, Ws, np.empty((n, n)), np.empty(n), tuple(writers))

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
        """The joint step [rad] from `q_rad` toward (x_d, x_d_dot) with the given stack.

        `obstacles(t_s)` measures the obstacle distances at `q_rad` for `SubtaskContext.obstacles`
        (called once, after the kinematics update and the main-task rows)."""
        kin = self.kinematics
        kin.update(q_rad)
        stack = tuple(subtasks)
        ids = tuple(map(id, stack))  # identity, not ==: a subtask may define __eq__ on arrays
        if ids != self._stack_ids:
            self._stack = stack
            self._stack_ids = ids
            # constant rows (e.g. minimum norm) are written once, here
            self._plan = self._plan_for(stack, self._context(frame, q_rad, tau_ext_nm, None))
        plan = self._plan
        bounds = self.bounds
        if (
            plan is None
            or not self._fast_main
            or type(bounds) is not JointStepBounds
            or type(q_rad) is not np.ndarray
            or q_rad.dtype != np.float64
            or q_rad.shape != (self._n,)
        ):
            rows = main_task.rows(kin, x_d_xy_m, xd_dot_xy_m_s, self._main_kernel)
            ctx = self._context(frame, q_rad, tau_ext_nm, obstacles)
            conditions = [c for c in (s.rows(ctx) for s in stack) if c is not None]
            lo, hi = bounds(q_rad)
            return self.solver.solve(rows.J_main, rows.dx_main, conditions, lo, hi)
        # --- preallocated path: the same values as above, written in place ---
        J = self._J
        dx = self._dx
        main_task.write_rows(kin, x_d_xy_m, xd_dot_xy_m_s, J, dx, self._main_kernel)
        ctx = self._context(frame, q_rad, tau_ext_nm, obstacles)
        for s, wA, wa in plan.writers:
            s.write_rows(ctx, wA, wa)  # type: ignore[attr-defined]
        W = plan.W
        g = plan.g
        np.dot(plan.W_T, W, out=plan.H)
        np.dot(plan.Ws, W, out=g)
        np.negative(g, out=g)  # -(sum) = sum of (-): the same bits as summing -w a
        lo = self._lo
        hi = self._hi
        kernel = self._bounds_kernel
        if kernel is not None:  # bounds is a JointStepBounds here
            kernel(q_rad, bounds._soft_lo, bounds._soft_hi, bounds._v, bounds._step_back, lo, hi)
        else:
            bounds.write(q_rad, lo, hi)
        return self.solver.solve_prepared(J, dx, plan.H, g, lo, hi)

    def _context(
        self,
        frame: SensorFrame,
        q_rad: np.ndarray,
        tau_ext_nm: np.ndarray | None,
        obstacles: ObstaclesFunction | None,
    ) -> SubtaskContext:
        measured = None if obstacles is None else obstacles(frame.t_s)
        return SubtaskContext(
            frame.t_s, q_rad, self.kinematics, frame, self.sample_time_s, tau_ext_nm, measured
        )
