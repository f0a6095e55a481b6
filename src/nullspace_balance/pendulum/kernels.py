"""numba kernel of the balance step (`BalanceController.step`, `[performance] kernels`).

`balance_step`: both planes' fixed-gain Kalman updates (the one product `PlaneObserver._G`
[x; u; y]), the LQR inputs u = k^T x_hat (eq. 4), the clip and the trajectory integration, for a
finite step, in the order of the numpy path (the products as plain sums, which may round
differently from BLAS: the paths agree to round-off). Any non-finite input or estimate returns
-1 without writing the caller's state: the numpy path then decides. Imported only when the
kernels are selected (it imports numba).
"""

from __future__ import annotations

import math

import numpy as np

from nullspace_balance.kernels import jit

# layout of `out` (float64, OUT_SIZE): the observers' new states, then the command's arrays
X_ALPHA, X_BETA = 0, 4  # observer states [angle, rate, r - r0, r_dot] (owned by the observers)
X_D, XD_DOT, U = 8, 10, 12  # the controller's trajectory state and applied input [x, y]
CMD_X_D, CMD_XD_DOT, CMD_U, CMD_U_RAW = 14, 16, 18, 20  # the command's copies [x, y]
CMD_ALPHA, CMD_BETA = 22, 26  # the command's copies of the observer states
OUT_SIZE = 30


@jit
def balance_step(
    G_alpha: np.ndarray,
    G_beta: np.ndarray,
    k_alpha: np.ndarray,
    k_beta: np.ndarray,
    x_alpha: np.ndarray,
    x_beta: np.ndarray,
    tilt_a: float,
    tilt_b: float,
    ee_x: float,
    ee_y: float,
    r0_x: float,
    r0_y: float,
    u_prev_x: float,
    u_prev_y: float,
    x_d_x: float,
    x_d_y: float,
    v_x: float,
    v_y: float,
    lim: float,
    T: float,
    out: np.ndarray,
) -> int:
    """One finite balance step into `out` (layout above); returns which axes were clipped
    (1: x, 2: y, 3: both, 0: none), or -1 (nothing decided) if any input or new estimate is not
    finite. Plane alpha: tilt_a, y - r0_y, u_y; plane beta: tilt_b,
    x - r0_x, u_x."""
    isfinite = math.isfinite
    if not (
        isfinite(tilt_a) and isfinite(tilt_b) and isfinite(ee_x) and isfinite(ee_y)
        and isfinite(u_prev_x) and isfinite(u_prev_y)
    ):  # fmt: skip
        return -1
    for plane in range(2):  # out[at:at+4] = G [x; u; y0; y1] (`PlaneObserver.update_pair`)
        if plane == 0:
            G, x, u, y0, y1, at = G_alpha, x_alpha, u_prev_y, tilt_a, ee_y - r0_y, X_ALPHA
        else:
            G, x, u, y0, y1, at = G_beta, x_beta, u_prev_x, tilt_b, ee_x - r0_x, X_BETA
        n = x.shape[0]
        ss = 0.0
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += G[i, j] * x[j]
            s += G[i, n] * u
            s += G[i, n + 1] * y0
            s += G[i, n + 2] * y1
            out[at + i] = s
            ss += s * s
        if not isfinite(ss):  # the new estimate is not finite
            return -1
    u_raw_x = 0.0
    u_raw_y = 0.0
    for j in range(k_beta.shape[0]):
        u_raw_x += k_beta[j] * out[X_BETA + j]
    for j in range(k_alpha.shape[0]):
        u_raw_y += k_alpha[j] * out[X_ALPHA + j]
    if not isfinite(u_raw_x):
        u_raw_x = 0.0
    if not isfinite(u_raw_y):
        u_raw_y = 0.0
    u_x = min(max(u_raw_x, -lim), lim)
    u_y = min(max(u_raw_y, -lim), lim)
    clipped = (1 if abs(u_raw_x) > lim else 0) + (2 if abs(u_raw_y) > lim else 0)
    out[X_D] = x_d_x + v_x * T + 0.5 * u_x * T * T
    out[X_D + 1] = x_d_y + v_y * T + 0.5 * u_y * T * T
    out[XD_DOT] = v_x + u_x * T
    out[XD_DOT + 1] = v_y + u_y * T
    out[U] = u_x
    out[U + 1] = u_y
    out[CMD_U_RAW] = u_raw_x
    out[CMD_U_RAW + 1] = u_raw_y
    for i in range(6):
        out[CMD_X_D + i] = out[X_D + i]
    for i in range(8):
        out[CMD_ALPHA + i] = out[X_ALPHA + i]
    return clipped


