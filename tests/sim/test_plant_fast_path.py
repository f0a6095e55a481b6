"""The plant's preallocated 1 kHz loop equals a plain implementation of the same physics step, bit
for bit: encoder and velocity noise (two draws of n), the linear interpolation of the setpoint,
computed torque + PID on the nominal model, friction and the motor inertia between the motor and
the link-side torque sensor (`motor_side_torque_nm`), the tilt sensor's history; and the compiled
control cycle (`kernels.physics_cycle`, libmujoco called from one kernel per period) equals the
numpy path bit for bit."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.model.build import ModelIndex
from nullspace_balance.robot import JointCommand
from nullspace_balance.sim.model_error import MotorSideTorque, motor_side_torque_nm
from nullspace_balance.sim.plant import SimulatedRobot
from nullspace_balance.sim.sensors import noisy


def _plain_torque(robot: SimulatedRobot, q, qd, q_d, qd_d, integral):  # type: ignore[no-untyped-def]
    """tau = M (kp e + kd (qd_d - qd) + ki int e) + c + g on the nominal model, clipped."""
    jc = robot._joint_controller
    g = jc.gains
    e = q_d - q
    acc = g.kp_1_s2 * e + g.kd_1_s * (
        (qd_d if g.velocity_feedforward else np.zeros_like(qd_d)) - qd
    )
    if g.ki_1_s3 > 0.0:
        integral[:] = np.clip(
            integral + e * jc._dt, -g.integral_limit_rad_s, g.integral_limit_rad_s
        )
        acc = acc + g.ki_1_s3 * integral
    model = jc._model
    data = mujoco.MjData(model)
    data.eq_active[:] = 0
    ix = ModelIndex.of(model)
    data.qpos[:] = jc._data.qpos  # the hinges as the controller holds them
    data.qpos[ix.arm_qpos] = q
    data.qvel[ix.arm_dof] = qd
    data.qacc[:] = 0.0
    data.qacc[ix.arm_dof] = acc
    mujoco.mj_inverse(model, data)
    tau = data.qfrc_inverse[ix.arm_dof]
    return np.clip(tau, -robot.spec.tau_max_nm, robot.spec.tau_max_nm)


def _plain_physics_step(robot: SimulatedRobot, k: int, start, end, integral) -> np.ndarray:  # type: ignore[no-untyped-def]
    m, d, ix, rng, noise = robot.model, robot.data, robot.index, robot._rng, robot._noise
    if k > 0:
        mujoco.mj_step1(m, d)
    q = noisy(d.sensordata[ix.encoder_adr], noise.encoder_std_rad, rng)
    qd = noisy(d.sensordata[ix.velocity_adr], noise.velocity_std_rad_s, rng)
    steps = robot._steps_per_cycle
    s = min(k + 1, steps) / steps
    q_d = start + s * (end - start)
    qd_d = (end - start) / (steps * robot._dt)
    if k + 1 > steps:
        qd_d = np.zeros_like(qd_d)
    tau = _plain_torque(robot, q, qd, q_d, qd_d, integral)
    d.ctrl[:] = tau
    d.xfrc_applied[:] = robot._total_wrenches()  # the scripted push at its current point
    mujoco.mj_step2(m, d)
    return tau + motor_side_torque_nm(m, d, ix.arm_dof)


@pytest.mark.parametrize(
    "overrides",
    [[], ["joint_control.integral_time_s=0.05", "joint_control.velocity_feedforward=true"]],
)
def test_physics_step_equals_plain_implementation_bitwise(
    overrides: list[str], kernels: str
) -> None:
    """Either `[performance] kernels` path against the plain step, bit for bit."""
    config = load_config(overrides=[*overrides, f"performance.kernels={kernels}"])
    fast, plain = SimulatedRobot(config, seed=3), SimulatedRobot(config, seed=3)
    q0 = fast.truth().q_rad
    target = q0 + np.array([0.02, -0.015, 0.01, 0.02, -0.01, 0.015, 0.02])
    for robot in (fast, plain):
        robot.write(JointCommand(target))
        robot.apply_force("push", robot.spec.push_body, np.array([0.0, 25.0, -5.0]))
    assert (fast._kernel_state is not None) == (kernels == "numba")  # the path asked for ran
    integral = np.zeros(7)
    link_sum = np.zeros(7)
    for k in range(8):  # past the 6-step period: the setpoint holds, its velocity is zero
        fast._physics_step()
        link_sum += _plain_physics_step(plain, k, q0, target, integral)
        assert np.array_equal(fast.data.qpos, plain.data.qpos), k
        assert np.array_equal(fast.data.qvel, plain.data.qvel), k
        assert np.array_equal(fast._tau_sum_nm, link_sum), k
    assert np.array_equal(fast._joint_controller._integral, integral)
    assert not np.array_equal(q0, fast.truth().q_rad)
    assert np.any(integral != 0.0) == bool(overrides)  # the PID branch ran where configured


def test_motor_side_torque_equals_general_function_bitwise() -> None:
    """The slice read of the frictionloss rows gives what `np.add.at` over the rows found by type
    gives, while the arm moves, pushed, with its joint friction active."""
    robot = SimulatedRobot(load_config(), seed=1)
    fast = MotorSideTorque(robot.model, robot.index.arm_dof)
    assert fast._fast  # the realistic plant's model: one frictionloss row per arm dof
    q0 = robot.truth().q_rad
    robot.apply_force("push", robot.spec.push_body, np.array([30.0, 0.0, 0.0]))
    moving = 0
    for k in range(60):
        robot.write(JointCommand(q0 + 0.05 * np.sin(0.3 * k) * np.ones(7)))
        for _ in range(6):
            robot._physics_step()
            general = motor_side_torque_nm(robot.model, robot.data, robot.index.arm_dof)
            assert np.array_equal(fast(robot.data), general)
            moving += bool(np.any(np.abs(robot.data.qvel[:7]) > 1e-3))
        mujoco.mj_step1(robot.model, robot.data)
        robot._stage1_current = True
    assert moving > 100  # the friction rows carried load in most steps


# --- the compiled control cycle (`kernels.physics_cycle`: libmujoco called from one kernel) ------


def _numba_robot(config_overrides: list[str], seed: int) -> SimulatedRobot:
    pytest.importorskip("numba")
    config = load_config(overrides=[*config_overrides, "performance.kernels=numba"])
    robot = SimulatedRobot(config, seed=seed)
    if robot._native is None:
        pytest.skip("libmujoco's functions or mjData's layout not found: the bindings' path runs")
    return robot


def _cycle_trace(robot: SimulatedRobot, cycles: int, forces: bool) -> np.ndarray:
    """Frames, state and sums over `cycles` control periods with moving targets, a scripted
    push at a point of a link (cycles 10-24), a second force at the rod's tip (15-19) and an
    outside wrench as a viewer writes it (30-34)."""
    q0 = robot.truth().q_rad
    rows = []
    tip = np.array([0.0, 0.0, robot.rod_length_m])
    for c in range(cycles):
        frame = robot.read()
        if forces and c == 10:
            robot.apply_force("push", robot.spec.push_body, np.array([0.0, 25.0, -5.0]),
                              robot.spec.push_point_m)  # fmt: skip
        if forces and c == 15:
            robot.apply_force("knock", "pendulum_rod", np.array([0.4, -0.3, 0.0]), tip)
        if forces and c == 20:
            robot.apply_force("knock", "pendulum_rod", np.zeros(3))
        if forces and c == 25:
            robot.apply_force("push", robot.spec.push_body, np.zeros(3))
        if forces and c == 30:
            robot.data.xfrc_applied[robot.model.body(robot.spec.push_body).id, :3] = [5.0, 0, 0]
        if forces and c == 35:
            robot.data.xfrc_applied[:] = 0.0
        robot.write(JointCommand(q0 + 0.04 * np.sin(0.07 * c) * np.ones(7)))
        robot.wait_for_next_cycle()
        d = robot.data
        tau_ext = robot.external_joint_torque_into(np.zeros(7))
        rows.append(np.concatenate([
            frame.q_rad, frame.qd_rad_s, frame.tau_sensed_nm, frame.tilt_rad,
            frame.tau_commanded_nm, d.qpos, d.qvel, d.qacc, d.ctrl, d.sensordata, tau_ext,
            robot._tau_sum_nm, robot._tau_cmd_sum_nm, robot._joint_controller._integral,
            [robot._cycle_step, robot._tau_steps, float(robot._stage1_current)],
        ]))  # fmt: skip
    return np.array(rows)


@pytest.mark.parametrize(
    "overrides",
    [
        [],
        ["plant.profile=ideal"],
        ["joint_control.integral_time_s=0.05", "joint_control.velocity_feedforward=true"],
        ["sensors.encoder_noise_rad=0.0", "sensors.tilt_delay_s=0.0"],
        ["sensors.encoder_noise_rad=0.0", "sensors.velocity_noise_rad_s=0.0"],
    ],
)
def test_compiled_cycle_equals_numpy_path_bitwise(overrides: list[str]) -> None:
    """`wait_for_next_cycle` through the one-kernel cycle equals the numpy path bit for bit:
    the realistic and the ideal plant, PID, every noise configuration, scripted forces at points
    of a link and of the rod, an outside wrench, the tilt sensor's delay."""
    from nullspace_balance.sim.kernels import matvec3_matches_numpy

    fast = _numba_robot(overrides, seed=5)
    plain = SimulatedRobot(load_config(overrides=[*overrides, "performance.kernels=python"]), 5)
    assert plain._native is None and plain._kernel_state is None
    ran_native = [0]
    cycle = fast._physics_cycle_native

    def counted(nc, count):  # type: ignore[no-untyped-def]
        ran_native[0] += 1
        cycle(nc, count)

    fast._physics_cycle_native = counted  # type: ignore[method-assign]
    a, b = _cycle_trace(fast, 45, forces=True), _cycle_trace(plain, 45, forces=True)
    assert np.array_equal(a.view(np.int64), b.view(np.int64))  # bits, signs of zeros too
    assert ran_native[0] == (45 if matvec3_matches_numpy() else 45 - 15)
    assert not np.array_equal(a[0, :7], a[-1, :7])  # it moved


