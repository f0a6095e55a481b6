# mypy: disable-error-code="call-arg"
"""numba kernels of the external-torque estimators' updates (`[performance] kernels`).

- `momentum_update`: `MomentumObserver`'s arithmetic after the bindings' MuJoCo calls;
- `momentum_step`: its whole step in one call, the MuJoCo calls included (libmujoco's functions by
  address, `native`; the same C functions on the same MjData: bitwise the bindings' values);
- `rest_offset_step`: `RestOffsetEstimator`'s per-step logic after the start-up (the learning
  itself, a window mean, stays in numpy); `momentum_rest_step`: both steps in one call;
- `inverse_kernels.inverse_dynamics_step`: `InverseDynamicsEstimator`'s step with mj_inverse (its
  own module: loaded only where that estimator is constructed).

The operations of the numpy path, element by element and in the same order (the matrix-vector
products as plain sums over j, which may round differently from BLAS: the momentum observer's
paths agree to round-off, the others bit for bit). The persistent arrays are reached through one
int64 pack of addresses per object (numba's dispatch costs ~90 ns per array argument); their owners
keep them alive and write them only in place. Imported only when the kernels are selected (it
imports numba).
"""

from __future__ import annotations

import numpy as np

from nullspace_balance.kernels import jit
from nullspace_balance.native import calls  # (a module: its helpers are no kernels here)


@jit
def momentum_update(
    sigma: np.ndarray,
    r: np.ndarray,
    tau: np.ndarray,
    bias: np.ndarray,
    bias_prev: np.ndarray,
    mass: np.ndarray,
    mass_prev: np.ndarray,
    qd: np.ndarray,
    qd_prev: np.ndarray,
    p0: np.ndarray,
    dt: float,
    kd: float,
) -> None:
    """sigma += dt tau - 0.5 dt (b + b_prev) + 0.5 (M - M_prev)(qd + qd_prev) + dt r;
    r = K_d (M qd - p0 - sigma), in place (eq. 25's discretisation, MomentumObserver)."""
    n = sigma.shape[0]
    half_dt = 0.5 * dt
    for i in range(n):
        mdot_qd = 0.0
        for j in range(n):
            mdot_qd += (0.5 * (mass[i, j] - mass_prev[i, j])) * (qd[j] + qd_prev[j])
        s = sigma[i] + tau[i] * dt
        s = s - (bias[i] + bias_prev[i]) * half_dt
        s = s + mdot_qd
        s = s + r[i] * dt
        sigma[i] = s
    for i in range(n):
        p = 0.0
        for j in range(n):
            p += mass[i, j] * qd[j]
        r[i] = ((p - p0[i]) - sigma[i]) * kd


# `momentum_step`'s int64 pack (`MomentumObserver._fused_pack`): pointers, sizes, C functions
P_MODEL, P_DATA, P_QPOS, P_QVEL, P_FULL_M, P_BIAS, P_PASSIVE, P_QFRC_BIAS = range(8)
P_SIGMA, P_R, P_BIAS_PREV, P_M_PREV, P_QD_PREV, P_P0 = range(8, 14)
P_NV, P_DOF, P_N = range(14, 17)
P_KINEMATICS, P_COM_POS, P_MAKE_M, P_COM_VEL, P_PASSIVE_FN, P_RNE, P_FULL_M_FN = range(17, 24)
PACK_SIZE = 24

STEP_DONE, STEP_NOT_FINITE, STEP_GENERAL = 0, 1, 2


