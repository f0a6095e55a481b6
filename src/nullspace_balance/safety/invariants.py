"""The invariants a fault campaign checks at every control step of a run's log (DESIGN.md sec. 10).

Whatever goes wrong, the command the controller sends is finite and inside the joint ranges, it
never asks for more than the joint speed limits, the arm's true joint positions and velocities stay
inside the limits, no arm geom touches a tracked obstacle (signed distance > 0 in the plant's
truth), and the log lost no sample (one per control period, none missing at the end).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nullspace_balance.robot import RobotDescription


@dataclass(frozen=True)
class InvariantReport:
    """Counts of control steps that broke each invariant (0 everywhere: the run is safe)."""

    samples: int
    non_finite_commands: int  # a NaN or inf in the command sent
    position_limit: int  # a commanded or true joint position outside [q_min, q_max]
    velocity_limit: int  # |true qd| > qd_max, or a command step faster than qd_max
    collisions: int  # an arm geom at signed distance <= 0 from a tracked obstacle
    lost_samples: int  # control periods without a log sample (gaps, a log ended early)
    first_violation_t_s: float | None = None

    @property
    def total(self) -> int:
        """Every violation counted once per invariant and step."""
        return (
            self.non_finite_commands
            + self.position_limit
            + self.velocity_limit
            + self.collisions
            + self.lost_samples
        )

    def as_dict(self) -> dict[str, int | float | None]:
        """Plain numbers for metrics.json."""
        return {
            "non_finite_commands": self.non_finite_commands,
            "position_limit": self.position_limit,
            "velocity_limit": self.velocity_limit,
            "collisions": self.collisions,
            "lost_samples": self.lost_samples,
            "first_violation_t_s": self.first_violation_t_s,
        }


def check_invariants(
    t_s: np.ndarray,
    q_cmd_rad: np.ndarray,
    q_rad: np.ndarray,
    qd_rad_s: np.ndarray,
    description: RobotDescription,
    *,
    obstacle_distance_m: np.ndarray | None = None,
    expected_samples: int | None = None,
    position_tolerance_rad: float = 0.0,
) -> InvariantReport:
    """Check every sample: `t_s` (k,), the commands `q_cmd_rad` (k, n), the plant's true `q_rad`
    and `qd_rad_s` (k, n), optionally the true obstacle distance (k,) and the number of samples the
    run should have logged. Sample i is due at t = (i + 1) * Ta (the state after period i)."""
    d = description
    ta = d.sample_time_s
    t = np.asarray(t_s, dtype=float)
    q_cmd = np.atleast_2d(np.asarray(q_cmd_rad, dtype=float))
    q = np.atleast_2d(np.asarray(q_rad, dtype=float))
    qd = np.atleast_2d(np.asarray(qd_rad_s, dtype=float))
    k = len(t)
    bad: dict[str, np.ndarray] = {}
    bad["non_finite"] = ~np.all(np.isfinite(q_cmd), axis=1)
    with np.errstate(invalid="ignore"):
        tol = position_tolerance_rad
        cmd_out = np.any((q_cmd < d.q_min_rad) | (q_cmd > d.q_max_rad), axis=1)
        true_out = np.any((q < d.q_min_rad - tol) | (q > d.q_max_rad + tol), axis=1)
        true_out |= ~np.all(np.isfinite(q), axis=1)
        bad["position"] = cmd_out | true_out
        too_fast = np.any(np.abs(qd) > d.qd_max_rad_s, axis=1) | ~np.all(np.isfinite(qd), axis=1)
        step = np.zeros(k, dtype=bool)
        if k > 1:  # a command step over the periods it spans (more than one across a lost sample)
            spans = np.maximum(np.round(np.diff(t) / ta), 1.0)[:, None]
            limit = d.qd_max_rad_s * ta * spans * (1 + 1e-9)
            step[1:] = np.any(np.abs(np.diff(q_cmd, axis=0)) > limit, axis=1)
        bad["velocity"] = too_fast | step
        if obstacle_distance_m is None:
            bad["collision"] = np.zeros(k, dtype=bool)
        else:
            dist = np.asarray(obstacle_distance_m, dtype=float)
            bad["collision"] = ~(dist > 0.0)  # NaN counts as a collision: unknown is not safe
    # lost samples: the periods between consecutive samples beyond one, non-finite stamps, the
    # first sample later than Ta, and samples missing at the end
    lost = np.zeros(k, dtype=bool)
    lost_count = 0
    if k:
        periods = np.round(np.diff(np.concatenate([[0.0], t])) / ta)
        finite = np.isfinite(periods)
        lost = ~finite | (periods != 1.0)
        lost_count = int(np.sum(np.where(finite & (periods > 1.0), periods - 1.0, 0.0)))
        lost_count += int(np.sum(~finite | (finite & (periods < 1.0))))
    if expected_samples is not None:  # the periods after the last sample (or all of them)
        last = round(float(t[-1]) / ta) if k and math.isfinite(float(t[-1])) else k
        lost_count += max(0, expected_samples - last)
    any_bad = lost.copy()
    for mask in bad.values():
        any_bad |= mask
    first = float(t[int(np.argmax(any_bad))]) if np.any(any_bad) else None
    if first is None and lost_count:
        first = float(t[-1]) if k else 0.0
    return InvariantReport(
        samples=k,
        non_finite_commands=int(np.sum(bad["non_finite"])),
        position_limit=int(np.sum(bad["position"])),
        velocity_limit=int(np.sum(bad["velocity"])),
        collisions=int(np.sum(bad["collision"])),
        lost_samples=lost_count,
        first_violation_t_s=first,
    )
