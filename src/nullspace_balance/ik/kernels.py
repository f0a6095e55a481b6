"""numba kernels of the IK solver's hot path (`IkSolver.solve_prepared`, `[performance] kernels`).

`well_conditioned`: the Cholesky test of J J^T - t^2 I that `_well_conditioned_function` runs with
LAPACK (the same decision except for sigma_min within round-off of the threshold);
`clip_and_residual`: the HARD step's clip to the bounds, its bound check and max |J dq - dx|
(NaN propagates as through np.maximum / np.minimum); `step_bounds`: eq. 18's joint-step bounds of
`JointStepBounds.write` (bit for bit). Imported only when the kernels are selected.

The native step (`ik.stepper`, where `native.mujoco_c()` finds libmujoco): `kinematics_update`
(`ArmKinematics.update`'s mj_kinematics + mj_comPos, bit for bit), `native_rows` (that, the
flange's mj_jacSite, `main_task_rows`, the height-hold rows, and for a stack with no subtask left
to Python H = W'W, g, the bounds, daqp's bound arrays and the conditioning test), `native_cost`,
`native_finish`; `interaction_rows` (called by `native_rows`) the interaction subtasks' rows
from a program and per-step inputs staged by Python (`IkStepper._plan_program`), the obstacle
query included (it calls `subtask_kernels`' and `distance_kernels`' kernels: numba's disk
cache of `native_rows` / `native_step` does not see edits of those modules, as for
`native/calls.py`: clear the `__pycache__` `*.nbi` / `*.nbc` files after editing them);
`native_step` and `hard_direct` also call daqp's C function daqp_quadprog
(`backends.daqp.quadprog_c`, daqp 0.11.0) as `daqp.solve` does, bit for bit. They take few
arguments: the addresses of the arrays they work on in one int64 workspace (`IW_*`; the owners
keep them alive), settings in one float64 one (`FW_*`). H and g are summed in the kernel's order
(BLAS's differs): equal to round-off; everything else as the numpy path computes it.
"""

from __future__ import annotations

import math

import numpy as np

from nullspace_balance.ik import distance_kernels as dk
from nullspace_balance.ik import subtask_kernels as sk
from nullspace_balance.kernels import jit
from nullspace_balance.native import calls
from nullspace_balance.native.calls import c_call, c_call_double


@jit
def well_conditioned(J: np.ndarray, threshold_sq: float, work: np.ndarray) -> bool:
    """True iff J J^T - threshold_sq I is positive definite (sigma_min(J) > threshold)."""
    m, n = J.shape
    for i in range(m):
        for j in range(i + 1):
            s = 0.0
            for k in range(n):
                s += J[i, k] * J[j, k]
            if i == j:
                s -= threshold_sq
            work[i, j] = s
    for j in range(m):
        d = work[j, j]
        for k in range(j):
            d -= work[j, k] * work[j, k]
        if not d > 0.0:  # also False for NaN
            return False
        d = math.sqrt(d)
        work[j, j] = d
        for i in range(j + 1, m):
            s = work[i, j]
            for k in range(j):
                s -= work[i, k] * work[j, k]
            work[i, j] = s / d
    return True


@jit
def clip_and_residual(
    x: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    J: np.ndarray,
    dx: np.ndarray,
    dq_out: np.ndarray,
    bound_tol_sq: float,
) -> float:
    """dq = min(max(x, lo), hi) into dq_out; -1.0 if ||x - dq||^2 > bound_tol_sq (or NaN), else
    max_i |(J dq - dx)_i| (NaN if any entry is NaN)."""
    n = x.shape[0]
    violation = 0.0
    for i in range(n):
        v = x[i]
        a = lo[i]
        b = hi[i]
        if v != v or a != a or b != b:
            v = math.nan
        else:
            if v < a:
                v = a
            if v > b:
                v = b
        dq_out[i] = v
        e = x[i] - v
        violation += e * e
    if not violation <= bound_tol_sq:
        return -1.0
    residual = 0.0
    for i in range(J.shape[0]):
        s = 0.0
        for j in range(n):
            s += J[i, j] * dq_out[j]
        r = s - dx[i]
        if r != r:
            return math.nan
        if abs(r) > residual:
            residual = abs(r)
    return residual


