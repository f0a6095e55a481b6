"""Nullspace subtasks (eq. 19-20): each gives one weighted linear condition A_i dq = a_i per step.

A subtask is any object with a `name` and `rows(context) -> LinearCondition | None`; `None` means
"inactive this step" (e.g. a stale device or an obstacle beyond the influence distance). The stack is
a plain list, so new interaction types are new classes, nothing else changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.linear import LinearCondition
from nullspace_balance.sim.interface import SensorFrame


@dataclass(frozen=True)
class SubtaskContext:
    """What a subtask may look at: the IK's configuration, its kinematics, the latest sensors."""

    t_s: float
    q_rad: np.ndarray  # the IK's (commanded) configuration the step starts from
    kin: ArmKinematics  # kinematics updated at q_rad
    frame: SensorFrame
    sample_time_s: float


class Subtask(Protocol):
    """One behaviour for the redundant degrees of freedom."""

    @property
    def name(self) -> str:
        """Identifier in logs and the stack."""
        ...

    def rows(self, ctx: SubtaskContext) -> LinearCondition | None:
        """The weighted condition of this step, or None when inactive."""
        ...


@dataclass(frozen=True)
class MinimumNorm:
    """A = I, a = 0 (eq. 19 with h = |dq|^2 / 2 around the current step): the pseudo-inverse
    solution of eq. 11 when alone, a small regularisation otherwise."""

    weight: float = 1.0
    name: str = "minimum_norm"

    def rows(self, ctx: SubtaskContext) -> LinearCondition:
        n = ctx.q_rad.shape[0]
        return LinearCondition(np.eye(n), np.zeros(n), self.weight, self.name)


@dataclass(frozen=True)
class HeightHold:
    """Keep the flange height near z0: eq. 21 frees z, so nullspace motion would let it drift.

    A = J_z (1 x n), a = gain (z0 - z)."""

    z0_m: float
    weight: float = 0.3
    gain: float = 0.2
    name: str = "height_hold"

    def rows(self, ctx: SubtaskContext) -> LinearCondition:
        J = ctx.kin.flange_jacobian()
        z = ctx.kin.flange.p_world_m[2]
        return LinearCondition(
            J[2:3], np.array([self.gain * (self.z0_m - z)]), self.weight, self.name
        )


@dataclass(frozen=True)
class JointLimitAvoidance:
    """Gradient subtask of eq. 19: A = I, a = -step * dh/dq with
    h(q) = sum_i ((q_i - q_mid,i) / (q_max,i - q_min,i))^2 (quadratic distance from mid-range)."""

    q_min_rad: np.ndarray
    q_max_rad: np.ndarray
    weight: float = 0.1
    step_size: float = 1e-3
    name: str = "joint_limit_avoidance"

    def cost(self, q_rad: np.ndarray) -> float:
        """h(q) [-]."""
        span = self.q_max_rad - self.q_min_rad
        mid = 0.5 * (self.q_max_rad + self.q_min_rad)
        return float(np.sum(((q_rad - mid) / span) ** 2))

    def gradient(self, q_rad: np.ndarray) -> np.ndarray:
        """dh/dq [1/rad]."""
        span = self.q_max_rad - self.q_min_rad
        mid = 0.5 * (self.q_max_rad + self.q_min_rad)
        return 2.0 * (q_rad - mid) / span**2

    def rows(self, ctx: SubtaskContext) -> LinearCondition:
        n = ctx.q_rad.shape[0]
        return LinearCondition(
            np.eye(n), -self.step_size * self.gradient(ctx.q_rad), self.weight, self.name
        )
