# mypy: disable-error-code="call-arg"
"""numba kernel of the whole control step (`NullspaceBalanceController.step`, `[performance] kernels`).

`control_step` calls the stages' own kernels in the order of the staged step, in one call:

    FK at the measured q (`ik.kernels.kinematics_update`, eq. 8)
      -> balance (`pendulum.kernels.balance_step_reading`: tilt in world axes, Kalman + LQR, eq. 1-4)
      -> external torque (`sensing.kernels.momentum_step` / `momentum_rest_step`, eq. 25; the rest
         offset's start-up low-pass as `RestOffsetEstimator._startup` computes it)
      -> compensator (eq. 7, `CartesianCompensator.step_pair`'s operations) and the target velocity
      -> IK (`ik.kernels.native_step`: rows, bounds, daqp, eq. 12-22)
      -> supervisor (`safety.kernels.check_step`).

The same operations on the same values as the stages' kernels (it calls them), so the fused step
equals the staged one bit for bit. Where the IK is not one direct kernel call (a stack with rows
written in Python, or an interaction program whose inputs the caller could not stage), the kernel
stops before it (`K_IK_DIRECT` 0) and the caller runs the IK's own step and the supervisor's
compiled check. The interaction program's inputs (devices, obstacles, parameters) are staged by
the caller before the call (`IkStepper.fused_stage`), its tau_ext input written here; an IK step
that is not an accepted HARD one returns `IK_SOLVE` (its rows are written: the caller solves them
with the checked path, `IkStepper.fused_solve`, as `_native_step` does). Whatever a stage cannot
decide in the kernel stops it with a code that says which stages are done (their state written, as
the staged step writes it); the caller runs the rest of the staged step (`controller.loop`). The arrays come as addresses in one
int64 pack (`K_*`), the constant settings in one float64 pack (`F_*`); the results land in `out`
(`O_*`, offsets from `layout`). Imported only when the kernels are selected (it imports numba).
"""

from __future__ import annotations

import math

import numpy as np

from nullspace_balance.ik import kernels as ik_kernels
from nullspace_balance.kernels import jit
from nullspace_balance.native import calls
from nullspace_balance.pendulum import kernels as balance_kernels
from nullspace_balance.safety import kernels as safety_kernels
from nullspace_balance.sensing import kernels as sensing_kernels

# the int64 pack: addresses (their owners keep them alive) and sizes
K_IK_IW, K_IK_IW_SIZE, K_IK_FW, K_IK_FW_SIZE = 0, 1, 2, 3  # the IK stepper's workspaces
K_R_DESIRED, K_ROTVEC = 4, 5  # the main task's R_d (3, 3) and rotation-vector array (3,)
K_G_ALPHA, K_G_BETA, K_G_ROWS, K_G_COLS = 6, 7, 8, 9  # the observers' G (rows, cols)
K_K_ALPHA, K_K_BETA, K_X_ALPHA, K_X_BETA = 10, 11, 12, 13  # LQR gains, observer states (rows,)
K_R0, K_U_PREV, K_X_D, K_XD_DOT, K_LAST_TILT = 14, 15, 16, 17, 18  # balance state pairs
K_MOMENTUM, K_REST = 19, 20  # the momentum observer's and the rest offset's packs (0: none)
K_Q_MIN, K_Q_MAX, K_Q_PROPOSED = 21, 22, 23  # the supervisor's arrays (n,)
K_N, K_COMPENSATOR = 24, 25  # joints; 1: the compensator is on
K_IK_DIRECT = 26  # 1: the IK's direct fused step here; 0: stop before it (code IK; K_IK_IW is
# then the kinematics' own workspace, `ArmKinematics.use_native`, for the FK alone)
K_TAU_IN = 27  # the IK program's tau_ext input slot (`IkStepper.fused_stage`; 0: none)
INT_PACK_SIZE = 28

