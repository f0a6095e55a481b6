# mypy: disable-error-code="attr-defined,call-overload,call-arg,misc"
"""numba kernels of the plant's 1 kHz loop (`SimulatedRobot._physics_step`, `[performance]`).

Each kernel does, element by element and in the same order, the numpy operations of the code it
replaces (sensors.noisy_into on the fused encoder/velocity draw, `_setpoint`,
`ComputedTorqueController.torque` around its mj_inverse, `MotorSideTorque` and the period sums),
so the two paths give the same values; NaN propagates as through np.maximum / np.minimum.

`physics_cycle` runs a whole control period (`wait_for_next_cycle`) in one call: it calls
libmujoco's mj_step1, mj_inverse and mj_step2 itself (`native.calls.c_call`, bit for bit what the
bindings compute) around the three kernels above, adds the scripted forces' wrenches, records the
tilt sensor and runs the closing mj_step1 and state checks; `read_frame` is the fused `read`.
Imported only when the kernels are selected (it imports numba).
"""

from __future__ import annotations

import functools

import numpy as np

from nullspace_balance.kernels import jit
from nullspace_balance.native import calls
from nullspace_balance.native.calls import c_call
from nullspace_balance.sim import cycle_parts as parts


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


# --- the whole control cycle in one call, libmujoco called directly (native.calls) ----------------
# `physics_cycle`'s int64 pack: function addresses, mjModel* / mjData*, sizes and flags, the
# addresses of the arrays it works on (each owned by the plant, its joint controller or its tilt
# sensor, kept alive by them) and the byte offsets of mjData's fields (sim/data_layout.py).
(
    A_STEP1, A_STEP2, A_INVERSE, A_M, A_D, A_JM, A_JD,
    A_N, A_STEPS, A_ENC_ON, A_VEL_ON, A_FF, A_REALISTIC, A_FRICTION_ROWS, A_DOF0, A_NV_NOMINAL,
    A_NQ, A_NV, A_OFF_NE, A_OFF_NF, A_OFF_EFC, A_OFF_WARNING, A_WARNING_STRIDE, A_N_WARNINGS,
    A_RING_LEN,
    A_ENC, A_VEL, A_QQD, A_QQD_STD, A_DIFF, A_Q_D, A_QD_D, A_GAINS, A_INTEGRAL, A_NOM_QPOS_ARM,
    A_NOM_QVEL_ARM, A_NOM_QACC, A_NOM_QFRC_ARM, A_TAU_MAX, A_TAU, A_CTRL, A_TAU_CMD_SUM, A_TAU_SUM,
    A_LINK, A_ARMATURE, A_QACC_ARM, A_DAMPER_ARM, A_HINGE, A_RING, A_RING_COUNT, A_QPOS, A_QVEL,
    A_QACC, A_NBODY, A_XFRC, A_OUTSIDE_XFRC, A_XPOS, A_XMAT, A_XIPOS,
    A_READ_STD, A_TORQUE_OFFSET, A_TILT_OFFSET, A_PERIOD,
    A_SIZE,
) = range(64)  # fmt: skip
# the int64 state it reads and updates: the plant's counters and where the cycle is
(
    S_CYCLE_STEP, S_STAGE1, S_TAU_STEPS, S_K, S_COUNT, S_FINAL, S_START, S_OUTSIDE_ANY, S_SIZE
) = range(9)  # fmt: skip
CYCLE_DONE, CYCLE_MOTOR_SIDE, CYCLE_CHECK_FAILED = 0, 1, 2


