"""numba kernels of the IK solver's hot path (`IkSolver.solve_prepared`, `[performance] kernels`).

`well_conditioned`: the Cholesky test of J J^T - t^2 I that `_well_conditioned_function` runs with
LAPACK (the same decision except for sigma_min within round-off of the threshold);
`clip_and_residual`: the HARD step's clip to the bounds, its bound check and max |J dq - dx|
(NaN propagates as through np.maximum / np.minimum); `step_bounds`: eq. 18's joint-step bounds of
`JointStepBounds.write` (bit for bit). Imported only when the kernels are selected.
"""

from __future__ import annotations

import math

import numpy as np

from nullspace_balance.kernels import jit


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
