"""The preallocated IK step equals a plain reference implementation of the paper's step.

The reference below is written for reading, not speed: it builds the QP with `build_ik_problem`
(eq. 14-20), decides HARD -> SOFT -> HOLD with numpy's SVD, and calls daqp on fresh copies. The
fast path (`IkSolver`'s in-place workspaces, `IkStepper`'s preallocated rows) must give the same
step to 1e-10 on random problems and on frames recorded from closed-loop runs.
"""

from __future__ import annotations

import copy
from ctypes import c_int
from dataclasses import dataclass

import daqp
import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.controller.ik_stage import ik_solver_settings_from_config
from nullspace_balance.controller.loop import NullspaceBalanceController
from nullspace_balance.errors import IkInputError
from nullspace_balance.ik.backends.daqp import quadprog_c
from nullspace_balance.ik.bounds import JointStepBounds
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.linear import IkMode, IkStep, LinearCondition
from nullspace_balance.ik.main_task import MainTask
from nullspace_balance.ik.problem import IkProblem, build_ik_problem
from nullspace_balance.ik.solve import IkSolver, IkSolverSettings
from nullspace_balance.ik.stepper import IkStepper
from nullspace_balance.ik.subtasks import (
    HeightHold,
    JointLimitAvoidance,
    MinimumNorm,
    Subtask,
    SubtaskContext,
)
from nullspace_balance.model.build import build_model
from nullspace_balance.native import mujoco_c
from nullspace_balance.robot import SensorFrame

N, M = 7, 5
T_S = 0.006


@dataclass(frozen=True)
class Reference:
    dq_rad: np.ndarray
    mode: IkMode


def _daqp(p: IkProblem) -> np.ndarray | None:
    """daqp on copies of the problem: bounds first, then the equality rows (sense 5)."""
    n, m = p.n_joints, p.n_equality_rows
    sense = np.zeros(n + m, dtype=c_int)
    sense[n:] = 5
    bu = np.concatenate([p.ub, p.d])
    bl = np.concatenate([p.lb, p.d])
    x, _f, flag, _info = daqp.solve(np.array(p.H), np.array(p.g), np.array(p.C), bu, bl, sense)
    return np.array(x) if flag == 1 else None


def reference_step(
    J: np.ndarray,
    dx: np.ndarray,
    conditions: list[LinearCondition],
    lo: np.ndarray,
    hi: np.ndarray,
    s: IkSolverSettings,
) -> Reference:
    """The paper's step, plainly: equality QP; main task into the cost if the equality is
    ill-conditioned or the QP fails; hold if that fails too (end of sec. 3)."""
    if (
        not (np.isfinite(J).all() and np.isfinite(dx).all())
        or np.isnan(lo).any()
        or np.isnan(hi).any()
    ):
        return Reference(np.where(lo <= hi, np.clip(0.0, lo, hi), 0.0), IkMode.HOLD)
    main = LinearCondition(J, dx, s.soft_main_task_weight, "main_task")
    if np.linalg.svd(J, compute_uv=False)[-1] >= s.singular_value_threshold:
        hard = build_ik_problem(main, conditions, lo, hi, damping=s.damping)
        x = _daqp(hard)
        if x is not None:
            dq = np.clip(x, lo, hi)
            ok = np.linalg.norm(x - dq) <= s.bound_tolerance
            if ok and np.abs(J @ dq - dx).max() <= s.equality_tolerance:
                return Reference(dq, IkMode.HARD)
    if (lo > hi).any():
        return Reference(np.where(lo <= hi, np.clip(0.0, lo, hi), 0.0), IkMode.HOLD)
    soft = build_ik_problem(
        main, conditions, lo, hi, damping=s.soft_damping, main_task_in_cost=True
    )
    x = _daqp(soft)
    if x is None:
        return Reference(np.clip(0.0, lo, hi), IkMode.HOLD)
    return Reference(np.clip(x, lo, hi), IkMode.SOFT)