@jit
def step_bounds(
    q: np.ndarray,
    soft_lo: np.ndarray,
    soft_hi: np.ndarray,
    v: np.ndarray,
    step_back: np.ndarray,
    dq_min_out: np.ndarray,
    dq_max_out: np.ndarray,
) -> None:
    """`JointStepBounds.write` (eq. 18): dq_min = min(max(-v, soft_lo - q), step_back), dq_max =
    max(min(v, soft_hi - q), -step_back), NaN propagating as through np.maximum / np.minimum (the
    same values, bit for bit: subtraction, negation, min and max are exact)."""
    for i in range(q.shape[0]):
        lo = soft_lo[i] - q[i]
        hi = soft_hi[i] - q[i]
        if lo == lo:  # not NaN (v and step_back are finite)
            m = -v[i]
            if m > lo:
                lo = m
            if step_back[i] < lo:
                lo = step_back[i]
        if hi == hi:
            m = v[i]
            if m < hi:
                hi = m
            m = -step_back[i]
            if m > hi:
                hi = m
        dq_min_out[i] = lo
        dq_max_out[i] = hi


@jit
def main_task_rows(
    R_desired: np.ndarray,
    R: np.ndarray,
    p: np.ndarray,
    J: np.ndarray,
    x_d_x: float,
    x_d_y: float,
    v_x: float,
    v_y: float,
    gain: float,
    T: float,
    J_out: np.ndarray,
    dx_out: np.ndarray,
    rotvec_out: np.ndarray,
) -> tuple[float, float]:
    """`MainTask.write_rows` (eq. 21-22): rotvec_out = the rotation vector of R_d R^T (MuJoCo's
    mju_mat2Quat then mju_quat2Vel, the same formulas: agrees to round-off), dx_out = [v T + k e;
    k rotvec], J_out = rows 0, 1, 3, 4, 5 of J; returns the position error (x_d - x, y_d - y)."""
    E = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            E[i, j] = (
                R_desired[i, 0] * R[j, 0] + R_desired[i, 1] * R[j, 1] + R_desired[i, 2] * R[j, 2]
            )
    # mju_mat2Quat: the largest of w, x, y, z first
    tr = E[0, 0] + E[1, 1] + E[2, 2]
    if tr > 0.0:
        w = 0.5 * math.sqrt(1.0 + tr)
        x = 0.25 * (E[2, 1] - E[1, 2]) / w
        y = 0.25 * (E[0, 2] - E[2, 0]) / w
        z = 0.25 * (E[1, 0] - E[0, 1]) / w
    elif E[0, 0] > E[1, 1] and E[0, 0] > E[2, 2]:
        x = 0.5 * math.sqrt(1.0 + E[0, 0] - E[1, 1] - E[2, 2])
        w = 0.25 * (E[2, 1] - E[1, 2]) / x
        y = 0.25 * (E[0, 1] + E[1, 0]) / x
        z = 0.25 * (E[0, 2] + E[2, 0]) / x
    elif E[1, 1] > E[2, 2]:
        y = 0.5 * math.sqrt(1.0 - E[0, 0] + E[1, 1] - E[2, 2])
        w = 0.25 * (E[0, 2] - E[2, 0]) / y
        x = 0.25 * (E[0, 1] + E[1, 0]) / y
        z = 0.25 * (E[1, 2] + E[2, 1]) / y
    else:
        z = 0.5 * math.sqrt(1.0 - E[0, 0] - E[1, 1] + E[2, 2])
        w = 0.25 * (E[1, 0] - E[0, 1]) / z
        x = 0.25 * (E[0, 2] + E[2, 0]) / z
        y = 0.25 * (E[1, 2] + E[2, 1]) / z
    norm = math.sqrt((w * w + x * x) + (y * y + z * z))  # mju_normalize4
    if norm < 1e-15:  # mjMINVAL
        w, x, y, z = 1.0, 0.0, 0.0, 0.0
    elif abs(norm - 1.0) > 1e-15:
        inv = 1.0 / norm
        w, x, y, z = w * inv, x * inv, y * inv, z * inv
    # mju_quat2Vel(quat, dt = 1)
    sin_half = math.sqrt(x * x + y * y + z * z)  # mju_normalize3 of the axis
    ax, ay, az = x, y, z
    if sin_half < 1e-15:
        ax, ay, az = 1.0, 0.0, 0.0
    elif abs(sin_half - 1.0) > 1e-15:
        inv = 1.0 / sin_half
        ax, ay, az = x * inv, y * inv, z * inv
    angle = 2.0 * math.atan2(sin_half, w)
    if angle > math.pi:
        angle -= 2.0 * math.pi
    r_x, r_y, r_z = ax * angle, ay * angle, az * angle
    rotvec_out[0] = r_x
    rotvec_out[1] = r_y
    rotvec_out[2] = r_z
    e_x = x_d_x - p[0]
    e_y = x_d_y - p[1]
    dx_out[0] = v_x * T + gain * e_x
    dx_out[1] = v_y * T + gain * e_y
    dx_out[2] = gain * r_x
    dx_out[3] = gain * r_y
    dx_out[4] = gain * r_z
    n = J.shape[1]
    for j in range(n):
        J_out[0, j] = J[0, j]
        J_out[1, j] = J[1, j]
        J_out[2, j] = J[3, j]
        J_out[3, j] = J[4, j]
        J_out[4, j] = J[5, j]
    return e_x, e_y


