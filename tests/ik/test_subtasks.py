"""Subtasks of eq. 19-28: Jacobians, signs, staleness, and that none of them touches the main task."""

from __future__ import annotations

import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.devices.base import DeviceSample, ScriptedDevice, fresh_value
from nullspace_balance.ik.bounds import joint_step_bounds
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.linear import IkMode
from nullspace_balance.ik.main_task import MainTask
from nullspace_balance.ik.solve import IkSolver
from nullspace_balance.ik.subtasks import (
    CommandedFrameMotion,
    HeightHold,
    JointLimitAvoidance,
    MinimumNorm,
    SubtaskContext,
    TouchYield,
    deadband,
)
from nullspace_balance.model.build import ModelIndex, build_model
from nullspace_balance.model.spec import load_robot_spec
from nullspace_balance.robot import SensorFrame

JOINT_VELOCITY_LIMITS_RAD_S = load_robot_spec("iiwa14").qd_max_rad_s

T_S = 0.006


@pytest.fixture(scope="module")
def kin() -> ArmKinematics:
    return ArmKinematics(build_model(load_config()))


def _home(kin: ArmKinematics) -> np.ndarray:
    return np.array(kin.model.key("home").qpos[kin.index.arm_qpos])


def _frame(q: np.ndarray, t_s: float = 1.0) -> SensorFrame:
    return SensorFrame(t_s, q, np.zeros(7), np.zeros(7), np.zeros(2), True)


def _ctx(
    kin: ArmKinematics,
    q: np.ndarray,
    t_s: float = 1.0,
    tau_ext_nm: np.ndarray | None = None,
    obstacles_m: list[np.ndarray] | None = None,
) -> SubtaskContext:
    """A step's context at q; with `obstacles_m`, their distances as the controller measures them."""
    from nullspace_balance.ik.distance import nearest_obstacle_distance

    kin.update(q)
    obstacles = None
    if obstacles_m is not None:
        obstacles = tuple(
            nearest_obstacle_distance(kin, obstacles_m, kin.index.arm_geoms[1:], 0.15)
        )
    return SubtaskContext(t_s, q, kin, _frame(q, t_s), T_S, tau_ext_nm, obstacles)


def test_body_jacobian_matches_finite_differences(kin: ArmKinematics) -> None:
    body = kin.model.body("link4").id
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = _home(kin) + rng.uniform(-0.4, 0.4, 7)
        kin.update(q)
        J = kin.body_jacobian(body)
        fd = np.zeros((3, 7))
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = 1e-6
            kin.update(q + dq)
            plus = kin.data.xpos[body].copy()
            kin.update(q - dq)
            minus = kin.data.xpos[body].copy()
            fd[:, j] = (plus - minus) / 2e-6
        np.testing.assert_allclose(J[:3], fd, atol=1e-8)


def _solve(
    kin: ArmKinematics,
    q: np.ndarray,
    subtasks: list[object],
    ee_moving: bool = True,
    tau_ext_nm: np.ndarray | None = None,
) -> tuple[np.ndarray, object]:
    ctx = _ctx(kin, q, tau_ext_nm=tau_ext_nm)
    main = MainTask(kin.flange.R_world, 0.5, T_S)
    offset = np.array([0.001, -0.0005]) if ee_moving else np.zeros(2)
    velocity = np.array([0.05, 0.02]) if ee_moving else np.zeros(2)
    rows = main.rows(kin, kin.flange.p_world_m[:2] + offset, velocity)
    conditions = [c for c in (s.rows(ctx) for s in subtasks) if c is not None]  # type: ignore[attr-defined]
    idx = ModelIndex.of(kin.model)
    lo, hi = joint_step_bounds(q, idx.q_min_rad, idx.q_max_rad, JOINT_VELOCITY_LIMITS_RAD_S, T_S)
    step = IkSolver(7, 5).solve(rows.J_main, rows.dx_main, conditions, lo, hi)
    return rows.J_main @ step.dq_rad, step