def test_compiled_cycle_motor_side_fallback_bitwise() -> None:
    """A step whose friction rows are not the usual block is finished by `MotorSideTorque` in
    Python and the kernel resumes with the next step: forced here at every step."""
    from nullspace_balance.sim import kernels

    fast = _numba_robot([], seed=2)
    plain = SimulatedRobot(load_config(overrides=["performance.kernels=python"]), seed=2)
    fast._native.pack[kernels.A_FRICTION_ROWS] = -1  # type: ignore[union-attr]
    a, b = _cycle_trace(fast, 12, forces=True), _cycle_trace(plain, 12, forces=True)
    assert np.array_equal(a.view(np.int64), b.view(np.int64))


def test_compiled_cycle_after_reset_and_advance() -> None:
    """`reset` (new arrays: the pack is rebuilt) and `advance_physics` (the per-step path)
    between cycles keep both paths equal."""
    fast = _numba_robot([], seed=4)
    plain = SimulatedRobot(load_config(overrides=["performance.kernels=python"]), seed=4)
    for robot in (fast, plain):
        _cycle_trace(robot, 3, forces=False)
        robot.advance_physics(4)
        robot.reset()
    assert fast._native is not None
    a, b = _cycle_trace(fast, 8, forces=False), _cycle_trace(plain, 8, forces=False)
    assert np.array_equal(a.view(np.int64), b.view(np.int64))