# --- the native IK step (`ik.stepper`, `native.mujoco_c()`): libmujoco called from the kernels ---
# Integer workspace `iw` (int64): addresses of the arrays and C objects the kernels read and write
# (their owners keep them alive) and the plan's shape; float workspace `fw` (float64): settings
# and the height-hold parameters. Indices:
IW_MODEL = 0  # mjModel*
IW_DATA = 1  # mjData*
IW_FN_KINEMATICS = 2  # mj_kinematics
IW_FN_COM_POS = 3  # mj_comPos
IW_FN_JAC_SITE = 4  # mj_jacSite
IW_QPOS = 5  # &data.qpos[first arm joint] (the arm's qpos addresses are one ascending run)
IW_N = 6  # n joints
# the kinematics update (`kinematics_update`) uses the entries above only
IW_SITE = 7  # the flange site id
IW_NV = 8  # model.nv
IW_DOF = 9  # first arm dof (one ascending run)
IW_JAC = 10  # [J_p; J_r] buffer (6, nv) of `ArmKinematics`
IW_SITE_XPOS = 11  # &data.site_xpos[site]
IW_SITE_XMAT = 12  # &data.site_xmat[site]
IW_J_MAIN = 13  # J_main (5, n)
IW_DX = 14  # dx_main (5,)
IW_LO = 15  # dq_min (n,)
IW_HI = 16  # dq_max (n,)
IW_SOFT_LO = 17  # `JointStepBounds` arrays (n,) each
IW_SOFT_HI = 18
IW_V = 19
IW_STEP_BACK = 20
IW_GRAM = 21  # (5, 5) work array of the conditioning test
IW_BU = 22  # daqp's upper bounds (n + 5,), 0: not written (another backend)
IW_BL = 23  # daqp's lower bounds (n + 5,)
IW_W = 24  # the plan's W (rows, n)
IW_WS = 25  # the plan's Ws (rows,)
IW_H = 26  # the plan's H (n, n)
IW_G = 27  # the plan's g (n,)
IW_ROWS = 28  # rows of W
IW_FUSED = 29  # 1: `native_rows` also forms the cost and the bounds (no subtask left to Python)
IW_N_HEIGHT = 30  # number of height-hold row writers
IW_HEIGHT = 31  # then per writer: its row in W, the offset of (z0, weight, gain) in fw
IW_QP_FN = IW_HEIGHT + 2 * 8  # (up to 8 height-hold writers) daqp_quadprog, 0: not called here
IW_QP_PROBLEM = IW_QP_FN + 1  # the DAQPProblem (`backends.daqp.problem_words`), 10 words
IW_QP_SETTINGS = IW_QP_FN + 2  # the DAQPSettings (`QuadprogC.settings`), 17 words
IW_QP_WORK = IW_QP_FN + 3  # their copies that daqp gets (27 words; as fresh as daqp.solve's)
IW_QP_RESULT = IW_QP_FN + 4  # the DAQPResult (`backends.daqp.result_words`), 8 words
IW_QP_X = IW_QP_FN + 5  # its x (n,)
IW_QP_ITER = IW_QP_FN + 6  # out: daqp's iterations
# the interaction subtasks' rows (`interaction_rows`): the plan's program (int64, `P_*` / `OP_*`)
# and its per-step inputs (float64, staged by `IkStepper._stage_inputs`); 0: none
IW_PROGRAM = IW_QP_FN + 7
IW_INPUTS = IW_QP_FN + 8
IW_SIZE = IW_QP_FN + 9