def _assert_same(step: IkStep, ref: Reference, atol: float = 1e-10) -> None:
    assert step.mode is ref.mode, step.solver_status
    np.testing.assert_allclose(step.dq_rad, ref.dq_rad, rtol=0, atol=atol)


def _random_case(
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, list[LinearCondition], np.ndarray, np.ndarray]:
    J = rng.standard_normal((M, N))
    kind = rng.integers(4)
    if kind == 0:  # (nearly) singular main task: SOFT by the conditioning test
        J[4] = J[3] + 1e-6 * rng.standard_normal(N)
    dx = (0.02 if kind == 1 else 0.002) * rng.standard_normal(M)  # kind 1: often infeasible
    conditions = [
        LinearCondition(
            rng.standard_normal((k, N)), 0.01 * rng.standard_normal(k), float(w), f"c{k}"
        )
        for k, w in zip(
            rng.integers(1, 8, rng.integers(0, 4)), rng.uniform(0.05, 3.0, 3), strict=False
        )
    ]
    width = 0.009 * rng.uniform(0.3, 1.0, N)
    lo, hi = -width, width.copy()
    if kind == 2:  # a joint beyond its soft limit: the bounds exclude 0
        lo[0], hi[0] = 0.001, 0.004
    return J, dx, conditions, lo, hi


def test_solver_equals_reference_on_random_problems(kernels: str) -> None:
    rng = np.random.default_rng(0)
    settings = IkSolverSettings(kernels=kernels)
    solver = IkSolver(N, M, settings)
    modes = {m: 0 for m in IkMode}
    for _ in range(600):
        J, dx, conditions, lo, hi = _random_case(rng)
        step = solver.solve(J, dx, conditions, lo, hi)
        _assert_same(step, reference_step(J, dx, conditions, lo, hi, settings))
        modes[step.mode] += 1
    assert modes[IkMode.HARD] > 100 and modes[IkMode.SOFT] > 50  # both branches exercised


def test_non_finite_input_matches_reference_hold(kernels: str) -> None:
    rng = np.random.default_rng(1)
    settings = IkSolverSettings(kernels=kernels)
    solver = IkSolver(N, M, settings)
    for target in ("J", "dx", "lo"):
        J, dx, conditions, lo, hi = _random_case(rng)
        {"J": J, "dx": dx, "lo": lo}[target][1] = np.nan
        step = solver.solve(J, dx, conditions, lo, hi)
        _assert_same(step, reference_step(J, dx, conditions, lo, hi, settings))
        assert np.isfinite(step.dq_rad).all()


class _Opaque:
    """A subtask seen only through `rows` (no RowWriter): forces the general path."""

    def __init__(self, inner: Subtask) -> None:
        self.inner = inner
        self.name = inner.name

    def rows(self, ctx: SubtaskContext) -> LinearCondition | None:
        return self.inner.rows(ctx)


@pytest.fixture(scope="module", params=["iiwa14", "panda"])
def kin(request: pytest.FixtureRequest) -> ArmKinematics:
    """The controller's kinematics of each arm the package ships."""
    return ArmKinematics(build_model(load_config(overrides=[f"robot.name={request.param}"])))


def _stepper(kin: ArmKinematics, settings: IkSolverSettings) -> tuple[IkStepper, JointStepBounds]:
    lo, hi = kin.model.jnt_range[kin.index.arm_qpos].T
    bounds = JointStepBounds(lo, hi, np.full(N, 1.5), T_S)
    return IkStepper(kin, IkSolver(N, M, settings), bounds, T_S), bounds