@jit
def balance_step_reading(
    G_alpha: np.ndarray,
    G_beta: np.ndarray,
    k_alpha: np.ndarray,
    k_beta: np.ndarray,
    x_alpha: np.ndarray,
    x_beta: np.ndarray,
    r0: np.ndarray,
    u_prev: np.ndarray,
    x_d: np.ndarray,
    xd_dot: np.ndarray,
    reading: np.ndarray,
    last: np.ndarray,
    fresh: bool,
    R_rows: np.ndarray,
    p_flange: np.ndarray,
    lim: float,
    T: float,
    out: np.ndarray,
    clipped_xy: np.ndarray,
) -> int:
    """`balance_step` from the inclination as the sensor reports it: a fresh reading (flagged
    fresh, not bit-identical to `last`) and finite is rotated into world axes with the flange's
    rotation `R_rows` (9 entries, row by row: `tilt.tilt_in_world_floats`' operations), then one
    finite step with the flange position p_flange[:2]. On success `last` = the reading,
    clipped_xy = the clipped axes and the state (x_alpha, x_beta, x_d, xd_dot, u_prev) the new one,
    in place; -1 when anything is unusable or not finite (nothing written but `out`: the caller's
    general path decides)."""
    a = reading[0]
    b = reading[1]
    if not fresh or (a == last[0] and b == last[1]) or not (math.isfinite(a) and math.isfinite(b)):
        return -1
    cb = math.cos(b)
    u0, u1, u2 = math.sin(b), -math.sin(a) * cb, math.cos(a) * cb
    x = R_rows[0] * u0 + R_rows[1] * u1 + R_rows[2] * u2
    y = R_rows[3] * u0 + R_rows[4] * u1 + R_rows[5] * u2
    z = R_rows[6] * u0 + R_rows[7] * u1 + R_rows[8] * u2
    norm = math.sqrt(x * x + y * y + z * z)
    tilt_a = math.atan2(-y, z)
    tilt_b = math.asin(max(-1.0, min(1.0, x / norm)))
    clipped = balance_step(
        G_alpha, G_beta, k_alpha, k_beta, x_alpha, x_beta, tilt_a, tilt_b, p_flange[0],
        p_flange[1], r0[0], r0[1], u_prev[0], u_prev[1], x_d[0], x_d[1], xd_dot[0], xd_dot[1],
        lim, T, out,
    )  # fmt: skip
    if clipped < 0:
        return -1
    last[0] = a
    last[1] = b
    clipped_xy[0] = clipped & 1 != 0
    clipped_xy[1] = clipped & 2 != 0
    if clipped_xy.shape[0] == 4:  # [clipped x, y; measurement used alpha, beta]
        clipped_xy[2] = True
        clipped_xy[3] = True
    for i in range(4):  # the new state, in place (the command keeps its own copies in `out`)
        x_alpha[i] = out[X_ALPHA + i]
        x_beta[i] = out[X_BETA + i]
    for i in range(2):
        x_d[i] = out[X_D + i]
        xd_dot[i] = out[XD_DOT + i]
        u_prev[i] = out[U + i]
    return clipped