def test_no_subtask_changes_the_main_task_rows(kin: ArmKinematics) -> None:
    q = _home(kin)
    kin.update(q)
    teach = ScriptedDevice("teach", lambda t: np.array([0.05, 0.15, -0.05, 0, 0, 0]))
    f_n = np.array([0.0, 20.0, 0.0])
    J4 = kin.body_jacobian(kin.model.body("link4").id)[:3]
    idx = ModelIndex.of(kin.model)
    stacks = [
        [MinimumNorm()],
        [MinimumNorm(0.1), CommandedFrameMotion(teach, kin.model.body("link4").id, 3.0, 0.1)],
        [MinimumNorm(0.1), TouchYield(np.full(7, 3e-3), 1.0, 3.0)],
        [MinimumNorm(0.1), HeightHold(z0_m=0.9, weight=5.0)],
        [MinimumNorm(0.1), JointLimitAvoidance(idx.q_min_rad, idx.q_max_rad, weight=2.0)],
    ]
    tau_push = -J4.T @ f_n  # what the estimator reports for a 20 N push (paper sign)
    results = [_solve(kin, q, s, tau_ext_nm=tau_push) for s in stacks]
    for main_rows, step in results:
        assert step.mode is IkMode.HARD  # type: ignore[attr-defined]
        np.testing.assert_allclose(main_rows, results[0][0], atol=1e-9)
    # ... while each subtask does move the arm differently in its nullspace
    dqs = [r[1].dq_rad for r in results]  # type: ignore[attr-defined]
    for dq in dqs[1:]:
        assert np.linalg.norm(dq - dqs[0]) > 1e-5


def test_touch_sign_makes_the_elbow_yield_along_the_push(kin: ArmKinematics) -> None:
    q = _home(kin)
    kin.update(q)
    body = kin.model.body("link4").id
    J4 = kin.body_jacobian(body)[:3]
    for direction in ([0.0, 1.0, 0.0], [0.0, -1.0, 0.0]):
        f_n = 20.0 * np.array(direction)
        tau_ext = -J4.T @ f_n  # paper sign: tau_sens - tau_nom = -J^T F
        touch = TouchYield(np.full(7, 3e-3), 0.5, 3.0)
        assert touch.rows(_ctx(kin, q)) is None  # no estimate: inactive
        cond = touch.rows(_ctx(kin, q, tau_ext_nm=tau_ext))
        assert cond is not None
        assert np.allclose(cond.a, -3e-3 * deadband(tau_ext, 0.5))
        # with only the touch row (no main task) the elbow moves along F
        elbow_step = J4 @ cond.a
        assert elbow_step @ f_n > 0.0
        # and through the constrained IK (main task kept) it still yields along F
        main_rows, step = _solve(
            kin, q, [MinimumNorm(0.1), touch], ee_moving=False, tau_ext_nm=tau_ext
        )
        np.testing.assert_allclose(main_rows, 0.0, atol=1e-9)  # the TCP holds
        elbow_move = J4 @ step.dq_rad  # type: ignore[attr-defined]
        assert elbow_move @ f_n / (np.linalg.norm(elbow_move) * 20.0) > 0.7


def test_deadband_is_continuous_and_zero_inside() -> None:
    v = np.array([-3.0, -1.0, -0.5, 0.0, 0.4, 1.0, 2.5])
    np.testing.assert_allclose(deadband(v, 1.0), [-2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.5])


def test_stale_device_zeroes_the_command_subtask(kin: ArmKinematics) -> None:
    q = _home(kin)
    teach = ScriptedDevice("teach", lambda t: np.array([0.0, 0.1, 0.0, 0, 0, 0]), stop_s=1.0)
    sub = CommandedFrameMotion(teach, kin.model.body("link4").id, weight=3.0, timeout_s=0.1)
    live = sub.rows(_ctx(kin, q, t_s=0.95))
    assert np.allclose(live.a, [0.0, 0.1 * T_S, 0.0])
    stale = sub.rows(_ctx(kin, q, t_s=1.2))
    assert np.all(stale.a == 0.0)
    assert fresh_value(teach, 1.05, 0.1) is not None
    assert fresh_value(teach, 1.2, 0.1) is None