def test_preallocated_stack_equals_general_path_bitwise_and_reference(
    kin: ArmKinematics, kernels: str
) -> None:
    rng = np.random.default_rng(2)
    settings = IkSolverSettings(kernels=kernels)
    fast, bounds = _stepper(kin, settings)
    general, _ = _stepper(kin, settings)
    native = fast._native is not None  # the native step (numba kernels calling libmujoco)
    assert native == (kernels == "numba" and mujoco_c() is not None)
    lo_q, hi_q = kin.model.jnt_range[kin.index.arm_qpos].T
    stack: list[Subtask] = [
        MinimumNorm(0.3),
        HeightHold(z0_m=1.0, weight=0.5, gain=0.2),
        JointLimitAvoidance(lo_q, hi_q, weight=0.2),
    ]
    opaque = [_Opaque(s) for s in stack]
    for i in range(150):
        q = lo_q + (hi_q - lo_q) * rng.uniform(0.03, 0.97, N)  # some beyond the soft limits
        kin.update(q)
        task = MainTask(kin.flange.R_world @ _small_rotation(rng), 0.5, T_S)
        x_d = kin.flange.p_world_m[:2] + 0.01 * rng.standard_normal(2)
        v = 0.3 * rng.standard_normal(2)
        frame = SensorFrame(i * T_S, q, np.zeros(N), np.zeros(N), np.zeros(2), True)
        a = fast.step(q, task, stack[: 1 + i % 3], frame, x_d, v)
        b = general.step(q, task, opaque[: 1 + i % 3], frame, x_d, v)
        assert fast._plan is not None and general._plan is None  # the two paths ran
        assert a.mode is b.mode
        if native:  # H, g summed in the kernel's order, not BLAS's: equal to round-off
            np.testing.assert_allclose(a.dq_rad, b.dq_rad, rtol=1e-10, atol=1e-15)
        else:
            assert np.array_equal(a.dq_rad, b.dq_rad)
        kin.update(q)
        rows = task.rows(kin, x_d, v)
        ctx = SubtaskContext(frame.t_s, q, kin, frame, T_S, None)
        conditions = [c for c in (s.rows(ctx) for s in stack[: 1 + i % 3]) if c is not None]
        lo, hi = bounds(q)
        _assert_same(a, reference_step(rows.J_main, rows.dx_main, conditions, lo, hi, settings))


def _small_rotation(rng: np.random.Generator) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(0.03 * rng.standard_normal(3)).as_matrix()


@dataclass(frozen=True)
class _Frame:
    """One recorded IK step: the QP's inputs (copied) and the step it gave."""

    J: np.ndarray
    dx: np.ndarray
    conditions: list[LinearCondition]
    lo: np.ndarray
    hi: np.ndarray
    step: IkStep
    preallocated: bool


def _record(
    monkeypatch: pytest.MonkeyPatch, scenario: str, duration_s: float, robot: str
) -> list[_Frame]:
    """Every IK step of a short closed-loop run. General path: the inputs `IkSolver.solve` got.
    Preallocated path: the rows recomputed at the step's configuration by the general code
    (`MainTask.rows`, `JointStepBounds`, the `rows` of copies of the subtasks taken before the
    step, so that a stateful one is stepped once)."""
    from nullspace_balance.scenarios.base import RunRequest
    from nullspace_balance.scenarios.catalogue import get_scenario

    frames: list[_Frame] = []
    general: list[tuple] = []
    solve, step = IkSolver.solve, IkStepper.step

    def record_solve(self, J, dx, conditions, lo, hi):  # type: ignore[no-untyped-def]
        result = solve(self, J, dx, conditions, lo, hi)
        general.append((J.copy(), dx.copy(), list(conditions), lo.copy(), hi.copy()))
        return result

    def record_step(self, q, task, stack, frame, x_d, xd_dot, tau_ext=None, obstacles=None):  # type: ignore[no-untyped-def]
        before = len(general)
        q0, x0, v0 = q.copy(), np.array(x_d, dtype=float), np.array(xd_dot, dtype=float)
        twins = copy.deepcopy(list(stack))  # a stateful subtask (touch) steps once per step
        result = step(self, q, task, stack, frame, x_d, xd_dot, tau_ext, obstacles)
        if len(general) > before:
            frames.append(_Frame(*general[-1], result, False))
            return result
        kin = self.kinematics
        kin.update(q0)
        rows = task.rows(kin, x0, v0)
        measured = None if obstacles is None else obstacles(frame.t_s)
        ctx = SubtaskContext(frame.t_s, q0, kin, frame, self.sample_time_s, tau_ext, measured)
        conditions = [c for c in (s.rows(ctx) for s in twins) if c is not None]
        lo, hi = self.bounds(q0)
        frames.append(_Frame(rows.J_main, rows.dx_main, conditions, lo, hi, result, True))
        return result

    monkeypatch.setattr(IkSolver, "solve", record_solve)
    monkeypatch.setattr(IkStepper, "step", record_step)
    # the controller's fused step calls the IK's kernel itself, not `IkStepper.step`: off here
    # (it equals the staged step: tests/controller/test_fused_step.py)
    monkeypatch.setattr(NullspaceBalanceController, "_step_fused", lambda self, frame, t0: None)
    chosen = get_scenario(scenario)
    config = load_config(None, [f"robot.name={robot}"], extra=chosen.config_defaults)
    chosen.run(RunRequest(config=config, seed=0, duration_s=duration_s))
    monkeypatch.undo()
    return frames