FW_SV_ON = 0  # 1.0: the conditioning test is on (threshold > 0)
FW_SV_SQ = 1  # threshold^2
FW_BOUND_TOL_SQ = 2  # bound_tolerance^2
FW_HEIGHT = 3  # (z0, weight, gain) per height-hold writer
FW_SIZE = FW_HEIGHT + 3 * 8


@jit
def kinematics_update(q: np.ndarray, iw: np.ndarray) -> None:
    """`ArmKinematics.update`'s MuJoCo part: the arm's qpos = q, mj_kinematics, mj_comPos (the
    bindings' calls, bit for bit)."""
    qpos = calls.float_array(iw[IW_QPOS], iw[IW_N])
    for i in range(q.shape[0]):
        qpos[i] = q[i]
    c_call(iw[IW_FN_KINEMATICS], (iw[IW_MODEL], iw[IW_DATA]))  # type: ignore[call-arg]
    c_call(iw[IW_FN_COM_POS], (iw[IW_MODEL], iw[IW_DATA]))


@jit
def native_cost(q: np.ndarray, iw: np.ndarray, fw: np.ndarray) -> bool:
    """H = W'W, g = -(Ws W), eq. 18's bounds (`step_bounds`), daqp's bound arrays (bounds first,
    then dx_main for the equality rows) and the conditioning test of J_main (its result); after
    `native_rows` and the subtasks that Python writes, or called by `native_rows`."""
    n = iw[IW_N]
    rows = iw[IW_ROWS]
    W = calls.float_matrix(iw[IW_W], rows, n)
    Ws = calls.float_array(iw[IW_WS], rows)
    H = calls.float_matrix(iw[IW_H], n, n)
    g = calls.float_array(iw[IW_G], n)
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for k in range(rows):
                s += W[k, i] * W[k, j]
            H[i, j] = s
            H[j, i] = s
        s = 0.0
        for k in range(rows):
            s += Ws[k] * W[k, i]
        g[i] = -s
    lo = calls.float_array(iw[IW_LO], n)
    hi = calls.float_array(iw[IW_HI], n)
    step_bounds(
        q,
        calls.float_array(iw[IW_SOFT_LO], n),
        calls.float_array(iw[IW_SOFT_HI], n),
        calls.float_array(iw[IW_V], n),
        calls.float_array(iw[IW_STEP_BACK], n),
        lo,
        hi,
    )
    dx = calls.float_array(iw[IW_DX], 5)
    if iw[IW_BU] != 0:
        bu = calls.float_array(iw[IW_BU], n + 5)
        bl = calls.float_array(iw[IW_BL], n + 5)
        for i in range(n):
            bu[i] = hi[i]
            bl[i] = lo[i]
        for i in range(5):
            bu[n + i] = dx[i]
            bl[n + i] = dx[i]
    if fw[FW_SV_ON] != 0.0:
        return well_conditioned(
            calls.float_matrix(iw[IW_J_MAIN], 5, n),
            fw[FW_SV_SQ],
            calls.float_matrix(iw[IW_GRAM], 5, 5),
        )
    return True


