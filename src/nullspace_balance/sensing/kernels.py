"""numba kernel of the momentum observer's update (`MomentumObserver`, `[performance] kernels`).

The operations of the numpy path, element by element and in the same order (the two matrix-vector
products as plain sums over j, which may round differently from BLAS: the paths agree to
round-off). Imported only when the kernels are selected (it imports numba).
"""

from __future__ import annotations

import numpy as np

from nullspace_balance.kernels import jit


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