@pytest.mark.acceptance
@pytest.mark.parametrize(
    ("scenario", "duration_s", "robot"),
    [("stabilize", 1.5, "iiwa14"), ("interact", 7.0, "iiwa14"), ("stabilize", 1.5, "panda")],
)
def test_recorded_frames_equal_reference(
    monkeypatch: pytest.MonkeyPatch, scenario: str, duration_s: float, robot: str
) -> None:
    frames = _record(monkeypatch, scenario, duration_s, robot)
    assert len(frames) >= round(duration_s / T_S) - 1
    settings = ik_solver_settings_from_config(load_config())
    for f in frames:
        ref = reference_step(f.J, f.dx, f.conditions, f.lo, f.hi, settings)
        _assert_same(f.step, ref, atol=1e-10)
    preallocated = sum(f.preallocated for f in frames)
    assert preallocated == len(frames)  # every subtask of the stack factory is a RowWriter
    if scenario != "stabilize":
        names = {c.name for f in frames for c in f.conditions}
        assert {"touch", "command", "avoid"} <= {n.split("_")[0] for n in names}, names


def test_preallocated_fallbacks_equal_general_path(kin: ArmKinematics) -> None:
    """SOFT (an unreachable target) from the preallocated path is the general path's step, bit
    for bit, with the same reason; at a NaN joint the general path raises (a subtask refuses
    non-finite rows) and the preallocated one holds."""
    settings = IkSolverSettings()
    fast, _ = _stepper(kin, settings)
    general, _ = _stepper(kin, settings)
    q = np.array(kin.model.key("home").qpos[kin.index.arm_qpos])
    kin.update(q)
    task = MainTask(kin.flange.R_world, 0.5, T_S)
    x_d = kin.flange.p_world_m[:2] + 0.3
    frame = SensorFrame(0.0, q, np.zeros(N), np.zeros(N), np.zeros(2), True)
    stack: list[Subtask] = [MinimumNorm(0.3), HeightHold(z0_m=1.0, weight=0.5)]
    opaque = [_Opaque(s) for s in stack]
    a = fast.step(q, task, stack, frame, x_d, np.zeros(2))
    b = general.step(q, task, opaque, frame, x_d, np.zeros(2))
    assert fast._plan is not None and general._plan is None
    assert a.mode is b.mode is IkMode.SOFT
    assert np.array_equal(a.dq_rad, b.dq_rad) and a.solver_status == b.solver_status
    q_nan = q.copy()
    q_nan[2] = np.nan
    with pytest.raises(IkInputError, match="height_hold"):
        general.step(q_nan, task, opaque, frame, x_d, np.zeros(2))
    held = fast.step(q_nan, task, stack, frame, x_d, np.zeros(2))
    assert held.mode is IkMode.HOLD and "J_main contains NaN" in held.solver_status
    assert np.array_equal(held.dq_rad, np.zeros(N))  # NaN bounds at joint 2, 0 elsewhere


