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