@jit
def native_rows(
    q: np.ndarray,
    R_desired: np.ndarray,
    rotvec_out: np.ndarray,
    iw: np.ndarray,
    fw: np.ndarray,
    x_d_x: float,
    x_d_y: float,
    v_x: float,
    v_y: float,
    gain: float,
    T: float,
) -> bool:
    """One IK step's rows at q in one call: `kinematics_update`, mj_jacSite of the flange,
    `main_task_rows` on the flange's pose and Jacobian columns, the height-hold rows
    (`HeightHold.write_rows`: w J_z, gain (z0 - z) w); with `IW_FUSED` also
    `native_cost` (its conditioning test is the result; True otherwise)."""
    kinematics_update(q, iw)
    n = iw[IW_N]
    nv = iw[IW_NV]
    jac = iw[IW_JAC]
    site = np.int32(iw[IW_SITE])
    c_call(iw[IW_FN_JAC_SITE], (iw[IW_MODEL], iw[IW_DATA], jac, jac + 24 * nv, site))  # type: ignore[call-arg]
    d0 = iw[IW_DOF]
    J = calls.float_matrix(jac, 6, nv)[:, d0 : d0 + n]
    p = calls.float_array(iw[IW_SITE_XPOS], 3)
    R = calls.float_matrix(iw[IW_SITE_XMAT], 3, 3)
    main_task_rows(
        R_desired, R, p, J, x_d_x, x_d_y, v_x, v_y, gain, T,
        calls.float_matrix(iw[IW_J_MAIN], 5, n), calls.float_array(iw[IW_DX], 5), rotvec_out,
    )  # fmt: skip
    W = calls.float_matrix(iw[IW_W], iw[IW_ROWS], n)
    Ws = calls.float_array(iw[IW_WS], iw[IW_ROWS])
    for k in range(iw[IW_N_HEIGHT]):
        r = iw[IW_HEIGHT + 2 * k]
        f = iw[IW_HEIGHT + 2 * k + 1]
        z0 = fw[f]
        w = fw[f + 1]
        gain = fw[f + 2]
        for j in range(n):
            W[r, j] = J[2, j] * w
        Ws[r] = gain * (z0 - p[2]) * w
    if iw[IW_PROGRAM] != 0:
        interaction_rows(q, iw)
    if iw[IW_FUSED] != 0:
        return native_cost(q, iw, fw)
    return True


@jit
def native_finish(x: np.ndarray, dq_out: np.ndarray, iw: np.ndarray, fw: np.ndarray) -> float:
    """`clip_and_residual` of daqp's x on the workspace's bounds and main-task rows."""
    n = iw[IW_N]
    return clip_and_residual(
        x,
        calls.float_array(iw[IW_LO], n),
        calls.float_array(iw[IW_HI], n),
        calls.float_matrix(iw[IW_J_MAIN], 5, n),
        calls.float_array(iw[IW_DX], 5),
        dq_out,
        fw[FW_BOUND_TOL_SQ],
    )


# --- the interaction subtasks' rows (`interaction_rows`, `IkStepper._plan_native`) ---
# The program (int64) starts with a header: whether and how to run the obstacle-distance query
# (`ObstacleDistanceQuery`'s kernel arrays) and the number of ops; then one record per subtask.
P_QUERY = 0  # 1: run `distance_kernels.obstacle_distances` before the ops
P_Q_HEADER = 1  # its header (int64, `distance_kernels.HEADER_SIZE`)
P_Q_INDEX = 2  # its index (int64) and the index's length
P_Q_INDEX_LEN = 3
P_Q_SCRATCH = 4  # its scratch (float64) and the scratch's length
P_Q_SCRATCH_LEN = 5
P_Q_OUT = 6  # its output rows (float64, (k_max, OUT_FIXED + n)) and k_max
P_Q_OUT_ROWS = 7
P_Q_COUNT = 8  # inputs: k obstacles (-1: none, `SubtaskContext.obstacles` None), then k x 3
#   (not checked for finiteness by Python: the kernel does)
P_Q_DISTMAX = 9  # inputs: distmax [m] (a float)
P_N_OPS = 10
P_POW = 11  # the C library's pow (Python's float ** calls it: not always x * x, 1 ulp apart)
P_DEVICES = 12  # where the list of the twist devices' input slots starts in the program
P_N_DEVICES = 13  # its length
P_LENGTH = 14  # the program's length
P_INPUTS = 15  # the inputs' length
P_HEADER = 16
OP_SIZE = 24  # one op's record
# record entries
OP_KIND = 0  # one of the kinds below
OP_ROW = 1  # its first row in W, Ws
OP_ROWS = 2  # its rows
OP_IN = 3  # inputs offset of its parameters
OP_N_WRAP = 4  # wrappers, outermost first: (kind, inputs offset) pairs from OP_WRAP
OP_WRAP = 5  # up to 4 pairs
OP_A0 = 13  # kind-specific addresses / values (below)
OP_A1 = 14
OP_A2 = 15
OP_A3 = 16
# kinds of leaf
KIND_JOINT_LIMIT = 1  # `JointLimitAvoidance`: A0..A2 = its q_min, q_max, scalars
KIND_AVOID = 2  # `CollisionAvoidance`: inputs [d0, w, rate]
KIND_COMMAND = 3  # `CommandedFrameMotion`: A0 table, A1 its length, A2 jac, A3 jac's length;
#   inputs [device offset, T, w, 3 scratch] (device slot: fresh flag, twist (6); the kernel
#   clears the flag of a non-finite twist, `P_DEVICES`)
KIND_TOUCH = 4  # `TouchYield`: A0 gains, A1 its low-pass state a; inputs [tau offset,
#   deadband, alpha, w, ran, 3 scratch] (tau slot: present flag, tau (n)); ran: 1.0 if it
#   wrote its rows (`write_weighted_rows` True)
WRAP_YIELD = 1  # `YieldToAvoidance`: inputs [d0, floor, factor (out), evaluated (out)]
WRAP_PAUSED = 2  # `PausedWhileDeviceActive`: inputs [device offset] (its slot's fresh flag)


