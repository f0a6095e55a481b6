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

With `[performance] kernels` numba and libmujoco's functions found (`native.mujoco_c()`), the
preallocated path is native (`_setup_native`, `ik.kernels`): the kinematics, the flange Jacobian,
the main-task rows, the height-hold rows (`HeightHold`'s arithmetic; other row writers stay in
Python between two kernel calls), H, g, the bounds and the conditioning test run in one numba
call that calls libmujoco itself; with the daqp backend and no subtask left to Python daqp's C
function is called from the same kernel (daqp 0.11.0, `backends.daqp.quadprog_c`), so that
the usual HARD step is one kernel call and `IkStep.of`. Anything but an accepted HARD step goes
through `IkSolver.solve_prepared` as before. The rows and bounds are the preallocated path's bit
for bit, H and g equal to round-off (summed in another order than BLAS's).

The interaction subtasks (joint-limit avoidance, collision avoidance with the obstacle-distance
query, commanded motion, touch, inside `YieldToAvoidance` / `PausedWhileDeviceActive`) are
written by the same kernel (`_plan_program`, `ik.kernels.interaction_rows`: their kernels'
and `write_rows`' operations, bit for bit) from inputs that Python stages into one float64 array
before the call (`_stage_inputs`: the tracker's positions of a `TrackedObstacles`, the devices'
fresh samples, tau_ext, the subtasks' parameters), so that stack's usual HARD step is one
kernel call too. A step whose inputs a stager refuses (e.g. a sample that is not a float64
array) or whose obstacle source is not the plan's runs the subtasks' `write_rows` in Python
between two kernel calls instead (`_python_writers_step`, counted in `native_program_fallbacks`).
The fused control step (`controller.kernels.control_step`) runs that kernel itself: it stages
with `fused_stage` (every stager but tau_ext's, which the control kernel writes from its own
estimate), calls `native_step` and finishes with `fused_done` (and `fused_solve` for a step that
is not an accepted HARD one); a refused stager sends the step to `step`, which stages again.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nullspace_balance.devices.base import ScriptedDevice, fresh_value, published_at
from nullspace_balance.ik.bounds import JointStepBounds
from nullspace_balance.ik.distance import ObstacleDistance, TrackedObstacles
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.linear import IkMode, IkStep
from nullspace_balance.ik.main_task import MAIN_TASK_ROWS, MainTask, _floats
from nullspace_balance.ik.solve import IkSolver
from nullspace_balance.ik.subtasks import Subtask, SubtaskContext
from nullspace_balance.kernels import use_numba, warm_up
from nullspace_balance.robot import SensorFrame

__all__ = ["IkStepper"]

_IW_QP_ITER = 53  # ik.kernels.IW_QP_ITER (that module imports numba: checked where it is used)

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
        # the native step (`_setup_native`): kinematics, rows, cost and bounds in numba kernels
        # that call libmujoco directly; None: the path above
        self._native: tuple[Any, Any, Any, np.ndarray, np.ndarray] | None = None
        self._native_bounds: object = None
        self._native_owners: tuple[object, object] = (None, None)
        self._bounds_written = False
        self._fused = False
        self._py_writers: tuple[tuple[object, np.ndarray, np.ndarray], ...] = ()
        # the interaction subtasks' rows in the kernel (`_plan_program`): the program and what
        # it points to, the Python stagers of its per-step inputs (empty: nothing to stage, e.g.
        # the default stack) and the outputs copied back to the subtasks
        self._program: tuple[Any, ...] | None = None
        self._stage_inputs: tuple[Callable[[float, np.ndarray | None], bool], ...] = ()
        self._post_outputs: tuple[Callable[[np.ndarray | None], None], ...] = ()
        # for the fused control step (`fused_stage`): the stagers but tau_ext's, and the address
        # of tau_ext's input slot (0: none), which `controller.kernels.control_step` writes
        self._pre_stage: tuple[Callable[[float, np.ndarray | None], bool], ...] = ()
        self._tau_input_address = 0
        # steps whose interaction rows the kernel wrote, and those that fell back to Python
        self.native_program_steps = 0
        self.native_program_fallbacks = 0
        self._task: object = None
        # daqp_quadprog called by the kernel (`_setup_direct`): the kernel and what its
        # workspace points to (kept alive here), or None
        self._direct: tuple[Any, ...] | None = None
        self._problem: np.ndarray | None = None
        self._eq_tol = float(solver.settings.equality_tolerance)
        self._task_arrays: tuple[object, object] = (None, None)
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
            self._setup_native()

    def _plan_for(
        self,
        stack: tuple[Subtask, ...],
        ctx: SubtaskContext,
        obstacles: ObstaclesFunction | None = None,
    ) -> _Plan | None:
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
        plan = _Plan(W, W.T, Ws, np.empty((n, n)), np.empty(n), tuple(writers))
        if self._native is not None:
            self._plan_native(plan, obstacles)
        return plan

    def _setup_native(self) -> None:
        """The native step, where it applies: an `IkSolver` (the QP of eq. 14-20) with eq. 18's
        `JointStepBounds`, the 5 main-task rows, libmujoco's functions found (`native`) and the
        arm's qpos and dof addresses one ascending run each."""
        from nullspace_balance import native
        from nullspace_balance.ik import kernels as k
        from nullspace_balance.ik.backends.daqp import DaqpWorkspace

        solver = self.solver
        bounds = self.bounds
        kin = self.kinematics
        if not kin.use_native():  # the kinematics update of every path (the general one too)
            return
        if (
            type(solver) is not IkSolver
            or type(bounds) is not JointStepBounds
            or not self._fast_main
            or native.mujoco_c() is None
            or not isinstance(kin._dof_index, slice)
            or kin.index.n_joints != self._n
        ):
            return
        n = self._n
        iw = np.zeros(k.IW_SIZE, dtype=np.int64)
        fw = np.zeros(k.FW_SIZE)
        kin.native_workspace(iw)
        self._gram = np.empty((MAIN_TASK_ROWS.size, MAIN_TASK_ROWS.size))
        for index, array in (
            (k.IW_J_MAIN, self._J), (k.IW_DX, self._dx), (k.IW_LO, self._lo),
            (k.IW_HI, self._hi), (k.IW_SOFT_LO, bounds._soft_lo),
            (k.IW_SOFT_HI, bounds._soft_hi), (k.IW_V, bounds._v),
            (k.IW_STEP_BACK, bounds._step_back), (k.IW_GRAM, self._gram),
        ):  # fmt: skip
            assert array.dtype == np.float64 and array.flags.c_contiguous
            iw[index] = array.ctypes.data
        backend = solver._backend
        if type(backend) is DaqpWorkspace and backend._m == MAIN_TASK_ROWS.size:
            bu, bl = backend.hard_bounds
            iw[k.IW_BU] = bu.ctypes.data
            iw[k.IW_BL] = bl.ctypes.data
            self._bounds_written = True
            self._setup_direct(backend, iw)
        threshold = float(solver.settings.singular_value_threshold)
        fw[k.FW_SV_ON] = 1.0 if threshold > 0.0 else 0.0
        fw[k.FW_SV_SQ] = threshold * threshold
        fw[k.FW_BOUND_TOL_SQ] = float(solver.settings.bound_tolerance) ** 2
        # the arrays in iw are these objects': the native step runs while they are the ones
        self._native_bounds = bounds
        self._native_owners = (solver, kin)
        self._native = (k.native_rows, k.native_cost, k.native_finish, iw, fw)
        # a plan of one row (height hold), fused and not: loaded outside any timed loop
        W, Ws, H, g = np.zeros((n + 1, n)), np.zeros(n + 1), np.empty((n, n)), np.empty(n)
        self._plan_native(_Plan(W, W.T, Ws, H, g, ()))
        q = np.zeros(n)
        f = 0.0
        warm_up(k.native_rows, q, np.eye(3), np.zeros(3), iw, fw, f, f, f, f, f, f)
        warm_up(k.native_cost, q, iw, fw)
        warm_up(k.native_finish, q, q, iw, fw)
        # called inside `native_rows` only: loaded with it, and here as a kernel of its own
        warm_up(k.interaction_rows, q, iw)
        warm_up(k._zero, W, Ws, 0, 0)
        if self._direct is not None:
            warm_up(k.native_step, q, np.eye(3), np.zeros(3), q, iw, fw, f, f, f, f, f, f)

    def _setup_direct(self, backend: Any, iw: np.ndarray) -> None:
        """daqp_quadprog from the kernel (`backends.daqp.quadprog_c`: daqp 0.11.0 only): its
        settings, result and work structs, and x and the multipliers' arrays."""
        from nullspace_balance.ik import kernels as k
        from nullspace_balance.ik.backends.daqp import quadprog_c, result_words

        assert k.IW_QP_ITER == _IW_QP_ITER
        c = quadprog_c()
        if c is None:
            return
        n = self._n
        x = np.empty(n)
        lam = np.empty(n + MAIN_TASK_ROWS.size)
        result = result_words(x, lam)
        work = np.zeros(27, dtype=np.int64)
        iw[k.IW_QP_SETTINGS] = c.settings.ctypes.data
        iw[k.IW_QP_WORK] = work.ctypes.data
        iw[k.IW_QP_RESULT] = result.ctypes.data
        iw[k.IW_QP_X] = x.ctypes.data
        iw[k.IW_QP_FN] = c.function
        self._direct = (k.native_step, backend, c, x, lam, result, work)

    def _plan_native(self, plan: _Plan, obstacles: ObstaclesFunction | None = None) -> None:
        """The native workspace's entries of `plan`: its arrays, the height-hold rows that the
        kernel writes (`HeightHold.write_rows`' arithmetic), the interaction subtasks' program
        (`_plan_program`) or the subtasks left to Python."""
        from nullspace_balance.ik import kernels as k
        from nullspace_balance.ik.subtasks import HeightHold

        assert self._native is not None
        iw, fw = self._native[3], self._native[4]
        iw[k.IW_W] = plan.W.ctypes.data
        iw[k.IW_WS] = plan.Ws.ctypes.data
        iw[k.IW_H] = plan.H.ctypes.data
        iw[k.IW_G] = plan.g.ctypes.data
        iw[k.IW_ROWS] = plan.W.shape[0]
        heights = 0
        python = []
        W_base = plan.W.ctypes.data
        for s, wA, wa in plan.writers:
            if type(s) is HeightHold and heights < 8 and wA.shape[0] == 1:
                row = (wA.ctypes.data - W_base) // (8 * self._n)
                f = k.FW_HEIGHT + 3 * heights
                iw[k.IW_HEIGHT + 2 * heights] = row
                iw[k.IW_HEIGHT + 2 * heights + 1] = f
                fw[f : f + 3] = (float(s.z0_m), float(s.weight), float(s.gain))
                heights += 1
            else:
                python.append((s, wA, wa))
        iw[k.IW_N_HEIGHT] = heights
        self._py_writers = tuple(python)
        iw[k.IW_PROGRAM] = 0
        iw[k.IW_INPUTS] = 0
        self._program = None
        self._stage_inputs = ()
        self._post_outputs = ()
        self._pre_stage = ()
        self._tau_input_address = 0
        if python:
            self._plan_program(plan, python, obstacles)
        self._fused = not python or self._program is not None
        iw[k.IW_FUSED] = 1 if self._fused else 0
        if self._direct is not None:  # the HARD problem on this plan's H, g
            from nullspace_balance.ik.backends.daqp import problem_words

            backend = self._direct[1]
            bu, bl = backend.hard_bounds
            self._problem = problem_words(plan.H, plan.g, self._J, bu, bl, backend.hard_sense)
            iw[k.IW_QP_PROBLEM] = self._problem.ctypes.data

    def _plan_program(
        self,
        plan: _Plan,
        writers: list[tuple[object, np.ndarray, np.ndarray]],
        obstacles: ObstaclesFunction | None,
    ) -> None:
        """The interaction subtasks' rows in the native step (`ik.kernels.interaction_rows`):
        when every writer left is one the kernel computes (`JointLimitAvoidance`,
        `CollisionAvoidance`, `CommandedFrameMotion`, `TouchYield`, the last two inside any
        `YieldToAvoidance` / `PausedWhileDeviceActive`, each with its numba arrays), their
        program, the inputs array and the Python stagers that fill it each step
        (`_stage_inputs`: the obstacle positions of a `TrackedObstacles`, the devices' fresh
        samples, tau_ext, the subtasks' parameters) and the outputs copied back
        (`_post_outputs`: `YieldToAvoidance.last_factor`, `TouchYield.last_tau_ext_nm`).
        Otherwise nothing: the writers stay in Python."""
        from nullspace_balance.ik import kernels as k
        from nullspace_balance.ik.distance_kernels import OUT_FIXED
        from nullspace_balance.ik.subtasks import (
            CollisionAvoidance,
            CommandedFrameMotion,
            JointLimitAvoidance,
            PausedWhileDeviceActive,
            TouchYield,
            YieldToAvoidance,
        )

        assert self._native is not None
        iw = self._native[3]
        kin = self.kinematics
        n = self._n
        W_base = plan.W.ctypes.data
        inputs: list[float] = []  # grows; the array is made at the end

        def slot(size: int, value: float = 0.0) -> int:
            inputs.extend([value] * size)
            return len(inputs) - size

        # the obstacle slot: count (-1: none), then k x 3 positions
        query = None
        if isinstance(obstacles, TrackedObstacles):
            query = obstacles.query
            if query._kernel is None or query._kin is not kin:
                query = None
        k_max = len(query._obstacle_mocaps) if query is not None else 0
        count = slot(1 + 3 * k_max, -1.0)
        distmax = slot(1)
        devices: dict[tuple[int, float], list[Any]] = {}  # (device, timeout): [slot, twist?, dev]
        tau: list[int] = []
        ops: list[list[int]] = []
        params: list[tuple[object, str, int]] = []  # (object, attribute, input) per step
        yields: list[tuple[object, int]] = []
        touches: list[tuple[TouchYield, int, int]] = []  # (touch, record, inputs offset)
        needs_obstacles = False

        def device_slot(device: object, timeout_s: float, twist: bool) -> int:
            key = (id(device), float(timeout_s))
            entry = devices.get(key)
            if entry is None:
                entry = devices[key] = [slot(7), twist, device, float(timeout_s)]
            entry[1] = entry[1] or twist
            return int(entry[0])

        for s, wA, _wa in writers:
            record = [0] * k.OP_SIZE
            record[k.OP_ROW] = (wA.ctypes.data - W_base) // (8 * n)
            record[k.OP_ROWS] = wA.shape[0]
            wrappers: list[object] = []
            leaf: object = s
            while type(leaf) in (YieldToAvoidance, PausedWhileDeviceActive):
                wrappers.append(leaf)
                leaf = leaf.inner  # type: ignore[attr-defined]
            if len(wrappers) > 4:
                return
            # the weight of `write_rows`: the outermost wrapper's inner's (forwarded), else own
            weight_of = wrappers[0].inner if wrappers else leaf  # type: ignore[attr-defined]
            if type(leaf) is JointLimitAvoidance and not wrappers:
                compiled = leaf._compiled
                if compiled is None or compiled[1].shape != (n,):
                    return
                record[k.OP_KIND] = k.KIND_JOINT_LIMIT
                record[k.OP_A0] = compiled[1].ctypes.data
                record[k.OP_A1] = compiled[2].ctypes.data
                record[k.OP_A2] = compiled[3].ctypes.data
            elif type(leaf) is CollisionAvoidance and not wrappers:
                if obstacles is not None and query is None:
                    return
                needs_obstacles = True
                record[k.OP_KIND] = k.KIND_AVOID
                f = record[k.OP_IN] = slot(3)
                params += [(leaf, "influence_m", f), (leaf, "weight", f + 1),
                           (leaf, "rate", f + 2)]  # fmt: skip
                if k_max > leaf.max_obstacles:
                    k_max = leaf.max_obstacles  # more: `write_rows` raises (the Python path)
            elif type(leaf) is CommandedFrameMotion:
                if leaf.kernels == "python" or kin.data is None:
                    return
                key = id(kin.data)
                if key not in leaf._compiled:  # as `write_weighted_rows` does
                    leaf._compiled[key] = leaf._compile(kin) if use_numba(leaf.kernels) else None
                compiled_c = leaf._compiled[key]
                if compiled_c is None:
                    return
                table, jac = compiled_c[3], compiled_c[4]
                record[k.OP_KIND] = k.KIND_COMMAND
                record[k.OP_A0] = table.ctypes.data
                record[k.OP_A1] = table.shape[0]
                record[k.OP_A2] = jac.ctypes.data
                record[k.OP_A3] = jac.shape[0]
                f = record[k.OP_IN] = slot(6)
                inputs[f] = float(device_slot(leaf.device, leaf.timeout_s, True))
                params += [(self, "sample_time_s", f + 1), (weight_of, "weight", f + 2)]
            elif type(leaf) is TouchYield:
                if leaf._kernel is None or leaf.gains_rad_per_nm.shape != (n,):
                    return
                if not tau:
                    tau.append(slot(1 + n))
                record[k.OP_KIND] = k.KIND_TOUCH
                f = record[k.OP_IN] = slot(8)
                inputs[f] = float(tau[0])
                params.append((weight_of, "weight", f + 3))
                touches.append((leaf, len(ops), f))
            else:
                return
            record[k.OP_N_WRAP] = len(wrappers)
            for i, wrapper in enumerate(wrappers):
                if type(wrapper) is YieldToAvoidance:
                    if obstacles is not None and query is None:
                        return
                    needs_obstacles = True
                    f = slot(4)
                    record[k.OP_WRAP + 2 * i] = k.WRAP_YIELD
                    params += [(wrapper, "influence_m", f), (wrapper, "floor", f + 1)]
                    yields.append((wrapper, f))
                else:
                    f = slot(1)
                    record[k.OP_WRAP + 2 * i] = k.WRAP_PAUSED
                    inputs[f] = float(
                        device_slot(wrapper.device, wrapper.timeout_s, False)  # type: ignore[attr-defined]
                    )
                record[k.OP_WRAP + 2 * i + 1] = f
            ops.append(record)
        twists = [int(entry[0]) for entry in devices.values() if entry[1]]
        size = k.P_HEADER + k.OP_SIZE * len(ops)
        program = np.zeros(size + len(twists), dtype=np.int64)
        program[k.P_HEADER : size] = np.array(ops, dtype=np.int64).reshape(-1)
        program[size:] = twists
        program[k.P_DEVICES] = size
        program[k.P_N_DEVICES] = len(twists)
        program[k.P_LENGTH] = program.shape[0]
        values = np.array(inputs, dtype=np.float64)
        program[k.P_INPUTS] = values.shape[0]
        program[k.P_N_OPS] = len(ops)
        program[k.P_POW] = _c_pow()
        program[k.P_Q_COUNT] = count
        program[k.P_Q_DISTMAX] = distmax
        if needs_obstacles and query is not None:
            program[k.P_QUERY] = 1
            program[k.P_Q_HEADER] = query._header.ctypes.data
            program[k.P_Q_INDEX] = query._index.ctypes.data
            program[k.P_Q_INDEX_LEN] = query._index.shape[0]
            program[k.P_Q_SCRATCH] = query._scratch.ctypes.data
            program[k.P_Q_SCRATCH_LEN] = query._scratch.shape[0]
            program[k.P_Q_OUT] = query._out.ctypes.data
            program[k.P_Q_OUT_ROWS] = query._out.shape[0]
            assert query._out.shape[1] == OUT_FIXED + n
        stagers: list[Callable[[float, np.ndarray | None], bool]] = []
        if program[k.P_QUERY]:
            stagers.append(_obstacle_stager(obstacles, query, values, count, distmax, k_max))  # type: ignore[arg-type]
        for entry in devices.values():
            stagers.append(_device_stager(entry[2], entry[3], values, int(entry[0]), entry[1]))
        pre_stage = list(stagers)
        if tau:
            stagers.append(_tau_stager(values, tau[0], n))
        for touch, op, f in touches:
            stagers.append(_touch_stager(touch, program, k.P_HEADER + k.OP_SIZE * op, values, f,
                                         self))  # fmt: skip
        stagers.append(_param_stager(tuple(params), tuple(f for _w, f in yields), values))
        pre_stage += stagers[len(pre_stage) + (1 if tau else 0) :]
        iw[k.IW_PROGRAM] = program.ctypes.data
        iw[k.IW_INPUTS] = values.ctypes.data
        # kept alive with the plan's arrays: the workspace holds their addresses
        self._program = (program, values, plan, query, needs_obstacles, obstacles)
        self._stage_inputs = tuple(stagers)
        self._pre_stage = tuple(pre_stage)
        self._tau_input_address = values.ctypes.data + 8 * tau[0] if tau else 0
        if yields or touches:
            post = _outputs_post(tuple(yields), tuple((t, f) for t, _op, f in touches), values)
            self._post_outputs = (post,)

    def prepare(
        self,
        q_rad: np.ndarray,
        subtasks: Sequence[Subtask],
        frame: SensorFrame,
        tau_ext_nm: np.ndarray | None = None,
        obstacles: ObstaclesFunction | None = None,
    ) -> None:
        """The kinematics at `q_rad` and the preallocated plan of the stack `subtasks` (its
        arrays, the constant rows such as the minimum norm, the native workspace's entries and
        daqp's problem): what `step`'s first call with a new stack does, done ahead of the timed
        loop (`NullspaceBalanceController.install`)."""
        stack = tuple(subtasks)
        self.kinematics.update(q_rad)
        self._stack = stack
        self._stack_ids = tuple(map(id, stack))
        # constant rows (e.g. minimum norm) are written once, here
        self._plan = self._plan_for(stack, self._context(frame, q_rad, tau_ext_nm, None), obstacles)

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
        stack = tuple(subtasks)
        ids = tuple(map(id, stack))  # identity, not ==: a subtask may define __eq__ on arrays
        updated = ids != self._stack_ids
        if updated:
            self.prepare(q_rad, stack, frame, tau_ext_nm, obstacles)
        plan = self._plan
        bounds = self.bounds
        native = self._native
        if (
            native is not None
            and plan is not None
            and bounds is self._native_bounds
            and self.solver is self._native_owners[0]
            and kin is self._native_owners[1]
            and type(q_rad) is np.ndarray
            and q_rad.dtype == np.float64
            and q_rad.shape == (self._n,)
        ):
            R, rotvec = main_task.R_desired, main_task._rotvec
            known = self._task_arrays
            if main_task is not self._task or R is not known[0] or rotvec is not known[1]:
                if not _native_task_arrays(R, rotvec):
                    native = None
                else:
                    self._task = main_task
                    self._task_arrays = (R, rotvec)
            if native is not None:
                return self._native_step(native, plan, q_rad, main_task, frame, x_d_xy_m,
                                         xd_dot_xy_m_s, tau_ext_nm, obstacles)  # fmt: skip
        if not updated:
            kin.update(q_rad)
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
            kernel = self._bounds_kernel
            if (
                kernel is not None
                and type(bounds) is JointStepBounds
                and type(q_rad) is np.ndarray
                and q_rad.dtype == np.float64
                and q_rad.shape == (self._n,)
            ):  # `bounds(q_rad)`'s new arrays, in numba (bit for bit)
                lo, hi = np.empty(self._n), np.empty(self._n)
                kernel(
                    q_rad, bounds._soft_lo, bounds._soft_hi, bounds._v, bounds._step_back, lo, hi
                )
            else:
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

    def _native_step(
        self,
        native: tuple[Any, Any, Any, np.ndarray, np.ndarray],
        plan: _Plan,
        q_rad: np.ndarray,
        main_task: MainTask,
        frame: SensorFrame,
        x_d_xy_m: np.ndarray,
        xd_dot_xy_m_s: np.ndarray,
        tau_ext_nm: np.ndarray | None,
        obstacles: ObstaclesFunction | None,
    ) -> IkStep:
        """The preallocated path's step in (at most) two kernel calls and daqp: `native_rows`
        (kinematics, flange Jacobian, main-task rows, height-hold rows, and without subtasks
        left to Python the cost, bounds and conditioning test), the Python subtasks and
        `native_cost` otherwise, then `IkSolver.solve_native`."""
        rows, cost, finish, iw, fw = native
        q = np.array(q_rad)  # this update's own copy (`ArmKinematics.q_rad`)
        x_d_x, x_d_y = _floats(x_d_xy_m)
        v_x, v_y = _floats(xd_dot_xy_m_s)
        direct = self._direct
        program = self._program
        if program is not None:  # the interaction rows in the kernel: stage their inputs
            t_s = frame.t_s
            staged = not program[4] or obstacles is program[5]
            if staged:
                for stage in self._stage_inputs:
                    if not stage(t_s, tau_ext_nm):
                        staged = False
                        break
            if not staged:
                return self._python_writers_step(native, plan, q, q_rad, main_task, frame,
                                                 x_d_x, x_d_y, v_x, v_y, tau_ext_nm, obstacles)  # fmt: skip
            self.native_program_steps += 1
            if program[4]:
                obstacles = None  # measured by the kernel
        if direct is not None and self._fused:  # everything in one call, daqp included
            dq = np.empty(self._n)
            residual = direct[0](q, main_task.R_desired, main_task._rotvec, dq, iw, fw, x_d_x,
                                 x_d_y, v_x, v_y, float(main_task.gain),
                                 float(main_task.sample_time_s))  # fmt: skip
            self.kinematics.updated_natively(q)
            if obstacles is not None:  # measured once per step, as on the other paths
                obstacles(frame.t_s)
            for post in self._post_outputs:
                post(tau_ext_nm)
            if 0.0 <= residual <= self._eq_tol:  # -1: bound violation; NaN: non-finite
                return IkStep.of(dq, IkMode.HARD, residual, "daqp: optimal", int(iw[_IW_QP_ITER]))
            # anything else: the checked path decides (it solves again with daqp.solve)
            return self.solver.solve_prepared(self._J, self._dx, plan.H, plan.g, self._lo,
                                              self._hi)  # fmt: skip
        conditioned = rows(q, main_task.R_desired, main_task._rotvec, iw, fw, x_d_x, x_d_y,
                           v_x, v_y, float(main_task.gain), float(main_task.sample_time_s))  # fmt: skip
        self.kinematics.updated_natively(q)
        if self._fused:
            if obstacles is not None:  # measured once per step, as on the other paths
                obstacles(frame.t_s)
            for post in self._post_outputs:
                post(tau_ext_nm)
        else:
            ctx = self._context(frame, q_rad, tau_ext_nm, obstacles)
            for s, wA, wa in self._py_writers:
                s.write_rows(ctx, wA, wa)  # type: ignore[attr-defined]
            conditioned = cost(q, iw, fw)
        return self.solver.solve_native(
            self._J, self._dx, plan.H, plan.g, self._lo, self._hi, conditioned,
            self._bounds_written, finish, iw, fw,
        )  # fmt: skip

    def _python_writers_step(
        self,
        native: tuple[Any, Any, Any, np.ndarray, np.ndarray],
        plan: _Plan,
        q: np.ndarray,
        q_rad: np.ndarray,
        main_task: MainTask,
        frame: SensorFrame,
        x_d_x: float,
        x_d_y: float,
        v_x: float,
        v_y: float,
        tau_ext_nm: np.ndarray | None,
        obstacles: ObstaclesFunction | None,
    ) -> IkStep:
        """`_native_step` with the program's subtasks written by Python (`write_rows`), for a
        step whose inputs the stagers refused (or another obstacle source than the plan's)."""
        from nullspace_balance.ik import kernels as k

        rows, cost, _finish, iw, fw = native
        self.native_program_fallbacks += 1
        saved = iw[k.IW_PROGRAM], iw[k.IW_FUSED]
        iw[k.IW_PROGRAM] = 0
        iw[k.IW_FUSED] = 0
        try:
            rows(q, main_task.R_desired, main_task._rotvec, iw, fw, x_d_x, x_d_y, v_x, v_y,
                 float(main_task.gain), float(main_task.sample_time_s))  # fmt: skip
            self.kinematics.updated_natively(q)
            ctx = self._context(frame, q_rad, tau_ext_nm, obstacles)
            for s, wA, wa in self._py_writers:
                s.write_rows(ctx, wA, wa)  # type: ignore[attr-defined]
            conditioned = cost(q, iw, fw)
        finally:
            iw[k.IW_PROGRAM], iw[k.IW_FUSED] = saved
        return self.solver.solve_native(
            self._J, self._dx, plan.H, plan.g, self._lo, self._hi, conditioned,
            self._bounds_written, _finish, iw, fw,
        )  # fmt: skip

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

    def fused_pack(
        self, main_task: MainTask, subtasks: Sequence[Subtask]
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The native workspaces (iw, fw) of the direct fused step (`ik.kernels.native_step`)
        that `step(q, main_task, subtasks, ...)` would call for a float64 (n,) q, for a caller
        that runs that kernel itself (`controller.kernels.control_step`); None when `step` would
        take another path (a new stack, a subtask left to Python, no direct daqp, a subclass's
        own `step`). Records the main task's arrays as `step` does. With the interaction
        program (`_program`) the caller stages its inputs with `fused_stage` before the kernel
        and finishes with `fused_done` after it."""
        native = self._native
        if (
            type(self) is not IkStepper
            or native is None
            or self._direct is None
            or not self._fused
            or (self._stage_inputs and self._program is None)
            or self._plan is None
            or self.bounds is not self._native_bounds
            or self.solver is not self._native_owners[0]
            or self.kinematics is not self._native_owners[1]
            or tuple(map(id, subtasks)) != self._stack_ids
        ):
            return None
        R, rotvec = main_task.R_desired, main_task._rotvec
        known = self._task_arrays
        if main_task is not self._task or R is not known[0] or rotvec is not known[1]:
            if not _native_task_arrays(R, rotvec):
                return None
            self._task = main_task
            self._task_arrays = (R, rotvec)
        return native[3], native[4]

    def fused_stage(self, t_s: float, obstacles: ObstaclesFunction | None) -> int:
        """`_native_step`'s staging for a caller that runs `native_step` itself after computing
        tau_ext (`controller.kernels.control_step`): the interaction program's inputs but tau_ext
        (the devices, the obstacle positions, the parameters). Returns the address of tau_ext's
        input slot for the caller's kernel to write (1.0, then tau_ext), 0 without one (or
        without a program), -1 when `step` would not run the program (a stager refuses, another
        obstacle source): then the caller runs `step` (which stages again and falls back)."""
        program = self._program
        if program is None:
            return 0
        if program[4] and obstacles is not program[5]:
            return -1
        for stage in self._pre_stage:
            if not stage(t_s, None):
                return -1
        return self._tau_input_address

    def fused_done(
        self,
        q_rad: np.ndarray,
        tau_ext_nm: np.ndarray | None,
        t_s: float,
        obstacles: ObstaclesFunction | None,
    ) -> None:
        """What `_native_step` does after its direct kernel call, for a caller that made that
        call (`fused_stage` staged it): the kinematics now at `q_rad` (the kernel's copy), the
        obstacle measurement where the kernel did not query, the outputs back to the subtasks."""
        self.kinematics.updated_natively(q_rad)
        program = self._program
        if program is not None:
            self.native_program_steps += 1
            if program[4]:
                obstacles = None  # measured by the kernel
        if obstacles is not None:  # measured once per step, as on the other paths
            obstacles(t_s)
        for post in self._post_outputs:
            post(tau_ext_nm)

    def fused_solve(self) -> IkStep:
        """`_native_step`'s checked solve after a direct kernel call whose step was not an
        accepted HARD one (`fused_done` first): `IkSolver.solve_prepared` on the plan's rows."""
        plan = self._plan
        assert plan is not None
        return self.solver.solve_prepared(self._J, self._dx, plan.H, plan.g, self._lo, self._hi)


Stager = Callable[[float, "np.ndarray | None"], bool]


def _slots(values: np.ndarray) -> Any:
    """A memoryview of float64 `values` (1-D, C-contiguous): its item stores and loads (Python
    floats) cost about half numpy's scalar indexing."""
    assert values.ndim == 1 and values.dtype == np.float64 and values.flags.c_contiguous
    return values.data


def _c_pow() -> int:
    """The address of the C library's pow, the one Python's float ** calls (its results for
    x ** 2 differ from x * x in the last bit now and then)."""
    import ctypes

    return int(ctypes.cast(ctypes.CDLL(None).pow, ctypes.c_void_p).value or 0)


def _obstacle_stager(
    obstacles: TrackedObstacles,
    query: Any,
    values: np.ndarray,
    count: int,
    distmax: int,
    k_max: int,
) -> Stager:
    """`TrackedObstacles.positions`' sample into values[count] (k, or -1 for none) and the
    k x 3 after it: `fresh_value` but its finiteness test, which the kernel does (a non-finite
    sample: none); False (the Python path decides): not a float64 (3,) or (k, 3), k <= k_max
    (the query and the avoidance refuse more). A tracker with a `SampleTable` (a tabulated
    `ScriptedDevice`): its rows copied item by item, no sample object (`_tabulated_obstacles`)."""
    rows = values[count + 1 : count + 1 + 3 * k_max].reshape(k_max, 3)
    views = [rows[:k] for k in range(k_max + 1)]  # the first k rows
    copyto = np.copyto
    slots = _slots(values)  # scalar stores cheaper than numpy's

    def stage(t_s: float, tau_ext_nm: np.ndarray | None) -> bool:
        tracker = obstacles.tracker
        sample = None if tracker is None else tracker.latest(t_s)
        if sample is None or t_s - sample.t_s > obstacles.timeout_s:  # as `fresh_value`
            slots[count] = -1.0
            return True
        positions = sample.value
        if type(positions) is not np.ndarray or positions.dtype != np.float64:
            return False
        shape = positions.shape
        if shape == (3,):  # np.atleast_2d: one row
            k = 1
        elif len(shape) == 2 and shape[1] == 3:
            k = shape[0]
        else:
            return False
        if k > k_max:
            return False
        copyto(views[k], positions)
        slots[count] = k
        slots[distmax] = query.distmax_m
        return True

    return _tabulated_obstacles(obstacles, query, values, count, distmax, k_max, stage)


def _tabulated_obstacles(
    obstacles: TrackedObstacles,
    query: Any,
    values: np.ndarray,
    count: int,
    distmax: int,
    k_max: int,
    general: Stager,
) -> Stager:
    """`_obstacle_stager`'s `general` stage, on a tabulated `ScriptedDevice` tracker (the one
    the stack was planned with, while it stays `obstacles.tracker`) without `latest`'s sample
    object: the same staleness rule (`devices.base.published_at`), the table's row copied item
    by item; `general` for any other tracker, a time past the table or a sample shape it
    refuses. `tabulated_steps` counts the steps it staged (a test sees that it runs)."""
    tracker = obstacles.tracker
    # a ScriptedDevice's own `latest` (a subclass may publish otherwise)
    if type(tracker) is not ScriptedDevice:
        return general
    table = tracker.table
    if table is None:
        return general
    shape = table.values.shape[1:]
    k = 1 if shape == (3,) else shape[0] if len(shape) == 2 and shape[1] == 3 else k_max + 1
    if k > k_max:  # the general stage refuses it
        return general
    start, period, stop = tracker.start_s, tracker.period_s, tracker.stop_s
    width, n_rows, flat = table.width, table.count, table.flat
    timeout_s = obstacles.timeout_s
    slots = _slots(values)
    first, last = count + 1, count + 1 + width
    steps = [0]

    def stage(t_s: float, tau_ext_nm: np.ndarray | None) -> bool:
        if obstacles.tracker is not tracker or obstacles.timeout_s != timeout_s:
            return general(t_s, tau_ext_nm)
        if t_s < start:  # no sample yet: `latest` is None
            slots[count] = -1.0
            return True
        i, t_sample = published_at(start, period, stop, t_s)
        if t_s - t_sample > timeout_s:  # as `fresh_value`
            slots[count] = -1.0
            return True
        if type(i) is not int or not 0 <= i < n_rows:
            return general(t_s, tau_ext_nm)
        slots[first:last] = flat[i * width : (i + 1) * width]
        slots[count] = k
        slots[distmax] = query.distmax_m
        steps[0] += 1
        return True

    stage.tabulated_steps = steps  # type: ignore[attr-defined]
    return stage


def _device_stager(
    device: Any, timeout_s: float, values: np.ndarray, at: int, twist: bool
) -> Stager:
    """`fresh_value(device, t, timeout)` into values[at] (1.0 fresh, 0.0 stale); for a
    commanded motion with its twist after it, the finiteness test left to the kernel
    (`P_DEVICES`); False: a fresh twist that is not a float64 (6,). A tabulated
    `ScriptedDevice`: `_tabulated_device`."""
    sample = values[at + 1 : at + 7]
    slots = _slots(values)
    copyto = np.copyto

    if not twist:

        def stage(t_s: float, tau_ext_nm: np.ndarray | None) -> bool:
            slots[at] = 0.0 if fresh_value(device, t_s, timeout_s) is None else 1.0
            return True

        return _tabulated_device(device, timeout_s, values, at, twist, stage)

    def stage_twist(t_s: float, tau_ext_nm: np.ndarray | None) -> bool:
        latest = device.latest(t_s)
        if latest is None or t_s - latest.t_s > timeout_s:  # as `fresh_value`
            slots[at] = 0.0
            return True
        value = latest.value
        if type(value) is not np.ndarray or value.dtype != np.float64 or value.shape != (6,):
            return False
        copyto(sample, value)
        slots[at] = 1.0  # the kernel clears it for a non-finite twist
        return True

    return _tabulated_device(device, timeout_s, values, at, twist, stage_twist)


def _tabulated_device(
    device: Any, timeout_s: float, values: np.ndarray, at: int, twist: bool, general: Stager
) -> Stager:
    """`_device_stager`'s `general` stage on a tabulated `ScriptedDevice` (a frozen device: its
    table is fixed) without `latest`'s sample object: the same staleness rule
    (`devices.base.published_at`); a twist row copied item by item, else the fresh flag from the
    table's finiteness (`fresh_value`); `general` past the table or for a twist that is not
    (6,). `tabulated_steps` counts the steps it staged."""
    table = device.table if type(device) is ScriptedDevice else None
    if table is None or (twist and table.values.shape[1:] != (6,)):
        return general
    start, period, stop = device.start_s, device.period_s, device.stop_s
    n_rows, flat, finite = table.count, table.flat, table.finite
    slots = _slots(values)
    first, last = at + 1, at + 7
    steps = [0]

    def stage(t_s: float, tau_ext_nm: np.ndarray | None) -> bool:
        if t_s < start:  # no sample yet: `latest` is None
            slots[at] = 0.0
            return True
        i, t_sample = published_at(start, period, stop, t_s)
        if t_s - t_sample > timeout_s:  # as `fresh_value`
            slots[at] = 0.0
            return True
        if type(i) is not int or not 0 <= i < n_rows:
            return general(t_s, tau_ext_nm)
        if twist:
            slots[first:last] = flat[6 * i : 6 * i + 6]
            slots[at] = 1.0  # the kernel clears it for a non-finite twist
        else:
            slots[at] = 1.0 if finite[i] else 0.0
        steps[0] += 1
        return True

    stage.tabulated_steps = steps  # type: ignore[attr-defined]
    return stage


def _tau_stager(values: np.ndarray, at: int, n: int) -> Stager:
    """tau_ext into values[at + 1 :] (values[at]: 1.0, or 0.0 without an estimate); False: not
    a float64 (n,) array."""
    sample = values[at + 1 : at + 1 + n]
    slots = _slots(values)

    def stage(t_s: float, tau_ext_nm: np.ndarray | None) -> bool:
        if tau_ext_nm is None:
            slots[at] = 0.0
            return True
        if (
            type(tau_ext_nm) is not np.ndarray
            or tau_ext_nm.dtype != np.float64
            or tau_ext_nm.shape != (n,)
        ):
            return False
        np.copyto(sample, tau_ext_nm)
        slots[at] = 1.0
        return True

    return stage


def _touch_stager(
    touch: Any, program: np.ndarray, record: int, values: np.ndarray, f: int, stepper: Any
) -> Stager:
    """A `TouchYield`'s dead-band and low-pass factor (`write_weighted_rows`) into values, and
    its gains and low-pass state's addresses into its record when they are new arrays (`reset`
    makes new ones); False where its kernel would not run (the numpy path decides)."""
    from nullspace_balance.ik import kernels as k

    known: list[object] = [None, None]
    slots = _slots(values)
    n = touch.gains_rad_per_nm.shape[0]

    def stage(t_s: float, tau_ext_nm: np.ndarray | None) -> bool:
        a = touch._a
        gains = touch.gains_rad_per_nm
        if a is not known[1] or gains is not known[0]:
            if not (
                type(a) is np.ndarray and a.dtype == np.float64 and a.shape == (n,)
                and a.flags.writeable and a.flags.c_contiguous
                and type(gains) is np.ndarray and gains.dtype == np.float64
                and gains.shape == (n,) and gains.flags.c_contiguous
            ):  # fmt: skip
                return False
            program[record + k.OP_A0] = gains.ctypes.data
            program[record + k.OP_A1] = a.ctypes.data
            known[0] = gains
            known[1] = a
        T = stepper.sample_time_s
        slots[f + 1] = touch.deadband_nm
        slots[f + 2] = T / (touch.smoothing_s + T)
        return True

    return stage


def _param_stager(
    params: tuple[tuple[object, str, int], ...], yields: tuple[int, ...], values: np.ndarray
) -> Stager:
    """The subtasks' parameters of this step (their attributes: weights, distances, rates) into
    values; False for a `YieldToAvoidance` whose factor would divide by zero."""
    slots = _slots(values)

    def stage(t_s: float, tau_ext_nm: np.ndarray | None) -> bool:
        for owner, attribute, at in params:
            slots[at] = getattr(owner, attribute)
        for at in yields:  # noqa: SIM110 (no generator per step)
            if (1.0 - slots[at + 1]) * slots[at] == 0.0:  # Python raises ZeroDivisionError
                return False
        return True

    return stage


def _outputs_post(
    yields: tuple[tuple[Any, int], ...], touches: tuple[tuple[Any, int], ...], values: np.ndarray
) -> Callable[[Any], None]:
    """This step's outputs back to the subtasks where the kernel computed them:
    `YieldToAvoidance.last_factor` (evaluated) and `TouchYield.last_tau_ext_nm` (rows written)."""
    slots = _slots(values)  # its items are Python floats

    def post(tau_ext_nm: np.ndarray | None) -> None:
        for wrapper, f in yields:
            if slots[f + 3] != 0.0:
                wrapper.last_factor = slots[f + 2]
        for touch, f in touches:
            if slots[f + 4] != 0.0:
                touch.last_tau_ext_nm = tau_ext_nm

    return post


def _native_task_arrays(R: object, rotvec: object) -> bool:
    """Whether a main task's R_desired and rotation-vector work array are what the kernel
    indexes: float64 (3, 3) and (3,) ndarrays (the rotation vector written in place)."""
    return (
        type(R) is np.ndarray
        and type(rotvec) is np.ndarray
        and R.dtype == np.float64
        and rotvec.dtype == np.float64
        and R.shape == (3, 3)
        and rotvec.shape == (3,)
        and rotvec.flags.writeable
    )
