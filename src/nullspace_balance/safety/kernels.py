"""numba kernel of the supervisor's per-step check (`Supervisor.check`, `[performance] kernels`).

`check_command`: the reflex test max |tau_ext| > limit and, for a finite proposed command, its clip
to the joint limits with the clipped flag: the numpy path's decisions on the same values (abs,
max, min and comparisons are exact: the two paths agree bit for bit). Imported only when the
kernels are selected (it imports numba).
"""

from __future__ import annotations

import math

import numpy as np

from nullspace_balance.kernels import jit

REFLEX = 2  # max |tau_ext| > reflex limit (nothing else decided)
NON_FINITE = -1  # the proposed command has a NaN or inf entry (q_out not written)
CLIPPED = 1  # q_out = the command clipped to the limits, and an entry changed
PASSED = 0  # q_out = the command, unchanged by the clip
FALLEN = -3  # the tilt estimate is past the fall threshold (`check_step`)
STALE = -4  # too many steps without a usable tilt reading (`check_step`)


@jit
def check_command(
    q: np.ndarray,
    q_min: np.ndarray,
    q_max: np.ndarray,
    tau_ext: np.ndarray,
    reflex_nm: float,
    q_out: np.ndarray,
) -> int:
    """REFLEX if reflex_nm > 0 and max |tau_ext| > reflex_nm (a NaN entry makes the max NaN: no
    reflex, as `float(np.abs(tau).max()) > limit`); else NON_FINITE, CLIPPED or PASSED with
    q_out = min(max(q, q_min), q_max)."""
    if reflex_nm > 0.0 and tau_ext.shape[0] > 0:
        m = abs(tau_ext[0])
        for i in range(1, tau_ext.shape[0]):
            a = abs(tau_ext[i])
            if a != a or m != m:
                m = math.nan
            elif a > m:
                m = a
        if m > reflex_nm:
            return REFLEX
    n = q.shape[0]
    for i in range(n):
        if not math.isfinite(q[i]):
            return NON_FINITE
    clipped = PASSED
    for i in range(n):
        v = q[i]
        c = max(v, q_min[i])  # np.maximum then np.minimum on finite q (NaN limits propagate)
        if q_min[i] != q_min[i]:
            c = q_min[i]
        c2 = min(c, q_max[i])
        if q_max[i] != q_max[i]:
            c2 = q_max[i]
        q_out[i] = c2
        if c2 != v:
            clipped = CLIPPED
    return clipped


@jit
def check_step(
    q_cmd: np.ndarray,
    dq: np.ndarray,
    q_min: np.ndarray,
    q_max: np.ndarray,
    tau_ext: np.ndarray,
    reflex_nm: float,
    state_alpha: np.ndarray,
    state_beta: np.ndarray,
    fall_rad: float,
    predict_only: int,
    max_predict_only: int,
    q_proposed: np.ndarray,
    q_out: np.ndarray,
) -> int:
    """`check_command` of q_cmd + dq (into `q_proposed`) after the two tests a running step
    makes first: FALLEN (-3) when the worst tilt estimate |state[0]| exceeds fall_rad (a NaN
    estimate compares False, as `_abs_max(...) > limit`), STALE (-4) when predict_only >
    max_predict_only; else `check_command`'s code."""
    a = abs(state_alpha[0])
    b = abs(state_beta[0])
    if not (a != a or b != b) and max(a, b) > fall_rad:
        return FALLEN
    if predict_only > max_predict_only:
        return STALE
    for i in range(q_cmd.shape[0]):
        q_proposed[i] = q_cmd[i] + dq[i]
    return check_command(q_proposed, q_min, q_max, tau_ext, reflex_nm, q_out)