@jit
def _zero(W: np.ndarray, Ws: np.ndarray, r0: int, k: int) -> None:
    """`subtasks._zero_rows` of rows r0 .. r0 + k."""
    for r in range(r0, r0 + k):
        for j in range(W.shape[1]):
            W[r, j] = 0.0
        Ws[r] = 0.0


@jit
def interaction_rows(q: np.ndarray, iw: np.ndarray) -> None:
    """The program's subtask rows into the plan's W, Ws, as their `write_rows` compute them in
    the same order (eq. 19-28): the obstacle query (`ObstacleDistanceQuery.__call__`'s kernel),
    then per op the wrappers' factors (`YieldToAvoidance`: clip((d - f d0) / ((1 - f) d0), 0, 1)
    of the nearest distance; `PausedWhileDeviceActive`: inactive while its device is fresh) and
    the leaf's rows (`joint_limit_rows`, the avoidance rows of eq. 27-28, `command_rows`,
    `touch_rows`), zero rows when inactive. The inputs are this step's, staged by Python."""
    n = iw[IW_N]
    rows = iw[IW_ROWS]
    W = calls.float_matrix(iw[IW_W], rows, n)
    Ws = calls.float_array(iw[IW_WS], rows)
    P = calls.float_array(iw[IW_PROGRAM], P_HEADER).view(np.int64)
    P = calls.float_array(iw[IW_PROGRAM], P[P_LENGTH]).view(np.int64)
    n_ops = P[P_N_OPS]
    inp = calls.float_array(iw[IW_INPUTS], P[P_INPUTS])
    # `fresh_value`'s last test, of the samples Python staged as fresh (not stale): every
    # entry finite, else stale (a twist: its slot's flag 0; the positions: no obstacles)
    for i in range(P[P_N_DEVICES]):
        at = P[P[P_DEVICES] + i]
        if inp[at] != 0.0:
            for j in range(6):
                if not math.isfinite(inp[at + 1 + j]):
                    inp[at] = 0.0
                    break
    ci = P[P_Q_COUNT]
    count = int(inp[ci])
    for i in range(3 * count):
        if not math.isfinite(inp[ci + 1 + i]):
            count = -1
            inp[ci] = -1.0
            break
    out_cols = dk.OUT_FIXED + n
    out = calls.float_matrix(P[P_Q_OUT], P[P_Q_OUT_ROWS], out_cols)
    if P[P_QUERY] != 0 and count > 0:  # `_compiled`: no kernel call for no positions
        positions = calls.float_matrix(iw[IW_INPUTS] + 8 * (ci + 1), count, 3)
        dk.obstacle_distances(
            calls.float_array(P[P_Q_HEADER], dk.HEADER_SIZE).view(np.int64),
            calls.float_array(P[P_Q_INDEX], P[P_Q_INDEX_LEN]).view(np.int64),
            positions,
            inp[P[P_Q_DISTMAX]],
            calls.float_array(P[P_Q_SCRATCH], P[P_Q_SCRATCH_LEN]),
            out[:count],
        )
    # `SubtaskContext.nearest_obstacle_m`: inf without obstacles
    nearest = math.inf
    for i in range(count):
        if i == 0 or out[i, 0] < nearest:
            nearest = out[i, 0]
    for o in range(n_ops):
        b = P_HEADER + OP_SIZE * o
        kind = P[b + OP_KIND]
        r0 = P[b + OP_ROW]
        k = P[b + OP_ROWS]
        f = P[b + OP_IN]
        if kind == KIND_JOINT_LIMIT:
            sk.joint_limit_rows(
                q, calls.float_array(P[b + OP_A0], n), calls.float_array(P[b + OP_A1], n),
                calls.float_array(P[b + OP_A2], 2), W[r0 : r0 + k], Ws[r0 : r0 + k],
            )  # fmt: skip
            continue
        if kind == KIND_AVOID:
            if count < 0:
                _zero(W, Ws, r0, k)
                continue
            d0 = inp[f]
            w = inp[f + 1]
            rate = inp[f + 2]
            r = r0
            for i in range(count):
                d = out[i, 0]
                if d >= d0:
                    continue
                dV_dd = d - d0
                # Python's dV_dd**2: float_pow calls pow(|x|, 2.0) for x < 0 (even power)
                V = 0.5 * c_call_double(P[P_POW], (abs(dV_dd), 2.0))  # type: ignore[call-arg]
                for j in range(n):
                    W[r, j] = (out[i, dk.OUT_FIXED + j] * dV_dd) * w
                Ws[r] = (-rate * V) * w
                r += 1
            _zero(W, Ws, r, r0 + k - r)
            continue
        # command, touch: the wrappers first, outermost first (their `write_weighted_rows`)
        weight = inp[f + 2] if kind == KIND_COMMAND else inp[f + 3]
        n_wrap = P[b + OP_N_WRAP]
        for a in range(n_wrap):
            if P[b + OP_WRAP + 2 * a] == WRAP_YIELD:
                inp[P[b + OP_WRAP + 2 * a + 1] + 3] = 0.0  # not evaluated (yet)
        active = True
        for a in range(n_wrap):
            wf = P[b + OP_WRAP + 2 * a + 1]
            if P[b + OP_WRAP + 2 * a] == WRAP_YIELD:
                d0 = inp[wf]
                floor = inp[wf + 1]
                x = (nearest - floor * d0) / ((1.0 - floor) * d0)
                m = 0.0  # min(1.0, max(0.0, x)) as Python's (NaN: 0.0)
                if x > m:
                    m = x
                factor = 1.0
                if m < factor:
                    factor = m
                inp[wf + 2] = factor
                inp[wf + 3] = 1.0
                if factor != 1.0:
                    weight = weight * factor
            elif inp[int(inp[wf])] != 0.0:  # paused: the inner ones are not asked
                active = False
                break
        if kind == KIND_TOUCH:
            inp[f + 4] = 0.0
        if not active:
            _zero(W, Ws, r0, k)
            continue
        if kind == KIND_COMMAND:
            dev = int(inp[f])
            scalars = calls.float_array(iw[IW_INPUTS] + 8 * (f + 3), 3)
            scalars[0] = inp[f + 1]
            scalars[1] = weight
            scalars[2] = inp[dev]
            sk.command_rows(
                calls.float_array(P[b + OP_A0], P[b + OP_A1]).view(np.int64),
                calls.float_array(P[b + OP_A2], P[b + OP_A3]),
                calls.float_array(iw[IW_INPUTS] + 8 * (dev + 1), 6),
                scalars, W[r0 : r0 + k], Ws[r0 : r0 + k],
            )  # fmt: skip
            continue
        # touch
        tau = int(inp[f])
        if inp[tau] == 0.0:  # no estimate: inactive
            _zero(W, Ws, r0, k)
            continue
        scalars = calls.float_array(iw[IW_INPUTS] + 8 * (f + 5), 3)
        scalars[0] = inp[f + 1]
        scalars[1] = inp[f + 2]
        scalars[2] = weight
        sk.touch_rows(
            calls.float_array(iw[IW_INPUTS] + 8 * (tau + 1), n),
            calls.float_array(P[b + OP_A0], n), calls.float_array(P[b + OP_A1], n),
            scalars, W[r0 : r0 + k], Ws[r0 : r0 + k],
        )  # fmt: skip
        inp[f + 4] = 1.0