@jit
def momentum_step(
    q: np.ndarray, qd: np.ndarray, tau: np.ndarray, pack: np.ndarray, dt: float, kd: float
) -> int:
    """`MomentumObserver.update`'s step after the dt / K_d logic, in one call (`[performance]
    kernels` with libmujoco's functions, `native.mujoco_c()`).

    STEP_GENERAL (nothing touched) if q, qd, tau are not n long; STEP_NOT_FINITE (nothing touched)
    if an entry is not finite; else STEP_DONE after: q, qd into the nominal MjData's arm block;
    mj_kinematics, mj_comPos, mj_makeM, mj_comVel, mj_passive, mj_rne(flg_acc=0, qfrc_bias),
    mj_fullM (`_NominalDynamics.evaluate_into`'s light path: the same C functions on the same
    data); M the arm's block of the full matrix, b = qfrc_bias - qfrc_passive; `momentum_update`'s
    arithmetic on them; then M, b, qd become the previous step's (`_finish_update`)."""
    n = pack[P_N]
    if q.shape[0] != n or qd.shape[0] != n or tau.shape[0] != n:
        return STEP_GENERAL
    for i in range(n):
        if not (np.isfinite(q[i]) and np.isfinite(qd[i]) and np.isfinite(tau[i])):
            return STEP_NOT_FINITE
    nv, dof = pack[P_NV], pack[P_DOF]
    qpos = calls.float_array(pack[P_QPOS], n)
    qvel = calls.float_array(pack[P_QVEL], n)
    for i in range(n):
        qpos[i] = q[i]
        qvel[i] = qd[i]
    m, d = pack[P_MODEL], pack[P_DATA]
    calls.c_call(pack[P_KINEMATICS], (m, d))
    calls.c_call(pack[P_COM_POS], (m, d))
    calls.c_call(pack[P_MAKE_M], (m, d))
    calls.c_call(pack[P_COM_VEL], (m, d))
    calls.c_call(pack[P_PASSIVE_FN], (m, d))
    calls.c_call(pack[P_RNE], (m, d, np.int32(0), pack[P_QFRC_BIAS]))
    calls.c_call(pack[P_FULL_M_FN], (m, d, pack[P_FULL_M]))
    full_m = calls.float_matrix(pack[P_FULL_M], nv, nv)
    qfrc_bias = calls.float_array(pack[P_BIAS], n)
    qfrc_passive = calls.float_array(pack[P_PASSIVE], n)
    sigma = calls.float_array(pack[P_SIGMA], n)
    r = calls.float_array(pack[P_R], n)
    bias_prev = calls.float_array(pack[P_BIAS_PREV], n)
    mass_prev = calls.float_matrix(pack[P_M_PREV], n, n)
    qd_prev = calls.float_array(pack[P_QD_PREV], n)
    p0 = calls.float_array(pack[P_P0], n)
    # momentum_update's operations, with mass = the block of full_m and bias computed per entry
    half_dt = 0.5 * dt
    for i in range(n):
        mdot_qd = 0.0
        for j in range(n):
            mdot_qd += (0.5 * (full_m[dof + i, dof + j] - mass_prev[i, j])) * (qd[j] + qd_prev[j])
        b = qfrc_bias[i] - qfrc_passive[i]
        s = sigma[i] + tau[i] * dt
        s = s - (b + bias_prev[i]) * half_dt
        s = s + mdot_qd
        s = s + r[i] * dt
        sigma[i] = s
        bias_prev[i] = b  # row i's last use of the previous b
    for i in range(n):
        p = 0.0
        for j in range(n):
            p += full_m[dof + i, dof + j] * qd[j]
        r[i] = ((p - p0[i]) - sigma[i]) * kd
    for i in range(n):
        for j in range(n):
            mass_prev[i, j] = full_m[dof + i, dof + j]
        qd_prev[i] = qd[i]
    return STEP_DONE


# `rest_offset_step`'s state (`RestOffsetEstimator._state`, float64): window count and head,
# the start-up offset still provisional (1.0 / 0.0), the settings' speed and relearn bounds, and
# the offsets taken (`RestOffsetEstimator.learned_count`)
S_COUNT, S_HEAD, S_PROVISIONAL, S_SPEED, S_RELEARN, S_LEARNED = range(6)
STATE_SIZE = 6
# its int64 pack (`RestOffsetEstimator._pack`): the estimator's owned arrays and their sizes
R_OFFSET, R_Q_LEARNED, R_ESTIMATE, R_RAW, R_RING, R_STATE, R_N, R_ROWS = range(8)
REST_PACK_SIZE = 8

REST_DONE, REST_GENERAL = 0, 2


