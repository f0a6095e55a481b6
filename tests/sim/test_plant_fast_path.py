"""The plant's preallocated 1 kHz loop equals a plain implementation of the same physics step, bit
for bit: encoder and velocity noise (two draws of n), the linear interpolation of the setpoint,
computed torque + PID on the nominal model, friction and the motor inertia between the motor and
the link-side torque sensor (`motor_side_torque_nm`), the tilt sensor's history."""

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