def test_compiled_cycle_raises_on_divergence() -> None:
    """A non-finite state ends the cycle with the numpy path's SimulationError."""
    from nullspace_balance.errors import SimulationError

    for robot in (_numba_robot([], seed=0), SimulatedRobot(load_config(), seed=0)):
        robot.data.qvel[3] = np.inf
        robot._stage1_current = False
        with pytest.raises(SimulationError, match="diverged"):
            robot.wait_for_next_cycle()


def test_one_noise_draw_per_cycle_equals_per_step_draws() -> None:
    """The cycle's normals drawn at once (count, k) are the per-step draws of k, in order."""
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    block = np.empty((6, 14))
    a.standard_normal(out=block)
    step = np.empty(14)
    for k in range(6):
        b.standard_normal(out=step)
        assert np.array_equal(block[k], step)
    assert a.standard_normal() == b.standard_normal()


def test_data_layout_reads_what_the_bindings_read() -> None:
    """The mjData offsets of sim/data_layout.py give the bindings' ne, nf, efc_force and warning
    counters on the plant's data, while it steps with its friction rows active."""
    import ctypes

    from nullspace_balance.sim.data_layout import data_layout

    layout = data_layout()
    assert layout is not None
    robot = SimulatedRobot(load_config(overrides=["performance.kernels=python"]), seed=0)
    base = robot.data._address
    q0 = robot.truth().q_rad
    for c in range(20):
        robot.write(JointCommand(q0 + 0.05 * np.sin(0.3 * c)))
        robot.wait_for_next_cycle()
        d = robot.data
        assert ctypes.c_int32.from_address(base + layout.ne).value == d.ne
        assert ctypes.c_int32.from_address(base + layout.nf).value == d.nf > 0
        pointer = ctypes.c_uint64.from_address(base + layout.efc_force).value
        assert pointer == d.efc_force.ctypes.data
    for i in range(layout.n_warnings):
        cell = ctypes.c_int32.from_address(base + layout.warning_number + i * layout.warning_stride)
        cell.value += 3
        assert robot.data.warning[i].number == cell.value
        cell.value -= 3