@dataclass
class _ArrayEqual:
    """A subtask whose == compares arrays (a plain dataclass): no truth value for the stack test."""

    gains: np.ndarray
    name: str = "array_equal"

    def reset(self) -> None:
        """Stateless."""

    def rows(self, ctx: SubtaskContext) -> LinearCondition | None:
        return None


def test_stack_changes_are_seen_by_identity(kin: ArmKinematics) -> None:
    fast, _ = _stepper(kin, IkSolverSettings())
    q = np.array(kin.model.key("home").qpos[kin.index.arm_qpos])
    kin.update(q)
    task = MainTask(kin.flange.R_world, 0.5, T_S)
    frame = SensorFrame(0.0, q, np.zeros(N), np.zeros(N), np.zeros(2), True)
    x_d = kin.flange.p_world_m[:2].copy()
    stack: list[Subtask] = [MinimumNorm(0.3), HeightHold(z0_m=1.0, weight=0.5)]
    fast.step(q, task, stack, frame, x_d, np.zeros(2))
    first = fast._plan
    stack[1] = HeightHold(z0_m=1.2, weight=0.5)  # replaced in place: a new plan, new rows
    step = fast.step(q, task, stack, frame, x_d, np.zeros(2))
    assert first is not None and fast._plan is not None and fast._plan is not first
    kin.update(q)
    ctx = SubtaskContext(0.0, q, kin, frame, T_S)
    conditions = [s.rows(ctx) for s in stack]
    reference = IkSolver(N, M).solve(*_main_rows(kin, task, x_d), conditions, *fast.bounds(q))
    assert np.array_equal(step.dq_rad, reference.dq_rad)
    for _ in range(2):  # equal-looking new objects each step: compared by identity, no error
        fast.step(q, task, [_ArrayEqual(np.ones(2))], frame, x_d, np.zeros(2))