def test_fresh_value_rejects_non_finite_samples() -> None:
    class Broken:
        name = "broken"

        def latest(self, t_s: float) -> DeviceSample:
            return DeviceSample(t_s, np.array([np.nan, 0.0, 0.0]))

    assert fresh_value(Broken(), 1.0, 0.1) is None


def test_joint_limit_gradient_matches_finite_differences(kin: ArmKinematics) -> None:
    idx = ModelIndex.of(kin.model)
    sub = JointLimitAvoidance(idx.q_min_rad, idx.q_max_rad)
    q = _home(kin) + 0.3
    g = sub.gradient(q)
    fd = np.array([(sub.cost(q + e * 1e-6) - sub.cost(q - e * 1e-6)) / 2e-6 for e in np.eye(7)])
    np.testing.assert_allclose(g, fd, atol=1e-6)
    # eq. 19: a = -step * gradient points toward mid-range
    assert np.all(
        np.sign(sub.rows(_ctx(kin, q)).a) == -np.sign(q - 0.5 * (idx.q_min_rad + idx.q_max_rad))
    )


def test_user_subtasks_yield_to_a_near_obstacle(kin: ArmKinematics) -> None:
    from nullspace_balance.ik.subtasks import YieldToAvoidance

    q = _home(kin)
    kin.update(q)
    elbow = kin.data.xpos[kin.model.body("link4").id].copy()
    factors = []
    for offset_m, expected in ((0.5, 1.0), (0.27, None), (0.255, None), (0.0, 0.0)):
        obstacle = elbow + np.array([0.0, offset_m, 0.0])
        teach = ScriptedDevice("teach", lambda t: np.array([0.0, 0.1, 0.0, 0, 0, 0]))
        command = CommandedFrameMotion(teach, kin.model.body("link4").id, 3.0, 0.1)
        gated = YieldToAvoidance(command, 0.15, floor=0.8)
        ctx = _ctx(kin, q, obstacles_m=[obstacle])
        cond = gated.rows(ctx)
        d = ctx.nearest_obstacle_m
        factor = float(np.clip((d - 0.12) / 0.03, 0.0, 1.0)) if d < 0.15 else 1.0
        if expected is not None:
            assert gated.last_factor == expected
        assert cond is not None and cond.weight == pytest.approx(3.0 * factor)
        factors.append(factor)
    assert factors[0] == 1.0 and factors[-1] == 0.0 and 0.0 < min(factors[1:3]) < 1.0


def test_avoidance_gives_one_row_per_near_obstacle(kin: ArmKinematics) -> None:
    from nullspace_balance.ik.distance import nearest_obstacle_distance
    from nullspace_balance.ik.subtasks import CollisionAvoidance

    q = _home(kin)
    kin.update(q)
    elbow = kin.data.xpos[kin.model.body("link4").id].copy()
    near_a = elbow + np.array([0.0, 0.20, 0.0])
    near_b = elbow + np.array([0.0, -0.20, 0.05])
    far = elbow + np.array([0.0, 2.0, 0.0])
    geoms = kin.index.arm_geoms[1:]
    for positions, rows in (([near_a, near_b], 2), ([near_a, far], 1), ([far], 0)):
        avoid = CollisionAvoidance(0.15, 100.0, 0.3)
        cond = avoid.rows(_ctx(kin, q, obstacles_m=positions))
        if rows == 0:
            assert cond is None
            continue
        assert cond is not None and cond.A.shape == (rows, 7)
        # the step that satisfies these rows (eq. 27-28) moves every near obstacle's distance up
        before = [r.distance_m for r in nearest_obstacle_distance(kin, positions, geoms, 0.15)]
        dq = np.linalg.lstsq(cond.A, cond.a, rcond=None)[0]
        kin.update(q + dq)
        after = [r.distance_m for r in nearest_obstacle_distance(kin, positions, geoms, 0.15)]
        kin.update(q)
        for b, a in zip(before, after, strict=True):
            if b < 0.15:
                assert a > b