def test_matvec_as_numpy_computes_it() -> None:
    """The scripted forces' point in world (xmat @ point): the kernel's matvec equals numpy's on
    this machine, or the plant keeps the per-step path for cycles with scripted forces."""
    pytest.importorskip("numba")
    from nullspace_balance.sim.kernels import matvec3_matches_numpy

    assert isinstance(matvec3_matches_numpy(), bool)
    assert matvec3_matches_numpy(20000, 7) == matvec3_matches_numpy()


def test_compiled_write_refuses_non_finite_targets() -> None:
    """`write` through `kernels.write_target` refuses a non-finite target as the numpy path does,
    writing nothing."""
    from nullspace_balance.errors import SimulationError

    for robot in (_numba_robot([], seed=0), SimulatedRobot(load_config(), seed=0)):
        q = robot.truth().q_rad
        before = (robot._target_start.copy(), robot._target_end.copy(), robot._qd_d.copy())
        q[2] = np.nan
        with pytest.raises(SimulationError, match="finite"):
            robot.write(JointCommand(q))
        after = (robot._target_start, robot._target_end, robot._qd_d)
        assert all(np.array_equal(x, y) for x, y in zip(before, after, strict=True))


def test_inverse_without_sensors_equals_mj_inverse_bitwise() -> None:
    """The compiled cycle's mj_inverseSkip(m, d, mjSTAGE_NONE, skipsensor=1) on the joint
    controller's nominal model gives mj_inverse's qfrc_inverse bit for bit: random states, joint
    limits and contacts among them."""
    robot = SimulatedRobot(load_config(overrides=["performance.kernels=python"]), seed=0)
    m = robot._joint_controller.model
    a, b = mujoco.MjData(m), mujoco.MjData(m)
    a.eq_active[:] = b.eq_active[:] = 0
    rng = np.random.default_rng(0)
    lo, hi = m.jnt_range[:, 0], m.jnt_range[:, 1]
    limits = contacts = 0
    for _ in range(2000):
        q = m.qpos0 + rng.uniform(-3.0, 3.0, m.nq) * (rng.random() < 0.5)
        if rng.random() < 0.3:
            q = np.clip(q, lo - 0.05, hi + 0.05)
        a.qpos[:] = b.qpos[:] = q
        a.qvel[:] = b.qvel[:] = 2.0 * rng.standard_normal(m.nv)
        a.qacc[:] = b.qacc[:] = 50.0 * rng.standard_normal(m.nv)
        mujoco.mj_inverse(m, a)
        mujoco.mj_inverseSkip(m, b, int(mujoco.mjtStage.mjSTAGE_NONE), 1)
        assert np.array_equal(a.qfrc_inverse.view(np.int64), b.qfrc_inverse.view(np.int64))
        limits += a.nl > 0
        contacts += a.ncon > 0
    assert limits > 100 and contacts > 100


def test_compiled_external_torque_runs_and_equals_numpy_path_bitwise() -> None:
    """`external_joint_torque_into` through `kernels.external_joint_torque` (with the compiled
    cycle's wrenches) = `_external_joint_torque` (numpy, the bindings' mj_applyFT), bit for bit:
    a push, a force at the rod's tip, an outside wrench; the kernel ran (`_cycle_trace` compares
    it with the python plant as well)."""
    import dataclasses

    from nullspace_balance.sim.kernels import matvec3_matches_numpy

    if not matvec3_matches_numpy():
        pytest.skip("the kernels' wrenches differ from numpy's here: the numpy path runs")
    robot = _numba_robot([], seed=3)
    calls = [0]
    nc = robot._native
    assert nc is not None
    kernel = nc.external_torque

    def counted(pack, forces, out):  # type: ignore[no-untyped-def]
        calls[0] += 1
        kernel(pack, forces, out)

    robot._native = dataclasses.replace(nc, external_torque=counted)
    q0 = robot.truth().q_rad
    tip = np.array([0.0, 0.0, robot.rod_length_m])
    robot.apply_force("push", robot.spec.push_body, np.array([0.0, 25.0, -5.0]),
                      robot.spec.push_point_m)  # fmt: skip
    for c in range(30):
        if c == 10:
            robot.apply_force("knock", "pendulum_rod", np.array([0.4, -0.3, 0.0]), tip)
        if c == 20:
            robot.data.xfrc_applied[robot.model.body(robot.spec.push_body).id, 3:] = [0, 0.5, 0]
        robot.write(JointCommand(q0 + 0.04 * np.sin(0.07 * c) * np.ones(7)))
        robot.wait_for_next_cycle()
        out = robot.external_joint_torque_into(np.zeros(7))
        assert np.array_equal(out.view(np.int64), robot._external_joint_torque().view(np.int64))
        assert np.any(out != 0.0)
    assert calls[0] == 30
