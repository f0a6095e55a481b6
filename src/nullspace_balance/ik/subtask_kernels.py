# mypy: disable-error-code="call-arg"
"""numba kernels of the subtasks' preallocated rows (`write_rows`, `[performance] kernels`).

`touch_rows`: `TouchYield`'s dead-band, low-pass step and weighted rows (eq. 25);
`joint_limit_rows`: `JointLimitAvoidance`'s gradient step and weighted rows (eq. 19);
`command_rows`: `CommandedFrameMotion`'s rows (eq. 23-24), mj_jacBody called in libmujoco directly
(`nullspace_balance.native`). They do the numpy path's operations element by element in the same
order (bit for bit, signed zeros aside).
Imported only when the kernels are selected.
"""

from __future__ import annotations

import numpy as np

from nullspace_balance.kernels import jit
from nullspace_balance.native.calls import c_call


@jit
def touch_rows(
    tau_ext: np.ndarray,
    gains: np.ndarray,
    a: np.ndarray,
    scalars: np.ndarray,
    wA_out: np.ndarray,
    wa_out: np.ndarray,
) -> None:
    """a += alpha (-gains deadband(tau_ext) - a) in place; w I into wA_out, w a into wa_out.
    scalars = [deadband width, alpha, w]."""
    width = scalars[0]
    alpha = scalars[1]
    w = scalars[2]
    n = a.shape[0]
    for i in range(n):
        v = tau_ext[i]
        x = abs(v) - width
        band = x if (x >= 0.0 or x != x) else 0.0  # np.maximum(x, 0.0): NaN propagates
        if v > 0.0:
            s = 1.0
        elif v < 0.0:
            s = -1.0
        elif v == 0.0:
            s = 0.0
        else:
            s = v  # NaN
        target = -gains[i] * (s * band)
        a[i] = a[i] + (target - a[i]) * alpha
        wa_out[i] = a[i] * w
        for j in range(wA_out.shape[1]):
            wA_out[i, j] = w if i == j else 0.0 * w  # I * w


@jit
def joint_limit_rows(
    q: np.ndarray,
    q_min: np.ndarray,
    q_max: np.ndarray,
    scalars: np.ndarray,
    wA_out: np.ndarray,
    wa_out: np.ndarray,
) -> None:
    """w I into wA_out, w (-step dh/dq) into wa_out, dh/dq = 2 (q - mid) / span^2.
    scalars = [step, w]."""
    step = scalars[0]
    w = scalars[1]
    n = q.shape[0]
    for i in range(n):
        span = q_max[i] - q_min[i]
        mid = 0.5 * (q_max[i] + q_min[i])
        gradient = 2.0 * (q[i] - mid) / (span * span)
        wa_out[i] = (-step * gradient) * w
        for j in range(wA_out.shape[1]):
            wA_out[i, j] = w if i == j else 0.0 * w  # I * w


@jit
def command_rows(
    table: np.ndarray,
    jac: np.ndarray,
    twist: np.ndarray,
    scalars: np.ndarray,
    wA_out: np.ndarray,
    wa_out: np.ndarray,
) -> None:
    """`CommandedFrameMotion`'s w J_m, w dx_m: mj_jacBody into jac (6 nv) (libmujoco, called
    directly), its `mask` rows at the arm's dofs times w; (twist[mask] T) w, or 0 without a fresh
    twist. table = [mjModel*, mjData*, mj_jacBody, body, nv, k, n, mask rows (k), arm dofs (n)];
    scalars = [T, w, 1.0 with a twist else 0.0]."""
    m = table[0]
    d = table[1]
    nv = table[4]
    k = table[5]
    n = table[6]
    c_call(table[2], (m, d, jac.ctypes.data, jac.ctypes.data + 8 * 3 * nv, np.int32(table[3])))
    T = scalars[0]
    w = scalars[1]
    fresh = scalars[2] != 0.0
    for i in range(k):
        r = table[7 + i]
        for j in range(n):
            wA_out[i, j] = jac[r * nv + table[7 + k + j]] * w
        wa_out[i] = (twist[r] * T) * w if fresh else 0.0
