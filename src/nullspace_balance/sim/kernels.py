"""numba kernels of the plant's 1 kHz loop (`SimulatedRobot._physics_step`, `[performance]`).

Each kernel does, element by element and in the same order, the numpy operations of the code it
replaces (sensors.noisy_into on the fused encoder/velocity draw, `_setpoint`,
`ComputedTorqueController.torque` around its mj_inverse, `MotorSideTorque` and the period sums),
so the two paths give the same values; NaN propagates as through np.maximum / np.minimum.
Imported only when the kernels are selected (it imports numba).
"""

from __future__ import annotations

import numpy as np

from nullspace_balance.kernels import jit


@jit
def joint_setpoint_and_acceleration(
    qqd_meas: np.ndarray,
    qqd_std: np.ndarray,
    joints: np.ndarray,
    add_noise: bool,
    step: int,
    steps_per_cycle: int,
    target_start: np.ndarray,
    diff: np.ndarray,
    q_d: np.ndarray,
    qd_d: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    gains: np.ndarray,
    velocity_feedforward: bool,
    integral: np.ndarray,
    qpos_arm: np.ndarray,
    qvel_arm: np.ndarray,
    qacc: np.ndarray,
    dof0: int,
) -> None:
    """Encoder/velocity noise (qqd = joints + z std on the normals already in qqd_meas), the
    interpolated setpoint (q_d = start + s diff; qd_d zero past the period) and the joint
    controller's acceleration kp e + kd (qd_d - qd) [+ ki clip(int e dt)], written with q, qd
    into the nominal model's qpos, qvel and qacc (zero elsewhere). gains = [kp, kd, ki, limit, dt]."""
    if add_noise:
        for i in range(qqd_meas.shape[0]):
            qqd_meas[i] = joints[i] + qqd_meas[i] * qqd_std[i]
    s = min(step, steps_per_cycle) / steps_per_cycle
    n = q_d.shape[0]
    for i in range(n):
        q_d[i] = target_start[i] + diff[i] * s
    if step > steps_per_cycle:
        for i in range(n):
            qd_d[i] = 0.0
    kp, kd, ki, limit, dt = gains[0], gains[1], gains[2], gains[3], gains[4]
    for i in range(qacc.shape[0]):
        qacc[i] = 0.0
    for i in range(n):
        error = q_d[i] - q[i]
        acc = error * kp
        tmp = qd_d[i] - qd[i] if velocity_feedforward else 0.0 - qd[i]
        acc = acc + tmp * kd
        if ki > 0.0:
            v = integral[i] + error * dt
            if v < -limit:
                v = -limit
            if v > limit:
                v = limit
            integral[i] = v
            acc = acc + v * ki
        qpos_arm[i] = q[i]
        qvel_arm[i] = qd[i]
        qacc[dof0 + i] = acc


@jit
def clip_torque_and_sum(
    qfrc_inverse_arm: np.ndarray,
    tau_max: np.ndarray,
    tau_out: np.ndarray,
    ctrl: np.ndarray,
    tau_cmd_sum: np.ndarray,
) -> None:
    """tau = clip(qfrc_inverse, -tau_max, tau_max) into tau_out and ctrl; tau_cmd_sum += tau."""
    for i in range(tau_out.shape[0]):
        t = qfrc_inverse_arm[i]
        lo = -tau_max[i]
        if t < lo:
            t = lo
        if t > tau_max[i]:
            t = tau_max[i]
        tau_out[i] = t
        ctrl[i] = t
        tau_cmd_sum[i] += t


@jit
def link_torque_sum(
    tau: np.ndarray,
    armature: np.ndarray,
    qacc_arm: np.ndarray,
    damper_arm: np.ndarray,
    friction: np.ndarray,
    link_out: np.ndarray,
    tau_sum: np.ndarray,
) -> None:
    """The link-side torque tau + (damper - armature qacc + friction) (MotorSideTorque's fast
    path; `friction` empty when no friction row is active) into link_out; tau_sum += it."""
    has_friction = friction.shape[0] > 0
    for i in range(tau.shape[0]):
        motor = damper_arm[i] - armature[i] * qacc_arm[i]
        if has_friction:
            motor = motor + (friction[i] + 0.0)
        link = tau[i] + motor
        link_out[i] = link
        tau_sum[i] += link
