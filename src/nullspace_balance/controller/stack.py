"""The one place that builds a subtask stack (eq. 20) from the configuration and the devices.

Every entry point (scenarios, live mode, the fault campaign, a library user) asks `build_stack` for
the subtasks it wants; the weights, gains and priorities come from `[interaction]`, the arm's names
from its spec. Order: the base rows (minimum norm, height hold, optional joint-limit gradient), then
the avoidance, then the user's subtasks (command, touch), which yield to the avoidance while an
obstacle is inside d0 when `interaction.avoidance_has_priority`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.devices.base import Device
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.subtasks import (
    CollisionAvoidance,
    CommandedFrameMotion,
    HeightHold,
    JointLimitAvoidance,
    MinimumNorm,
    PausedWhileDeviceActive,
    Subtask,
    TouchYield,
    YieldToAvoidance,
)
from nullspace_balance.model.build import robot_spec
from nullspace_balance.robot import RobotDescription


@dataclass(frozen=True, eq=False)
class StackRequest:
    """Which interactions a stack has (the base rows are always there)."""

    teach_device: Device | None = None  # eq. 23-24: the device moves the elbow frame
    touch: bool = False  # eq. 25: yield to the external torque estimate
    tracker: Device | None = None  # eq. 26-28: avoid the obstacles it reports
    pause_touch_while_teaching: bool = False  # touch's hold-still rows would smother a jog

    @property
    def avoid(self) -> bool:
        """Whether the stack avoids tracked obstacles."""
        return self.tracker is not None


def build_stack(
    config: Config,
    kinematics: ArmKinematics,
    description: RobotDescription,
    request: StackRequest = StackRequest(),
) -> list[Subtask]:
    """The subtasks of `request`; `kinematics` must be at the start configuration (its flange
    height is the one the height hold keeps, eq. 21 frees z)."""
    c = config.interaction
    z0 = float(kinematics.flange.p_world_m[2])
    stack: list[Subtask] = [
        MinimumNorm(weight=c.minimum_norm_weight),
        HeightHold(z0_m=z0, weight=c.height_hold_weight, gain=c.height_hold_gain),
    ]
    if c.joint_limit_weight > 0.0:
        stack.append(
            JointLimitAvoidance(
                description.q_min_rad,
                description.q_max_rad,
                weight=c.joint_limit_weight,
                kernels=config.performance.kernels,
            )
        )
    if request.avoid:
        stack.append(
            CollisionAvoidance(
                influence_m=c.avoidance_influence_m,
                weight=c.avoidance_weight,
                rate=c.avoidance_rate,
                max_obstacles=len(kinematics.index.obstacle_mocaps),
            )
        )
    user: list[Subtask] = []
    if request.teach_device is not None:
        spec = robot_spec(config)
        mask = (0, 1, 2) if c.command_position_only else (0, 1, 2, 3, 4, 5)
        user.append(
            CommandedFrameMotion(
                request.teach_device,
                body_id=kinematics.model.body(spec.links[c.command_joint - 1]).id,
                weight=c.command_weight,
                timeout_s=c.device_timeout_s,
                mask=mask,
                kernels=config.performance.kernels,
            )
        )
    if request.touch:
        touch: Subtask = TouchYield(
            np.full(description.n_joints, c.touch_gain_rad_per_nm),
            c.touch_deadband_nm,
            c.touch_weight,
            smoothing_s=c.touch_smoothing_s,
            kernels=config.performance.kernels,
        )
        if request.pause_touch_while_teaching and request.teach_device is not None:
            touch = PausedWhileDeviceActive(touch, request.teach_device, c.device_timeout_s)
        user.append(touch)
    if request.avoid and c.avoidance_has_priority:
        user = [
            YieldToAvoidance(u, c.avoidance_influence_m, floor=c.avoidance_priority_floor)
            for u in user
        ]
    return [*stack, *user]
