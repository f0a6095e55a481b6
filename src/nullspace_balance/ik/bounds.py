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

from nullspace_balance.errors import IkInputError

__all__ = ["JointStepBounds", "joint_step_bounds"]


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
    limits = JointStepBounds(
        q_min_rad,
        q_max_rad,
        qd_max_rad_s,
        sample_time_s,
        position_margin_rad,
        velocity_scale,
        recovery_fraction=recovery_fraction,
        n_joints=q.shape[0],
    )
    return limits.of_checked(q)


class JointStepBounds:
    """Eq. 18 for fixed limits and settings: validated and precomputed once, evaluated per step.

    The arguments are those of `joint_step_bounds` (same checks, same `IkInputError` messages);
    the limits are copied. ``bounds(q_rad)`` equals ``joint_step_bounds(q_rad, ...)``.
    """

    def __init__(
        self,
        q_min_rad: np.ndarray,
        q_max_rad: np.ndarray,
        qd_max_rad_s: np.ndarray,
        sample_time_s: float,
        position_margin_rad: float = 0.05,
        velocity_scale: float = 1.0,
        *,
        recovery_fraction: float = 0.5,
        n_joints: int | None = None,
    ) -> None:
        q_min = _vector(q_min_rad, "q_min_rad", n_joints)
        n = q_min.shape[0]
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
        self.n_joints = n
        self._args = (q_min.copy(), q_max.copy(), qd_max.copy(), T, margin, scale)
        self._recovery = recovery
        self._soft_lo = soft_lo
        self._soft_hi = soft_hi
        v = scale * qd_max * T  # velocity part of eq. 18 [rad per step]
        self._v = v
        self._minus_v = -v
        step_back = recovery * v
        self._step_back = step_back
        self._minus_step_back = -step_back

    def __call__(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dq_min_rad, dq_max_rad) at `q_rad` (n,); raises `IkInputError` on a bad q_rad."""
        q = q_rad
        if type(q) is not np.ndarray or q.dtype != np.float64 or q.shape != (self.n_joints,):
            # anything but a float64 (n,) array: the function's checks and messages
            return joint_step_bounds(q_rad, *self._args, recovery_fraction=self._recovery)
        return self.of_checked(q)

    def of_checked(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The bounds at a float64 (n,) array `q` (shape not checked again).

        Inside the soft range [max(-v, p_lo), min(v, p_hi)] contains 0. Below the lower soft limit
        (p_lo > 0) the joint must move up by min(d, step_back) and may move up to v (that upper
        end is min(v, p_hi) already); above the upper one, mirrored. Both cases in one min / max:
        min(max(-v, p_lo), step_back) is max(-v, p_lo) when p_lo <= 0 (it is <= 0 <= step_back)
        and min(p_lo, step_back) when p_lo > 0; no joint is below and above at once (the soft
        range is not empty). NaN propagates through np.maximum / np.minimum: a NaN joint keeps
        NaN bounds.
        """
        dq_min = np.empty(self.n_joints)
        dq_max = np.empty(self.n_joints)
        self.write(q, dq_min, dq_max)
        return dq_min, dq_max

    def write(self, q: np.ndarray, dq_min_out: np.ndarray, dq_max_out: np.ndarray) -> None:
        """`of_checked` into preallocated (n,) arrays (the hot path)."""
        np.subtract(self._soft_lo, q, out=dq_min_out)  # p_lo > 0: below the lower soft limit
        np.subtract(self._soft_hi, q, out=dq_max_out)  # p_hi < 0: above the upper soft limit
        np.maximum(self._minus_v, dq_min_out, out=dq_min_out)
        np.minimum(dq_min_out, self._step_back, out=dq_min_out)
        np.minimum(self._v, dq_max_out, out=dq_max_out)
        np.maximum(dq_max_out, self._minus_step_back, out=dq_max_out)
