# mypy: disable-error-code="call-arg"
"""numba kernels of the inverse-dynamics estimator's update (`InverseDynamicsEstimator`,
`[performance] kernels`): its step in one call, mj_inverse called by address (`native`); and
that step with the rest offset's (`RestOffsetEstimator`) in one call (`inverse_rest_step`).

The numpy path's operations entry by entry in the same order (bit for bit the same values). Its
own module (not `sensing.kernels`): imported and loaded only where that estimator is constructed.
"""

from __future__ import annotations

import numpy as np

from nullspace_balance.kernels import jit
from nullspace_balance.native import calls  # (a module: its helpers are no kernels here)
from nullspace_balance.sensing.kernels import (
    R_N,
    R_RAW,
    REST_GENERAL,
    STEP_DONE,
    STEP_GENERAL,
    STEP_NOT_FINITE,
    rest_offset_step,
)

# `inverse_dynamics_step`'s int64 pack (`InverseDynamicsEstimator._pack`)
I_MODEL, I_DATA, I_QPOS, I_QVEL, I_QACC, I_INVERSE_OUT, I_BIAS, I_PASSIVE = range(8)
I_QD_PREV, I_BIAS_PREV, I_ESTIMATE, I_ACC_Z1, I_ACC_Z2, I_MEAS_Z1, I_MEAS_Z2, I_COEFFS = range(
    8, 16
)
I_NQ, I_NV, I_QPOS_START, I_DOF, I_N, I_INVERSE_FN = range(16, 22)
INVERSE_PACK_SIZE = 22


@jit
def inverse_dynamics_step(
    q: np.ndarray, qd: np.ndarray, tau: np.ndarray, pack: np.ndarray, dt: float
) -> int:
    """`InverseDynamicsEstimator.update`'s step after the dt logic, in one call: STEP_GENERAL or
    STEP_NOT_FINITE with nothing touched (as `momentum_step`), else STEP_DONE after the numpy
    path's operations entry by entry: qdd = (qd - qd_prev) / dt through the acceleration low-pass
    (coefficients b0, b1, b2, a1, a2); the nominal MjData at (q, qd) with hinge positions,
    velocities and accelerations 0; mj_inverse (without sensors); tau_nom = qfrc_inverse, b = qfrc_bias -
    qfrc_passive (arm block); the measured part tau - (b + b_prev) / 2 through the same low-pass;
    estimate = measured - (tau_nom - b); qd, b become the previous step's."""
    n = pack[I_N]
    if q.shape[0] != n or qd.shape[0] != n or tau.shape[0] != n:
        return STEP_GENERAL
    for i in range(n):
        if not (np.isfinite(q[i]) and np.isfinite(qd[i]) and np.isfinite(tau[i])):
            return STEP_NOT_FINITE
    nq, nv, qpos_start, dof = pack[I_NQ], pack[I_NV], pack[I_QPOS_START], pack[I_DOF]
    coeffs = calls.float_array(pack[I_COEFFS], 5)
    b0, b1, b2, a1, a2 = coeffs[0], coeffs[1], coeffs[2], coeffs[3], coeffs[4]
    qd_prev = calls.float_array(pack[I_QD_PREV], n)
    acc_z1 = calls.float_array(pack[I_ACC_Z1], n)
    acc_z2 = calls.float_array(pack[I_ACC_Z2], n)
    qpos = calls.float_array(pack[I_QPOS], nq)
    qvel = calls.float_array(pack[I_QVEL], nv)
    qacc = calls.float_array(pack[I_QACC], nv)
    qpos[:] = 0.0
    qvel[:] = 0.0
    qacc[:] = 0.0
    for i in range(n):
        x = (qd[i] - qd_prev[i]) / dt
        y = b0 * x + acc_z1[i]
        acc_z1[i] = b1 * x - a1 * y + acc_z2[i]
        acc_z2[i] = b2 * x - a2 * y
        qd_prev[i] = qd[i]
        qpos[qpos_start + i] = q[i]
        qvel[dof + i] = qd[i]
        qacc[dof + i] = y
    # mj_inverseSkip(m, d, mjSTAGE_NONE, skipsensor=1), as `_NominalDynamics.inverse`
    calls.c_call(pack[I_INVERSE_FN], (pack[I_MODEL], pack[I_DATA], np.int32(0), np.int32(1)))
    tau_nom = calls.float_array(pack[I_INVERSE_OUT], n)
    qfrc_bias = calls.float_array(pack[I_BIAS], n)
    qfrc_passive = calls.float_array(pack[I_PASSIVE], n)
    bias_prev = calls.float_array(pack[I_BIAS_PREV], n)
    meas_z1 = calls.float_array(pack[I_MEAS_Z1], n)
    meas_z2 = calls.float_array(pack[I_MEAS_Z2], n)
    estimate = calls.float_array(pack[I_ESTIMATE], n)
    for i in range(n):
        b = qfrc_bias[i] - qfrc_passive[i]
        x = tau[i] - 0.5 * (b + bias_prev[i])
        y = b0 * x + meas_z1[i]
        meas_z1[i] = b1 * x - a1 * y + meas_z2[i]
        meas_z2[i] = b2 * x - a2 * y
        estimate[i] = y - (tau_nom[i] - b)
        bias_prev[i] = b
    return STEP_DONE


@jit
def inverse_rest_step(
    q: np.ndarray,
    qd: np.ndarray,
    tau: np.ndarray,
    pack: np.ndarray,
    dt: float,
    rest_pack: np.ndarray,
) -> int:
    """`inverse_dynamics_step`, then (unless it returned STEP_GENERAL) `rest_offset_step` on its
    raw estimate (copied into the rest pack's raw array; also when the frame was rejected and the
    estimate held): what `RestOffsetEstimator.update` does around `InverseDynamicsEstimator.update`,
    in one call (as `sensing.kernels.momentum_rest_step` for the momentum observer). Returns
    4 * estimator status + rest status (4 * STEP_GENERAL alone: nothing touched)."""
    status = inverse_dynamics_step(q, qd, tau, pack, dt)
    if status == STEP_GENERAL:
        return 4 * STEP_GENERAL
    n = pack[I_N]
    estimate = calls.float_array(pack[I_ESTIMATE], n)
    raw = calls.float_array(rest_pack[R_RAW], rest_pack[R_N])
    if raw.shape[0] != n:
        return 4 * status + REST_GENERAL
    for i in range(n):
        raw[i] = estimate[i]
    return 4 * status + rest_offset_step(raw, q, qd, rest_pack)