def _main_rows(
    kin: ArmKinematics, task: MainTask, x_d: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    rows = task.rows(kin, x_d, np.zeros(2))
    return rows.J_main, rows.dx_main


def test_stepper_bounds_equal_joint_step_bounds_bitwise(kin: ArmKinematics, kernels: str) -> None:
    """The bounds the preallocated step writes (numba's `step_bounds` on that path) are eq. 18's
    `JointStepBounds.write`, bit for bit: inside the soft range, beyond both soft limits, beyond
    the hard ones, and NaN joints (NaN bounds)."""
    rng = np.random.default_rng(5)
    stepper, bounds = _stepper(kin, IkSolverSettings(kernels=kernels))
    assert (stepper._bounds_kernel is not None) == (kernels == "numba")  # the path asked for
    lo_q, hi_q = kin.model.jnt_range[kin.index.arm_qpos].T
    task = MainTask(np.eye(3), 0.5, T_S)
    seen = []
    for i in range(60):
        q = lo_q + (hi_q - lo_q) * rng.uniform(-0.1, 1.1, N)
        if i % 10 == 3:
            q[i % N] = np.nan
        frame = SensorFrame(i * T_S, q, np.zeros(N), np.zeros(N), np.zeros(2), True)
        stepper.step(q, task, [MinimumNorm(0.3)], frame, np.zeros(2), np.zeros(2))
        assert stepper._plan is not None  # the preallocated path: its bounds are these arrays
        seen.append((stepper._lo.copy(), stepper._hi.copy()))
        lo, hi = np.empty(N), np.empty(N)
        bounds.write(q, lo, hi)
        np.testing.assert_array_equal(seen[-1][0], lo)
        np.testing.assert_array_equal(seen[-1][1], hi)
    assert len(seen) == 60 and np.isnan(seen[3][0]).any()


def test_main_task_rows_on_both_paths_equal_the_rotation_vector(
    kin: ArmKinematics, kernels: str
) -> None:
    """MainTask.write_rows with the stepper's kernel (numba's `main_task_rows`) against `rows` on
    the numpy path (MuJoCo's quaternion functions) and an independent oracle (scipy's rotation
    vector of R_d R^T): small errors as in the loop and large ones up to near pi, which take each
    of the quaternion's four branches."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(9)
    stepper, _ = _stepper(kin, IkSolverSettings(kernels=kernels))
    assert (stepper._main_kernel is not None) == (kernels == "numba")  # the path asked for
    lo_q, hi_q = kin.model.jnt_range[kin.index.arm_qpos].T
    J, dx = np.empty((M, N)), np.empty(M)
    for i in range(200):
        q = lo_q + (hi_q - lo_q) * rng.uniform(0.05, 0.95, N)
        kin.update(q)
        axis = rng.standard_normal(3)
        angle = (0.02 if i % 2 else 3.1) * rng.uniform(0.0, 1.0)
        R_err = Rotation.from_rotvec(angle * axis / np.linalg.norm(axis)).as_matrix()
        task = MainTask(R_err @ kin.flange.R_world, 0.5, T_S)
        x_d, v = rng.standard_normal(2), rng.standard_normal(2)
        ref = task.rows(kin, x_d, v)
        e = task.write_rows(kin, x_d, v, J, dx, stepper._main_kernel)
        np.testing.assert_allclose(dx, ref.dx_main, rtol=1e-12, atol=1e-14)
        np.testing.assert_array_equal(J, ref.J_main)
        assert e == tuple(ref.position_error_xy_m.tolist())
        oracle = Rotation.from_matrix(task.R_desired @ kin.flange.R_world.T).as_rotvec()
        np.testing.assert_allclose(dx[2:] / 0.5, oracle, atol=1e-10)


def test_native_kinematics_update_is_the_bindings_bitwise(kin: ArmKinematics) -> None:
    """`ArmKinematics.use_native`: the update's MuJoCo calls from a kernel give the bindings'
    data, pose and Jacobian bit for bit (a NaN joint included)."""
    pytest.importorskip("numba")
    if mujoco_c() is None:
        pytest.skip("libmujoco's functions are not found")
    native = ArmKinematics(kin.model)
    assert native.use_native()
    plain = ArmKinematics(kin.model)
    rng = np.random.default_rng(11)
    lo_q, hi_q = kin.model.jnt_range[kin.index.arm_qpos].T
    for i in range(40):
        q = lo_q + (hi_q - lo_q) * rng.uniform(0.0, 1.0, N)
        if i == 7:
            q[3] = np.nan
        native.update(q)
        plain.update(q)
        for field in ("qpos", "xpos", "xmat", "site_xpos", "site_xmat", "cdof", "subtree_com"):
            np.testing.assert_array_equal(getattr(native.data, field), getattr(plain.data, field))
        np.testing.assert_array_equal(native.flange_jacobian(), plain.flange_jacobian())
        np.testing.assert_array_equal(native.flange.R_world, plain.flange.R_world)
        assert native.q_rad is not q and np.array_equal(native.q_rad, q, equal_nan=True)


def test_native_step_equals_the_numpy_preallocated_step(kin: ArmKinematics) -> None:
    """The native step (`IkStepper._native_step`: kinematics, rows, cost and bounds in numba
    kernels calling libmujoco; a stack partly written by Python too) against the numpy path's
    preallocated step: J_main, the subtask rows and the bounds bit for bit, dx_main, H, g and
    the step to round-off (1e-12 rad); HARD, SOFT and HOLD (a NaN joint) alike."""
    pytest.importorskip("numba")
    if mujoco_c() is None:
        pytest.skip("libmujoco's functions are not found")
    kin_native = ArmKinematics(kin.model)
    kin_plain = ArmKinematics(kin.model)
    lo_q, hi_q = kin.model.jnt_range[kin.index.arm_qpos].T
    bounds = JointStepBounds(lo_q, hi_q, np.full(N, 1.5), T_S)
    fast = IkStepper(kin_native, IkSolver(N, M, IkSolverSettings(kernels="numba")), bounds, T_S)
    plain = IkStepper(kin_plain, IkSolver(N, M, IkSolverSettings()), bounds, T_S)
    assert fast._native is not None and plain._native is None
    assert (fast._direct is not None) == (quadprog_c() is not None)  # daqp_quadprog directly
    rng = np.random.default_rng(12)
    stacks: list[list[Subtask]] = [
        [MinimumNorm(0.3), HeightHold(z0_m=1.0, weight=0.5, gain=0.2)],  # fused
        [MinimumNorm(0.3), HeightHold(z0_m=0.9, weight=0.3), JointLimitAvoidance(lo_q, hi_q)],
        [HeightHold(z0_m=1.1, weight=0.4), MinimumNorm(1.0), HeightHold(z0_m=0.8, weight=0.2)],
    ]
    modes = {m: 0 for m in IkMode}
    for i in range(120):
        q = lo_q + (hi_q - lo_q) * rng.uniform(0.03, 0.97, N)
        if i % 40 == 5:
            q[i % N] = np.nan
        kin.update(q)
        R = kin.flange.R_world if np.isfinite(q).all() else np.eye(3)
        task = MainTask(R @ _small_rotation(rng), 0.5, T_S)
        far = i % 9 == 4  # an unreachable target: SOFT
        x_d = np.nan_to_num(kin.flange.p_world_m[:2]) + (
            0.3 if far else 0.01
        ) * rng.standard_normal(2)
        v = 0.3 * rng.standard_normal(2)
        frame = SensorFrame(i * T_S, q, np.zeros(N), np.zeros(N), np.zeros(2), True)
        stack = stacks[(i // 10) % 3]
        a = fast.step(q, task, stack, frame, x_d, v)
        b = plain.step(q, task, stack, frame, x_d, v)
        assert fast._plan is not None and plain._plan is not None
        assert fast._fused == (stack is not stacks[1])  # joint-limit rows: Python writes them
        np.testing.assert_array_equal(fast._J, plain._J)
        np.testing.assert_allclose(fast._dx, plain._dx, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(fast._lo, plain._lo)
        np.testing.assert_array_equal(fast._hi, plain._hi)
        np.testing.assert_array_equal(fast._plan.W, plain._plan.W)
        np.testing.assert_array_equal(fast._plan.Ws, plain._plan.Ws)
        np.testing.assert_allclose(fast._plan.H, plain._plan.H, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(fast._plan.g, plain._plan.g, rtol=1e-13, atol=1e-18)
        assert a.mode is b.mode, (a.solver_status, b.solver_status)
        # |dq| <= 9e-3 rad; SOFT's w_main^2 = 1e6 amplifies dx's round-off to about 1e-13
        np.testing.assert_allclose(a.dq_rad, b.dq_rad, rtol=0, atol=1e-12)
        assert a.solver_status == b.solver_status or a.mode is not IkMode.HARD
        if a.mode is IkMode.HARD:  # daqp (called directly where offered) on the step's own QP
            bu, bl = fast.solver._backend.hard_bounds  # type: ignore[attr-defined]
            sense = fast.solver._backend.hard_sense  # type: ignore[attr-defined]
            x, _f, flag, info = daqp.solve(fast._plan.H, fast._plan.g, fast._J, bu, bl, sense)
            assert flag == 1 and a.iterations == info["iterations"]
            assert np.array_equal(a.dq_rad, np.minimum(np.maximum(x, fast._lo), fast._hi))
        modes[a.mode] += 1
    assert min(modes.values()) > 0, modes