def _expected_rows(
    subtask: object, ctx: SubtaskContext, n_rows: int
) -> tuple[np.ndarray, np.ndarray]:
    """w A, w a of `rows` padded with zero rows to the RowWriter's row count (inactive: zeros)."""
    wA, wa = np.zeros((n_rows, 7)), np.zeros(n_rows)
    cond = subtask.rows(ctx)  # type: ignore[attr-defined]
    if cond is not None:
        k = cond.A.shape[0]
        wA[:k] = cond.A * cond.weight
        wa[:k] = cond.a * cond.weight
    return wA, wa


def test_every_subtask_writes_the_rows_of_its_condition(kin: ArmKinematics, kernels: str) -> None:
    """The preallocated path (`write_rows`, on either kernel path) of each subtask of the stack
    factory, plain and wrapped, active and inactive, equals w A, w a of its `rows` (zero rows where
    it has none), to 1e-10; a stateful subtask (touch's low-pass) is compared on a twin fed the
    same steps."""
    from nullspace_balance.ik.subtasks import (
        CollisionAvoidance,
        PausedWhileDeviceActive,
        YieldToAvoidance,
    )

    idx = ModelIndex.of(kin.model)
    body = kin.model.body("link4").id
    rng = np.random.default_rng(4)
    teach = ScriptedDevice("teach", lambda t: np.array([0.0, 0.1, 0.02, 0.1, 0, 0]), stop_s=1.3)
    silent = ScriptedDevice("silent", lambda t: np.zeros(6), start_s=10.0)

    def make(k: str) -> list[object]:
        touch = TouchYield(np.full(7, 0.01), 0.5, 2.0, smoothing_s=0.02, kernels=k)
        return [
            MinimumNorm(0.3),
            HeightHold(z0_m=1.0, weight=0.5, gain=0.2),
            JointLimitAvoidance(idx.q_min_rad, idx.q_max_rad, weight=0.2, kernels=k),
            CollisionAvoidance(0.15, 100.0, 0.3),
            CommandedFrameMotion(teach, body, 3.0, 0.1, kernels=k),
            CommandedFrameMotion(teach, body, 3.0, 0.1, mask=(0, 2, 4), kernels=k),
            YieldToAvoidance(
                CommandedFrameMotion(teach, body, 3.0, 0.1, mask=tuple(range(6)), kernels=k),
                0.15,
                floor=0.8,
            ),
            touch,
            YieldToAvoidance(
                PausedWhileDeviceActive(
                    TouchYield(np.full(7, 0.01), 0.5, 2.0, smoothing_s=0.02, kernels=k), teach, 0.1
                ),
                0.15,
            ),
            PausedWhileDeviceActive(TouchYield(np.full(7, 0.02), 0.3, 1.0, kernels=k), silent, 0.1),
        ]

    written, twins = make(kernels), make("python")
    assert (written[7]._kernel is not None) == (kernels == "numba")  # type: ignore[attr-defined]
    numba_paths = 0
    q0 = _home(kin)
    kin.update(q0)
    elbow = kin.data.xpos[body].copy()
    for i in range(60):
        q = q0 + 0.05 * rng.standard_normal(7)
        t_s = 1.0 + 0.006 * i  # the teach device falls silent at 1.3 s
        tau = None if i % 7 == 3 else 3.0 * rng.standard_normal(7)
        if tau is not None and i % 3 == 0:
            tau[i % 7] = 0.5  # on the dead-band's edge
            tau.setflags(write=False)  # as an estimator may hand it out
        offsets = [0.5, 0.2, 0.135, 0.11][i % 4]
        obstacles = None if i % 5 == 4 else [elbow + np.array([0.0, offsets, 0.0])]
        if i % 6 == 5:
            obstacles = [elbow + np.array([0.0, 0.13, 0.0]), elbow + np.array([0.0, -0.2, 0.1])]
        ctx = _ctx(kin, q, t_s, tau, obstacles)
        for s, twin in zip(written, twins, strict=True):
            k = s.row_count(7)  # type: ignore[attr-defined]
            wA, wa = np.full((k, 7), np.nan), np.full(k, np.nan)
            s.write_rows(ctx, wA, wa)  # type: ignore[attr-defined]
            eA, ea = _expected_rows(twin, ctx, k)
            np.testing.assert_allclose(wA, eA, rtol=1e-10, atol=1e-14, err_msg=twin.name)  # type: ignore[attr-defined]
            np.testing.assert_allclose(wa, ea, rtol=1e-10, atol=1e-14, err_msg=twin.name)  # type: ignore[attr-defined]
            assert getattr(s, "last_factor", 1.0) == getattr(twin, "last_factor", 1.0)
    for s in written[4:6]:
        numba_paths += any(v is not None for v in s._compiled.values())  # type: ignore[attr-defined]
    assert numba_paths == (2 if kernels == "numba" else 0)