NOT_CONDITIONED = -2.0  # `native_step`: J_main failed the conditioning test
NOT_OPTIMAL = -3.0  # daqp's exit flag was not 1


@jit
def native_step(
    q: np.ndarray,
    R_desired: np.ndarray,
    rotvec_out: np.ndarray,
    dq_out: np.ndarray,
    iw: np.ndarray,
    fw: np.ndarray,
    x_d_x: float,
    x_d_y: float,
    v_x: float,
    v_y: float,
    gain: float,
    T: float,
) -> float:
    """The whole HARD step in one call (`IW_FUSED`, `IW_QP_FN` set): `native_rows`, then
    daqp_quadprog on the HARD problem exactly as `daqp.solve(H, g, J_main, bu, bl, sense)` calls
    it (fresh copies of its problem and settings structs, a zeroed result), then `native_finish`
    into dq_out. Returns the residual (>= 0), -1.0 (bound violation), NaN (non-finite),
    `NOT_CONDITIONED` or `NOT_OPTIMAL`; daqp's iterations in iw[IW_QP_ITER]."""
    if not native_rows(q, R_desired, rotvec_out, iw, fw, x_d_x, x_d_y, v_x, v_y, gain, T):
        return NOT_CONDITIONED
    work = calls.float_array(iw[IW_QP_WORK], 27).view(np.int64)
    problem = calls.float_array(iw[IW_QP_PROBLEM], 10).view(np.int64)
    settings = calls.float_array(iw[IW_QP_SETTINGS], 17).view(np.int64)
    for i in range(10):
        work[i] = problem[i]
    for i in range(17):
        work[10 + i] = settings[i]
    result = calls.float_array(iw[IW_QP_RESULT], 8).view(np.int64)
    for i in range(2, 8):  # fval, soft_slack, exitflag, iter, nodes, times: 0
        result[i] = 0
    w = iw[IW_QP_WORK]
    c_call(iw[IW_QP_FN], (iw[IW_QP_RESULT], w, w + 80))  # type: ignore[call-arg]
    flags = result.view(np.int32)
    iw[IW_QP_ITER] = flags[9]  # DAQPResult.iter
    if flags[8] != 1:  # DAQPResult.exitflag
        return NOT_OPTIMAL
    return native_finish(calls.float_array(iw[IW_QP_X], iw[IW_N]), dq_out, iw, fw)