# the float64 pack: constant settings
F_LIM, F_T_BALANCE = 0, 1  # balance: max |u|, sample time
F_B0, F_B1, F_B2, F_A1, F_A2 = 2, 3, 4, 5, 6  # eq. 7's biquad
F_T = 7  # the controller's period (the target velocity)
F_EQ_TOL = 8  # the IK's equality tolerance (a HARD step's residual)
F_REFLEX, F_FALL, F_MAX_PREDICT = 9, 10, 11  # the supervisor's settings
F_STARTUP_ALPHA = 12  # the rest offset's start-up low-pass: T / (window / 4 + T)
FLOAT_PACK_SIZE = 13

# how the external torque is estimated (`est_mode`)
EST_MOMENTUM = 0  # `MomentumObserver` alone: tau_ext = -r
EST_REST = 1  # inside a `RestOffsetEstimator` after its start-up (`momentum_rest_step`)
EST_STARTUP = 2  # ... during its start-up (the offset follows the raw estimate)
EST_STARTUP_FIRST = 3  # ... its first start-up frame (the offset is the raw estimate)

# the result (code & 15; the balance's clipped axes are code >> 4)
DONE_PASSED = 0  # every stage done; the supervisor passed the command
DONE_CLIPPED = 1  # ... and clipped it
STAGED = 2  # nothing decided (the FK at the measured q may have run): the whole staged step
REST = 3  # balance and observer done, the rest offset's update in Python, then follow
FOLLOW = 4  # balance and external torque done: follow and the supervisor in Python
IK = 5  # ... and the compensator and target: the IK step and the supervisor in Python
SUPERVISOR = 6  # ... and a HARD IK step: the supervisor in Python
ESTIMATE = 7  # balance done, the estimator's step refused the frame (untouched): from its update on
IK_SOLVE = 8  # ... and the IK's direct kernel ran, not an accepted HARD step: its checked solve

# `out`: the balance kernel's layout first (`pendulum.kernels`), then (n joints)
O_BALANCE = 0
O_TAU = balance_kernels.OUT_SIZE  # tau_ext (n,)


@jit
def layout(n: int) -> tuple[int, ...]:
    """Offsets in `out` after tau_ext: (x_target, x_d_now, xd_dot, z state [z0_0, z0_1, z1_0,
    z1_1], [residual, daqp's iterations], q copy, dq, last good, command, q_cmd, size); two
    floats each but the z state (4) and the joint vectors (n)."""
    x_target = O_TAU + n
    x_d_now = x_target + 2
    xd_dot = x_d_now + 2
    z = xd_dot + 2
    residual = z + 4
    q_copy = residual + 2
    dq = q_copy + n
    last_good = dq + n
    command = last_good + n
    q_cmd = command + n
    return x_target, x_d_now, xd_dot, z, residual, q_copy, dq, last_good, command, q_cmd, q_cmd + n