def test_wrappers_of_a_plain_subtask_take_the_general_path() -> None:
    """A wrapper is a RowWriter only around a subtask with `write_weighted_rows`."""
    from nullspace_balance.ik.subtasks import PausedWhileDeviceActive, YieldToAvoidance

    class Plain:
        name = "plain"

        def reset(self) -> None:
            """Stateless."""

        def rows(self, ctx: SubtaskContext) -> None:
            return None

    silent = ScriptedDevice("silent", lambda t: np.zeros(6), start_s=10.0)
    for wrapper in (YieldToAvoidance(Plain(), 0.15), PausedWhileDeviceActive(Plain(), silent, 0.1)):
        assert getattr(wrapper, "write_rows", None) is None
        assert getattr(wrapper, "row_count", None) is None
    assert callable(YieldToAvoidance(MinimumNorm(), 0.15).__dict__.get("write_rows")) is False


def test_the_full_stack_runs_the_preallocated_path(kernels: str) -> None:
    """Every subtask `build_stack` makes (all interactions, joint limits on, touch paused while
    teaching or not) is a RowWriter, so the IK step plans the stack's rows once (`ik.stepper`)."""
    from nullspace_balance.controller.loop import NullspaceBalanceController
    from nullspace_balance.controller.stack import StackRequest
    from nullspace_balance.sim.plant import SimulatedRobot

    config = load_config(
        overrides=["interaction.joint_limit_weight=0.05", f"performance.kernels={kernels}"]
    )
    robot = SimulatedRobot(config, seed=0)
    frame = robot.read()
    teach = ScriptedDevice("teach", lambda t: np.array([0.0, 0.02, 0.0, 0.0, 0.0, 0.0]))
    tracker = ScriptedDevice("tracker", lambda t: np.array([[0.3, 0.4, 0.9]]))
    for pause in (False, True):
        controller = NullspaceBalanceController(config, robot.description)
        controller.reset(frame)
        controller.install(
            StackRequest(
                teach_device=teach, touch=True, tracker=tracker, pause_touch_while_teaching=pause
            )
        )
        assert len(controller.subtasks) == 6
        for s in controller.subtasks:
            assert callable(getattr(s, "write_rows", None)), s.name
        controller.step(robot.read())
        stepper = controller.ik._stepper
        assert stepper._plan is not None
        assert stepper._plan.W.shape[0] == 7 + 7 + 1 + 7 + 3 + 3 + 7  # damping, rows, 3 obstacles