@jit
def matvec3_batch(m: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """out[k] = m[k] (3 x 3, rows of 9) @ p[k] by `matvec3_row`."""
    for k in range(m.shape[0]):
        for i in range(3):
            out[k, i] = parts.matvec3_row(
                m[k, 3 * i], m[k, 3 * i + 1], m[k, 3 * i + 2], p[k, 0], p[k, 1], p[k, 2]
            )


@functools.cache
def matvec3_matches_numpy(samples: int = 4000, seed: int = 0) -> bool:
    """Whether numpy's `xmat_row.reshape(3, 3) @ point` (the scripted forces' points in world,
    `SimulatedRobot._total_wrenches`) equals `matvec3_row` bit for bit here: random rotations
    (rows of an (k, 9) array, as mjData.xmat) and points of a few cm, zeros and negative zeros
    among them."""
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((samples, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    rot = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=1,
    )  # fmt: skip
    rot[: samples // 8] = rng.standard_normal((samples // 8, 9))  # general matrices too
    rot[samples // 8 : samples // 8 + 8] = np.eye(3).ravel()
    points = 0.1 * rng.standard_normal((samples, 3))
    points[:16] = 0.0
    points[16:24] = -0.0
    points[24:32, 1:] = 0.0
    ours = np.zeros((samples, 3))
    matvec3_batch(rot, points, ours)
    theirs = np.array([rot[k].reshape(3, 3) @ points[k] for k in range(samples)])
    return bool(np.array_equal(ours.view(np.int64), theirs.view(np.int64)))


@jit
def physics_cycle(
    a: np.ndarray,
    state: np.ndarray,
    target_start: np.ndarray,
    noise: np.ndarray,
    forces: np.ndarray,
) -> int:
    """(state[S_START]) `wait_for_next_cycle`'s start: the period's sums and step count zeroed,
    the outside wrench taken from xfrc_applied (state[S_OUTSIDE_ANY]: whether it is nonzero);
    physics steps state[S_K] .. state[S_COUNT] - 1 of `SimulatedRobot._physics_step`, then
    (state[S_FINAL]) the closing xfrc_applied = outside wrench (with scripted forces), mj_step1
    and `_check_state`'s tests.

    Per step, the numpy path's operations in its order: mj_step1 unless stage 1 is current, the
    encoder / velocity noise from row k of `noise` (the cycle's normals, drawn at once: the
    generator's normals are sequential), `joint_setpoint_and_acceleration`, the nominal model's
    inverse dynamics (mj_inverseSkip(m, d, mjSTAGE_NONE, skipsensor=1): mj_inverse without its
    sensors, whose values nothing reads; qfrc_inverse the same bits), `clip_torque_and_sum`,
    mj_step2, `link_torque_sum` (realistic: the friction rows' forces from efc_force) or
    tau_sum += tau, the tilt sensor's record. `forces` (k, 7): the scripted forces [body,
    force (3), point in body (3)] in `_forces`' order, whose wrenches are added to the outside
    wrench into xfrc_applied before mj_step2 (`cycle_parts.total_wrenches`). Returns CYCLE_DONE,
    CYCLE_MOTOR_SIDE (after mj_step2 of step state[S_K], whose friction rows are not the usual
    block: the caller finishes that step with `MotorSideTorque` and calls again with S_K + 1) or
    CYCLE_CHECK_FAILED (a non-finite state or a MuJoCo warning: the caller raises)."""
    n = a[A_N]
    m, d, jm, jd = a[A_M], a[A_D], a[A_JM], a[A_JD]
    step1, step2, inverse = a[A_STEP1], a[A_STEP2], a[A_INVERSE]
    steps_per_cycle = a[A_STEPS]
    enc_on, vel_on = a[A_ENC_ON] != 0, a[A_VEL_ON] != 0
    velocity_feedforward, realistic = a[A_FF] != 0, a[A_REALISTIC] != 0
    friction_rows, dof0 = a[A_FRICTION_ROWS], a[A_DOF0]
    enc, vel = calls.float_array(a[A_ENC], n), calls.float_array(a[A_VEL], n)
    qqd = calls.float_array(a[A_QQD], 2 * n)
    q, qd = qqd[:n], qqd[n:]
    qqd_std = calls.float_array(a[A_QQD_STD], 2 * n)
    enc_std, vel_std = qqd_std[0], qqd_std[n]
    diff, q_d, qd_d = (
        calls.float_array(a[A_DIFF], n),
        calls.float_array(a[A_Q_D], n),
        calls.float_array(a[A_QD_D], n),
    )
    gains, integral = calls.float_array(a[A_GAINS], 5), calls.float_array(a[A_INTEGRAL], n)
    nom_qpos_arm, nom_qvel_arm = (
        calls.float_array(a[A_NOM_QPOS_ARM], n),
        calls.float_array(a[A_NOM_QVEL_ARM], n),
    )
    nom_qacc = calls.float_array(a[A_NOM_QACC], a[A_NV_NOMINAL])
    nom_qfrc_arm, tau_max = (
        calls.float_array(a[A_NOM_QFRC_ARM], n),
        calls.float_array(a[A_TAU_MAX], n),
    )
    tau, ctrl = calls.float_array(a[A_TAU], n), calls.float_array(a[A_CTRL], n)
    tau_cmd_sum, tau_sum = (
        calls.float_array(a[A_TAU_CMD_SUM], n),
        calls.float_array(a[A_TAU_SUM], n),
    )
    link, armature = calls.float_array(a[A_LINK], n), calls.float_array(a[A_ARMATURE], n)
    qacc_arm, damper_arm = (
        calls.float_array(a[A_QACC_ARM], n),
        calls.float_array(a[A_DAMPER_ARM], n),
    )
    hinge = calls.float_array(a[A_HINGE], 2)
    ring_len = a[A_RING_LEN]
    ring = calls.float_array(a[A_RING], 2 * ring_len)
    ring_count = parts.int64_array(a[A_RING_COUNT], 1)
    nbody = a[A_NBODY]
    xfrc, outside = (
        calls.float_array(a[A_XFRC], 6 * nbody),
        calls.float_array(a[A_OUTSIDE_XFRC], 6 * nbody),
    )
    xpos, xipos = calls.float_array(a[A_XPOS], 3 * nbody), calls.float_array(a[A_XIPOS], 3 * nbody)
    xmat = calls.float_array(a[A_XMAT], 9 * nbody)
    n_forces = forces.shape[0]
    if state[S_START] != 0:
        state[S_START] = 0
        for i in range(n):
            tau_sum[i] = 0.0
        for i in range(n):
            tau_cmd_sum[i] = 0.0
        state[S_TAU_STEPS] = 0
        nonzero = 0
        for i in range(6 * nbody):
            outside[i] = xfrc[i]
            if xfrc[i] != 0.0:  # as ndarray.any (NaN counts)
                nonzero = 1
        state[S_OUTSIDE_ANY] = nonzero
    k = state[S_K]
    count = state[S_COUNT]
    while k < count:
        if state[S_STAGE1] == 0:
            c_call(step1, (m, d))
        state[S_STAGE1] = 0
        column = 0
        if enc_on:  # noisy_into: values + (z std)
            for i in range(n):
                q[i] = enc[i] + noise[k, i] * enc_std
            column = n
        else:
            for i in range(n):
                q[i] = enc[i]
        if vel_on:
            for i in range(n):
                qd[i] = vel[i] + noise[k, column + i] * vel_std
        else:
            for i in range(n):
                qd[i] = vel[i]
        state[S_CYCLE_STEP] += 1
        joint_setpoint_and_acceleration(
            qqd, qqd_std, enc, False, state[S_CYCLE_STEP], steps_per_cycle, target_start, diff,
            q_d, qd_d, q, qd, gains, velocity_feedforward, integral, nom_qpos_arm, nom_qvel_arm,
            nom_qacc, dof0,
        )  # fmt: skip
        c_call(inverse, (jm, jd, np.int32(0), np.int32(1)))  # mj_inverseSkip, no sensors
        clip_torque_and_sum(nom_qfrc_arm, tau_max, tau, ctrl, tau_cmd_sum)
        state[S_TAU_STEPS] += 1
        if n_forces > 0:
            parts.total_wrenches(forces, outside, xpos, xmat, xipos, xfrc)
        c_call(step2, (m, d))
        if realistic:
            nf = parts.int32_at(d + a[A_OFF_NF])
            if nf != friction_rows:
                state[S_K] = k
                return CYCLE_MOTOR_SIDE
            ne = parts.int32_at(d + a[A_OFF_NE])
            efc_force = parts.int64_array(d + a[A_OFF_EFC], 1)[0]
            friction = calls.float_array(efc_force + 8 * ne, nf)
            link_torque_sum(tau, armature, qacc_arm, damper_arm, friction, link, tau_sum)
        else:
            for i in range(n):
                tau_sum[i] += tau[i]
        recorded = ring_count[0]
        row = 2 * (recorded % ring_len)
        ring[row] = hinge[0]
        ring[row + 1] = hinge[1]
        ring_count[0] = recorded + 1
        k += 1
    state[S_K] = k
    if state[S_FINAL] == 0:
        return CYCLE_DONE
    if n_forces > 0:  # scripted forces are re-added each step
        for i in range(6 * nbody):
            xfrc[i] = outside[i]
    c_call(step1, (m, d))
    state[S_STAGE1] = 1
    for address, size in ((a[A_QPOS], a[A_NQ]), (a[A_QVEL], a[A_NV]), (a[A_QACC], a[A_NV])):
        values = calls.float_array(address, size)
        for i in range(size):
            if not np.isfinite(values[i]):
                return CYCLE_CHECK_FAILED
    for w in range(a[A_N_WARNINGS]):
        if parts.int32_at(d + a[A_OFF_WARNING] + w * a[A_WARNING_STRIDE]) > 0:
            return CYCLE_CHECK_FAILED
    return CYCLE_DONE


@jit
def read_frame(a: np.ndarray, state: np.ndarray, z: np.ndarray, tau_commanded: np.ndarray) -> None:
    """`SimulatedRobot._read_fused_draw`'s arithmetic on the fresh normals z (2 + 3n): z =
    base + z std, base = [delayed tilt + offset, encoders, velocities, period-mean link torque
    (+ offset, realistic)]; tau_commanded = the period-mean command (the last torque when no step
    ran). state[S_TAU_STEPS] holds the plant's step count of the period."""
    n = a[A_N]
    std = calls.float_array(a[A_READ_STD], 2 + 3 * n)
    joints = calls.float_array(a[A_ENC], 2 * n)  # encoders and velocities, adjacent (fused)
    ring_len = a[A_RING_LEN]
    ring = calls.float_array(a[A_RING], 2 * ring_len)
    recorded = parts.int64_array(a[A_RING_COUNT], 1)[0]
    row = 2 * (recorded % ring_len) if recorded >= ring_len else 0
    offset = calls.float_array(a[A_TILT_OFFSET], 1)[0]
    z[0] = (ring[row] + offset) + z[0] * std[0]
    z[1] = (ring[row + 1] + offset) + z[1] * std[1]
    for i in range(2 * n):
        z[2 + i] = joints[i] + z[2 + i] * std[2 + i]
    steps = state[S_TAU_STEPS]
    tau = calls.float_array(a[A_TAU], n)
    tau_sum, tau_cmd_sum = (
        calls.float_array(a[A_TAU_SUM], n),
        calls.float_array(a[A_TAU_CMD_SUM], n),
    )
    realistic = a[A_REALISTIC] != 0
    torque_offset = calls.float_array(a[A_TORQUE_OFFSET], n)
    for i in range(n):
        if steps == 0:
            sensed = tau[i]
            tau_commanded[i] = tau[i]
        else:
            sensed = tau_sum[i] / steps
            tau_commanded[i] = tau_cmd_sum[i] / steps
        if realistic:
            sensed = sensed + torque_offset[i]
        j = 2 + 2 * n + i
        z[j] = sensed + z[j] * std[j]


@jit
def write_target(a: np.ndarray, q: np.ndarray, start: np.ndarray, end: np.ndarray) -> bool:
    """`SimulatedRobot.write`'s arithmetic: False (nothing written) unless every q is finite;
    else end = q, diff = end - start and qd_d = diff / (N dt) (`_period_changed`)."""
    n = q.shape[0]
    for i in range(n):
        if not np.isfinite(q[i]):
            return False
    diff, qd_d = calls.float_array(a[A_DIFF], n), calls.float_array(a[A_QD_D], n)
    period = calls.float_array(a[A_PERIOD], 1)[0]
    for i in range(n):
        end[i] = q[i]
        diff[i] = end[i] - start[i]
        qd_d[i] = diff[i] / period
    return True


# `external_joint_torque`'s int64 pack (`_NativeCycle.torque_pack`): mjModel* / mjData*,
# mj_applyFT, the addresses of the plant's wrench buffers and mjData's body frames, sizes
(
    E_M, E_D, E_APPLY_FT, E_OUTSIDE_XFRC, E_XPOS, E_XMAT, E_XIPOS, E_WRENCH, E_QFRC,
    E_NBODY, E_NV, E_DOF0, E_N, E_SIZE,
) = range(14)  # fmt: skip


@jit
def external_joint_torque(e: np.ndarray, forces: np.ndarray, out: np.ndarray) -> None:
    """`SimulatedRobot._external_joint_torque` into `out` (n,): qfrc zeroed; the total wrenches
    (`cycle_parts.total_wrenches`: the outside wrench plus the scripted `forces`, as
    `_total_wrenches`); mj_applyFT at the COM of every body whose wrench has a nonzero (or NaN)
    entry, ascending (as np.nonzero(np.any(wrenches != 0, axis=1))); the arm's dofs of qfrc."""
    nbody, nv, n, dof0 = e[E_NBODY], e[E_NV], e[E_N], e[E_DOF0]
    outside = calls.float_array(e[E_OUTSIDE_XFRC], 6 * nbody)
    xpos, xipos = calls.float_array(e[E_XPOS], 3 * nbody), calls.float_array(e[E_XIPOS], 3 * nbody)
    xmat = calls.float_array(e[E_XMAT], 9 * nbody)
    wrench = calls.float_array(e[E_WRENCH], 6 * nbody)
    qfrc = calls.float_array(e[E_QFRC], nv)
    for i in range(nv):
        qfrc[i] = 0.0
    parts.total_wrenches(forces, outside, xpos, xmat, xipos, wrench)
    m, d, apply_ft = e[E_M], e[E_D], e[E_APPLY_FT]
    w0, xi0, q0 = e[E_WRENCH], e[E_XIPOS], e[E_QFRC]
    for b in range(nbody):
        nonzero = False
        for j in range(6):
            if wrench[6 * b + j] != 0.0:
                nonzero = True
        if nonzero:
            force, torque, point = w0 + 48 * b, w0 + 48 * b + 24, xi0 + 24 * b
            c_call(apply_ft, (m, d, force, torque, point, np.int32(b), q0))
    for i in range(n):
        out[i] = qfrc[dof0 + i]
