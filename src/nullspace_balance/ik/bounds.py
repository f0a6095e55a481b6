"""Joint-step bounds for the IK problem (paper eq. 18).

    dq_min = max(-v, p_lo),  dq_max = min(v, p_hi),   v = velocity_scale * qd_max * T

with the position parts p_lo = (q_min + margin) - q and p_hi = (q_max - margin) - q taken from the
soft limits. A joint beyond its soft limit (inside the margin or even past the hard limit) gets a
rate-limited recovery: on that side the interval becomes [min(d, recovery_fraction * v), v]
(mirrored for the upper side), d being the distance to the soft limit. The joint must move back by
min(d, recovery_fraction * v) (the forced part never overshoots the soft limit), may move back
faster up to v, and can never move further out. Always -v <= dq_min <= dq_max <= v, and q + dq
never leaves [q_min, q_max] unless q already lies outside it (then q + dq moves back toward it).
"""

from __future__ import annotations

import math

import numpy as np

from nullspace_balance.ik.linear import IkInputError

__all__ = ["joint_step_bounds"]


def _vector(value: object, name: str, n: int | None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise IkInputError(f"joint_step_bounds: {name} is not a float array ({exc})") from exc
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        expected = "(n,)" if n is None else f"({n},)"
        raise IkInputError(f"joint_step_bounds: {name} must have shape {expected}, got {arr.shape}")
    return arr


def joint_step_bounds(
    q_rad: np.ndarray,
    q_min_rad: np.ndarray,
    q_max_rad: np.ndarray,
    qd_max_rad_s: np.ndarray,
    sample_time_s: float,
    position_margin_rad: float = 0.05,
    velocity_scale: float = 1.0,
    *,
    recovery_fraction: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (dq_min_rad, dq_max_rad) of one joint step [rad] (eq. 18), each of shape (n,).

    q_rad: measured joints (n,); q_min_rad/q_max_rad: hard limits (n,); qd_max_rad_s: velocity
    limits (n,) > 0; sample_time_s: T (> 0); position_margin_rad: soft-limit margin (>= 0, leaving a
    non-empty soft range); velocity_scale in [0, 1] scales qd_max (e.g. to slow down);
    recovery_fraction in [0, 1]: fraction of the velocity bound used to bring a joint back from
    beyond its soft limit (0: only forbid moving further out).

    Raises `IkInputError` on bad shapes or configuration values. A non-finite q_rad entry gives
    NaN bounds for that joint, which `IkSolver.solve` turns into HOLD naming the bounds.
    """
    q = _vector(q_rad, "q_rad", None)
    n = q.shape[0]
    q_min = _vector(q_min_rad, "q_min_rad", n)
    q_max = _vector(q_max_rad, "q_max_rad", n)
    qd_max = _vector(qd_max_rad_s, "qd_max_rad_s", n)
    T = float(sample_time_s)
    margin = float(position_margin_rad)
    scale = float(velocity_scale)
    recovery = float(recovery_fraction)
    if not (np.isfinite(q_min).all() and np.isfinite(q_max).all()):
        raise IkInputError("joint_step_bounds: q_min_rad and q_max_rad must be finite")
    if not (np.isfinite(qd_max).all() and (qd_max > 0.0).all()):
        raise IkInputError("joint_step_bounds: qd_max_rad_s must be finite and > 0")
    if not (math.isfinite(T) and T > 0.0):
        raise IkInputError(f"joint_step_bounds: sample_time_s must be finite and > 0, got {T}")
    if not (math.isfinite(margin) and margin >= 0.0):
        raise IkInputError(f"joint_step_bounds: position_margin_rad must be >= 0, got {margin}")
    if not 0.0 <= scale <= 1.0:
        raise IkInputError(f"joint_step_bounds: velocity_scale must be in [0, 1], got {scale}")
    if not 0.0 <= recovery <= 1.0:
        raise IkInputError(
            f"joint_step_bounds: recovery_fraction must be in [0, 1], got {recovery}"
        )
    soft_lo = q_min + margin
    soft_hi = q_max - margin
    if not (soft_lo < soft_hi).all():
        joints = np.flatnonzero(~(soft_lo < soft_hi)).tolist()
        raise IkInputError(
            "joint_step_bounds: q_min_rad + position_margin_rad must be < q_max_rad - "
            f"position_margin_rad (joints {joints})"
        )

    v = scale * qd_max * T  # velocity part of eq. 18 [rad per step]
    p_lo = soft_lo - q  # > 0: joint below its lower soft limit
    p_hi = soft_hi - q  # < 0: joint above its upper soft limit
    step_back = recovery * v

    # inside the soft range: [max(-v, p_lo), min(v, p_hi)] contains 0
    dq_min = np.maximum(-v, p_lo)
    dq_max = np.minimum(v, p_hi)
    # below the lower soft limit: must move up by min(d, step_back), may move up to v
    below = p_lo > 0.0
    dq_min = np.where(below, np.minimum(p_lo, step_back), dq_min)
    dq_max = np.where(below, np.minimum(v, p_hi), dq_max)
    # above the upper soft limit: mirrored
    above = p_hi < 0.0
    dq_max = np.where(above, np.maximum(p_hi, -step_back), dq_max)
    dq_min = np.where(above, np.maximum(-v, p_lo), dq_min)
    return dq_min, dq_max