@jit
def hard_direct(
    J: np.ndarray,
    dx: np.ndarray,
    H: np.ndarray,
    g: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    dq_out: np.ndarray,
    iw: np.ndarray,
    fw: np.ndarray,
) -> float:
    """`IkSolver._solve_prepared_compiled` in one call, daqp called directly: the conditioning
    test (`well_conditioned`, with fw[FW_SV_ON]), daqp's bound arrays [hi; dx], [lo; dx]
    (`DaqpWorkspace.solve_hard`), daqp_quadprog on (H, g, J) as `daqp.solve` calls it (the
    problem struct of iw[IW_QP_PROBLEM] with these arrays' addresses), `clip_and_residual` into
    dq_out. Returns what `native_step` returns. J, H, g: C-contiguous (daqp reads them so)."""
    m, n = J.shape
    if fw[FW_SV_ON] != 0.0 and not well_conditioned(
        J, fw[FW_SV_SQ], calls.float_matrix(iw[IW_GRAM], m, m)
    ):
        return NOT_CONDITIONED
    bu = calls.float_array(iw[IW_BU], n + m)
    bl = calls.float_array(iw[IW_BL], n + m)
    for i in range(n):
        bu[i] = hi[i]
        bl[i] = lo[i]
    for i in range(m):
        bu[n + i] = dx[i]
        bl[n + i] = dx[i]
    work = calls.float_array(iw[IW_QP_WORK], 27).view(np.int64)
    problem = calls.float_array(iw[IW_QP_PROBLEM], 10).view(np.int64)
    settings = calls.float_array(iw[IW_QP_SETTINGS], 17).view(np.int64)
    for i in range(10):
        work[i] = problem[i]
    work[2] = H.ctypes.data  # DAQPProblem.H, .f, .A
    work[3] = g.ctypes.data
    work[4] = J.ctypes.data
    for i in range(17):
        work[10 + i] = settings[i]
    result = calls.float_array(iw[IW_QP_RESULT], 8).view(np.int64)
    for i in range(2, 8):
        result[i] = 0
    w = iw[IW_QP_WORK]
    c_call(iw[IW_QP_FN], (iw[IW_QP_RESULT], w, w + 80))  # type: ignore[call-arg]
    flags = result.view(np.int32)
    iw[IW_QP_ITER] = flags[9]
    if flags[8] != 1:
        return NOT_OPTIMAL
    return clip_and_residual(
        calls.float_array(iw[IW_QP_X], n), lo, hi, J, dx, dq_out, fw[FW_BOUND_TOL_SQ]
    )