@jit
def control_step(
    q: np.ndarray,
    qd: np.ndarray,
    tau: np.ndarray,
    tilt: np.ndarray,
    q_cmd: np.ndarray,
    ipack: np.ndarray,
    fpack: np.ndarray,
    out: np.ndarray,
    flags: np.ndarray,
    fresh: bool,
    dt: float,
    kd: float,
    est_mode: int,
    x_d_x: float,
    x_d_y: float,
    z0_0: float,
    z0_1: float,
    z1_0: float,
    z1_1: float,
    gain: float,
    T_main: float,
) -> int:
    """One control step from the frame's measured q, qd, tau and tilt reading and the IK's q_cmd
    (module text); (x_d_x, x_d_y) the target due now, z the compensator's state, dt and kd the
    momentum observer's. Returns a code (`DONE_*`, ...) + 16 * the balance's clipped axes."""
    n = ipack[K_N]
    for i in range(n):  # the momentum step's test (a rejected frame: the staged step counts it)
        if not (math.isfinite(q[i]) and math.isfinite(qd[i]) and math.isfinite(tau[i])):
            return STAGED
    last = calls.float_array(ipack[K_LAST_TILT], 2)
    a, b = tilt[0], tilt[1]
    if not fresh or (a == last[0] and b == last[1]) or not (math.isfinite(a) and math.isfinite(b)):
        return STAGED  # not a usable reading: the staged step predicts
    iw = calls.float_array(ipack[K_IK_IW], ipack[K_IK_IW_SIZE]).view(np.int64)
    fw = calls.float_array(ipack[K_IK_FW], ipack[K_IK_FW_SIZE])
    # FK at the measured q (`RedundantIk.flange_position`)
    ik_kernels.kinematics_update(q, iw)
    # balance (`BalanceController.step_reading`)
    rows, cols = ipack[K_G_ROWS], ipack[K_G_COLS]
    bal = out[O_BALANCE : O_BALANCE + balance_kernels.OUT_SIZE]
    clipped = balance_kernels.balance_step_reading(
        calls.float_matrix(ipack[K_G_ALPHA], rows, cols),
        calls.float_matrix(ipack[K_G_BETA], rows, cols),
        calls.float_array(ipack[K_K_ALPHA], rows),
        calls.float_array(ipack[K_K_BETA], rows),
        calls.float_array(ipack[K_X_ALPHA], rows),
        calls.float_array(ipack[K_X_BETA], rows),
        calls.float_array(ipack[K_R0], 2),
        calls.float_array(ipack[K_U_PREV], 2),
        calls.float_array(ipack[K_X_D], 2),
        calls.float_array(ipack[K_XD_DOT], 2),
        tilt,
        last,
        fresh,
        calls.float_array(iw[ik_kernels.IW_SITE_XMAT], 9),
        calls.float_array(iw[ik_kernels.IW_SITE_XPOS], 3),
        fpack[F_LIM],
        fpack[F_T_BALANCE],
        bal,
        flags,
    )
    if clipped < 0:
        return STAGED
    tag = 16 * clipped
    # external torque (`ExternalTorqueEstimator.update`)
    tau_ext = out[O_TAU : O_TAU + n]
    momentum = calls.float_array(ipack[K_MOMENTUM], sensing_kernels.PACK_SIZE).view(np.int64)
    r = calls.float_array(momentum[sensing_kernels.P_R], n)
    if est_mode == EST_REST:
        rest = calls.float_array(ipack[K_REST], sensing_kernels.REST_PACK_SIZE).view(np.int64)
        status = sensing_kernels.momentum_rest_step(q, qd, tau, momentum, dt, kd, rest)
        if status >> 2 != sensing_kernels.STEP_DONE:  # (excluded by the caller and above)
            return ESTIMATE + tag
        if status & 3 != sensing_kernels.REST_DONE:  # (a full window is learned in the call)
            return REST + tag
        estimate = calls.float_array(rest[sensing_kernels.R_ESTIMATE], n)
        for i in range(n):
            tau_ext[i] = estimate[i]
    else:
        if sensing_kernels.momentum_step(q, qd, tau, momentum, dt, kd) != 0:
            return ESTIMATE + tag  # (excluded by the caller and above)
        if est_mode == EST_MOMENTUM:
            for i in range(n):
                tau_ext[i] = -r[i]
        else:  # `RestOffsetEstimator._startup` of raw = -r
            for i in range(n):
                if not math.isfinite(r[i]):
                    return REST + tag
            rest = calls.float_array(ipack[K_REST], sensing_kernels.REST_PACK_SIZE).view(np.int64)
            offset = calls.float_array(rest[sensing_kernels.R_OFFSET], n)
            q_learned = calls.float_array(rest[sensing_kernels.R_Q_LEARNED], n)
            estimate = calls.float_array(rest[sensing_kernels.R_ESTIMATE], n)
            alpha = fpack[F_STARTUP_ALPHA]
            for i in range(n):
                raw = -r[i]
                if est_mode == EST_STARTUP_FIRST:
                    offset[i] = raw
                else:
                    offset[i] = offset[i] + (raw - offset[i]) * alpha
                q_learned[i] = q[i]
                estimate[i] = raw - offset[i]
                tau_ext[i] = estimate[i]
    # compensator (eq. 7) and the target velocity (`NullspaceBalanceController.follow`)
    x0 = bal[balance_kernels.CMD_X_D]
    x1 = bal[balance_kernels.CMD_X_D + 1]
    if ipack[K_COMPENSATOR] != 0:
        if not (math.isfinite(x0) and math.isfinite(x1)):
            return FOLLOW + tag
        b0, b1, b2 = fpack[F_B0], fpack[F_B1], fpack[F_B2]
        a1, a2 = fpack[F_A1], fpack[F_A2]
        y0 = b0 * x0 + z0_0
        z0_0 = b1 * x0 - a1 * y0 + z1_0
        z1_0 = b2 * x0 - a2 * y0
        y1 = b0 * x1 + z0_1
        z0_1 = b1 * x1 - a1 * y1 + z1_1
        z1_1 = b2 * x1 - a2 * y1
        x0, x1 = y0, y1
    T = fpack[F_T]
    v0 = (x0 - x_d_x) / T
    v1 = (x1 - x_d_y) / T
    o_target, o_now, o_vel, o_z, o_res, o_q, o_dq, o_good, o_cmd, o_qcmd, _ = layout(n)
    out[o_target] = x0
    out[o_target + 1] = x1
    out[o_now] = x0
    out[o_now + 1] = x1
    out[o_vel] = v0
    out[o_vel + 1] = v1
    out[o_z] = z0_0
    out[o_z + 1] = z0_1
    out[o_z + 2] = z1_0
    out[o_z + 3] = z1_1
    if ipack[K_IK_DIRECT] == 0:  # an IK with rows written in Python: the caller steps it
        return IK + tag
    # IK (`IkStepper._native_step`, the direct fused step); the interaction program's tau_ext
    # input as `_tau_stager` writes it (its other inputs staged by the caller)
    if ipack[K_TAU_IN] != 0:
        tau_in = calls.float_array(ipack[K_TAU_IN], 1 + n)
        for i in range(n):
            tau_in[1 + i] = tau_ext[i]
        tau_in[0] = 1.0
    q_copy = out[o_q : o_q + n]
    for i in range(n):
        q_copy[i] = q_cmd[i]
    dq = out[o_dq : o_dq + n]
    residual = ik_kernels.native_step(
        q_copy,
        calls.float_matrix(ipack[K_R_DESIRED], 3, 3),
        calls.float_array(ipack[K_ROTVEC], 3),
        dq,
        iw,
        fw,
        x_d_x,
        x_d_y,
        v0,
        v1,
        gain,
        T_main,
    )
    out[o_res] = residual
    out[o_res + 1] = iw[ik_kernels.IW_QP_ITER]
    if not (0.0 <= residual <= fpack[F_EQ_TOL]):  # -1: bound violation; NaN: non-finite
        return IK_SOLVE + tag
    # supervisor (`Supervisor.check_step` of a running step)
    good = out[o_good : o_good + n]
    code = safety_kernels.check_step(
        q_cmd,
        dq,
        calls.float_array(ipack[K_Q_MIN], n),
        calls.float_array(ipack[K_Q_MAX], n),
        tau_ext,
        fpack[F_REFLEX],
        bal[balance_kernels.CMD_ALPHA : balance_kernels.CMD_ALPHA + 4],
        bal[balance_kernels.CMD_BETA : balance_kernels.CMD_BETA + 4],
        fpack[F_FALL],
        0,
        int(fpack[F_MAX_PREDICT]),
        calls.float_array(ipack[K_Q_PROPOSED], n),
        good,
    )
    if code != safety_kernels.PASSED and code != safety_kernels.CLIPPED:
        return SUPERVISOR + tag
    for i in range(n):
        out[o_cmd + i] = good[i]
        out[o_qcmd + i] = good[i]
    return (DONE_CLIPPED if code == safety_kernels.CLIPPED else DONE_PASSED) + tag