@jit
def learn_window(
    ring: np.ndarray,
    head: int,
    q: np.ndarray,
    q_learned: np.ndarray,
    offset: np.ndarray,
    state: np.ndarray,
) -> None:
    """`RestOffsetEstimator._learn_and_subtract`'s learn of a full window: offset = the mean of
    its rows oldest first (row `head` on), summed row by row as `np.mean(rows, axis=0)` does, then
    divided by their count; the pose q learned, the offset no longer provisional, one more taken."""
    rows, n = ring.shape
    for i in range(n):
        offset[i] = 0.0  # numpy's sum starts from its identity (a column of -0.0 sums to 0.0)
    for k in range(rows):
        row = head + k
        if row >= rows:
            row -= rows
        for i in range(n):
            offset[i] += ring[row, i]
    for i in range(n):
        offset[i] = offset[i] / rows
        q_learned[i] = q[i]
    state[S_PROVISIONAL] = 0.0
    state[S_LEARNED] += 1.0


@jit
def rest_offset_step(raw: np.ndarray, q: np.ndarray, qd: np.ndarray, pack: np.ndarray) -> int:
    """`RestOffsetEstimator.update` after the start-up, on float64 arrays (`[performance] kernels`).

    REST_GENERAL (nothing touched) if a size differs from the estimator's n. Else the frame counts
    as rest when every qd is finite with max |qd| < speed and every q is finite: raw goes into the
    window (the ring's row `head`), otherwise a non-empty window is emptied. A full window at a
    provisional offset, or at a pose more than `relearn` (largest joint) from the learned one:
    the window's mean is learned here (`learn_window`). Then estimate = raw - offset:
    REST_DONE."""
    n, rows = pack[R_N], pack[R_ROWS]
    if raw.shape[0] != n or q.shape[0] != n or qd.shape[0] != n:
        return REST_GENERAL
    state = calls.float_array(pack[R_STATE], STATE_SIZE)
    still = True
    fastest = -np.inf
    for i in range(n):
        v = qd[i]
        if not np.isfinite(v):
            still = False
            break
        fastest = max(fastest, abs(v))
    still = still and fastest < state[S_SPEED]
    if still:
        for i in range(n):
            if not np.isfinite(q[i]):
                still = False
                break
    count, head = int(state[S_COUNT]), int(state[S_HEAD])
    if still:
        ring = calls.float_matrix(pack[R_RING], rows, n)
        for i in range(n):
            ring[head, i] = raw[i]
        head = (head + 1) % rows
        count = min(count + 1, rows)
    elif count > 0:
        count = 0
    state[S_COUNT] = count
    state[S_HEAD] = head
    q_learned = calls.float_array(pack[R_Q_LEARNED], n)
    if count == rows:
        learn = state[S_PROVISIONAL] != 0.0
        if not learn:
            # float(np.max(np.abs(q - q_learned))) > relearn: a NaN difference makes the max NaN
            farthest = -np.inf
            for i in range(n):
                gap = abs(q[i] - q_learned[i])
                if np.isnan(gap):
                    farthest = np.nan
                    break
                farthest = max(farthest, gap)
            learn = farthest > state[S_RELEARN]
        if learn:
            learn_window(calls.float_matrix(pack[R_RING], rows, n), head, q, q_learned,
                          calls.float_array(pack[R_OFFSET], n), state)  # fmt: skip
    offset = calls.float_array(pack[R_OFFSET], n)
    estimate = calls.float_array(pack[R_ESTIMATE], n)
    for i in range(n):
        estimate[i] = raw[i] - offset[i]
    return REST_DONE


@jit
def momentum_rest_step(
    q: np.ndarray,
    qd: np.ndarray,
    tau: np.ndarray,
    pack: np.ndarray,
    dt: float,
    kd: float,
    rest_pack: np.ndarray,
) -> int:
    """`momentum_step`, then (unless it returned STEP_GENERAL) `rest_offset_step` on its raw
    estimate -r (into the rest pack's raw array; also when the frame was rejected and r held):
    what `RestOffsetEstimator.update` does around `MomentumObserver.update`, in one call.
    Returns 4 * momentum status + rest status (4 * STEP_GENERAL alone: nothing touched)."""
    status = momentum_step(q, qd, tau, pack, dt, kd)
    if status == STEP_GENERAL:
        return 4 * STEP_GENERAL
    n = pack[P_N]
    r = calls.float_array(pack[P_R], n)
    raw = calls.float_array(rest_pack[R_RAW], rest_pack[R_N])
    if raw.shape[0] != n:
        return 4 * status + REST_GENERAL
    for i in range(n):
        raw[i] = -r[i]
    return 4 * status + rest_offset_step(raw, q, qd, rest_pack)
