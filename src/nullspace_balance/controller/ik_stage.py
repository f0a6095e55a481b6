"""The redundant IK stage of one control step (eq. 12-22), shared by balancing and identification.

It integrates its own commanded configuration q_cmd (eq. 12): the Jacobians and the main-task error
are evaluated there, exactly and without sensor noise. Whatever produces the desired horizontal EE
trajectory (the balance controller, or a commanded circle during identification) feeds `step`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.devices.base import Device
from nullspace_balance.errors import IkInputError, NotResetError
from nullspace_balance.ik.bounds import JointStepBounds, joint_step_bounds
from nullspace_balance.ik.distance import ObstacleDistanceQuery, TrackedObstacles
from nullspace_balance.ik.hierarchy import StrictHierarchySolver, StrictIkStepper
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.linear import IkMode, IkStep
from nullspace_balance.ik.main_task import MainTask
from nullspace_balance.ik.pseudoinverse import PseudoInverseSolver
from nullspace_balance.ik.solve import IkSolver, IkSolverSettings
from nullspace_balance.ik.stepper import IkStepper
from nullspace_balance.ik.subtasks import Subtask
from nullspace_balance.model.build import build_model
from nullspace_balance.robot import RobotDescription, SensorFrame


def ik_solver_settings_from_config(config: Config) -> IkSolverSettings:
    """Solver name, damping and soft-mode weight of the IK (eq. 14-20)."""
    return IkSolverSettings(
        solver=config.ik.solver,
        damping=config.ik.damping,
        soft_main_task_weight=config.ik.soft_main_task_weight,
        kernels=config.performance.kernels,
    )


class RedundantIk:
    """Main task as a hard equality, subtasks in the cost, joint-step bounds (eq. 14-22); with
    `ik.method = "pseudoinverse"` the eq. 11 baseline, with `ik.priorities = "strict"` the
    subtask levels of `ik.hierarchy` in sequence."""

    def __init__(
        self, config: Config, description: RobotDescription, subtasks: Sequence[Subtask] = ()
    ) -> None:
        self._config = config
        self._description = description
        self._T = config.control.sample_time_s
        self.kinematics = ArmKinematics(build_model(config))
        kin = self.kinematics
        self._flange_xpos = kin.data.site_xpos[kin.index.flange_site]  # a view into the data
        self.subtasks: list[Subtask] = list(subtasks)
        # eq. 26-28's obstacles: measured once per step for every subtask (SubtaskContext.obstacles)
        # on the arm at q_cmd without link 1 (no self motion moves it away from anything), from
        # the `tracker`'s fresh positions
        self._obstacle_distances = ObstacleDistanceQuery(
            self.kinematics,
            self.kinematics.index.arm_geoms[1:],
            distmax_m=config.interaction.avoidance_influence_m,
            kernels=config.performance.kernels,
        )
        self._device_timeout_s = config.interaction.device_timeout_s
        self._obstacles = TrackedObstacles(self._obstacle_distances, self._device_timeout_s)
        settings = ik_solver_settings_from_config(config)
        n = description.n_joints
        # ik.method / ik.priorities: the QP (eq. 14-20), the eq. 11 baseline, strict levels
        self._solver: IkSolver | PseudoInverseSolver | StrictHierarchySolver
        if config.ik.method == "pseudoinverse":
            self._solver = PseudoInverseSolver(n, 5, settings, config.ik.pseudoinverse_damping)
        elif config.ik.priorities == "strict":
            self._solver = StrictHierarchySolver(n, 5, settings)
        else:
            self._solver = IkSolver(n, 5, settings)
        self._main_task: MainTask | None = None
        self.q_cmd_rad = np.zeros(description.n_joints)
        self.mode_counts = {m.name.lower(): 0 for m in IkMode}
        self._mode_key = {m: m.name.lower() for m in IkMode}
        # eq. 18's limits and settings, validated and precomputed once. If they are refused, every
        # step calls `joint_step_bounds`, which raises the same error there (as it always did).
        self._bounds: JointStepBounds | None
        try:
            self._bounds = JointStepBounds(
                description.q_min_rad,
                description.q_max_rad,
                description.qd_max_rad_s,
                self._T,
                position_margin_rad=config.ik.position_margin_rad,
                velocity_scale=config.ik.velocity_scale,
            )
        except IkInputError:
            self._bounds = None
        bounds = self._bounds or self._checked_bounds
        self._stepper: IkStepper
        if isinstance(self._solver, StrictHierarchySolver):
            self._stepper = StrictIkStepper(self.kinematics, self._solver, bounds, self._T)
        else:
            self._stepper = IkStepper(self.kinematics, self._solver, bounds, self._T)  # type: ignore[arg-type]

    def _checked_bounds(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 18 from the description and config (raises their `IkInputError` every step)."""
        d = self._description
        return joint_step_bounds(
            q_rad,
            d.q_min_rad,
            d.q_max_rad,
            d.qd_max_rad_s,
            self._T,
            position_margin_rad=self._config.ik.position_margin_rad,
            velocity_scale=self._config.ik.velocity_scale,
        )

    def reset(self, q_rad: np.ndarray) -> np.ndarray:
        """Start at `q_rad`; its flange orientation is the one to keep (eq. 22, phi(0)).
        Returns the flange's world position there."""
        self.q_cmd_rad = np.array(q_rad, dtype=float)
        self.kinematics.update(self.q_cmd_rad)
        flange = self.kinematics.flange
        self._main_task = MainTask(flange.R_world, self._config.ik.main_task_gain, self._T)
        return flange.p_world_m.copy()

    def prepare(self, frame: SensorFrame) -> None:
        """Allocate the step's plan for the current stack at q_cmd ahead of the first step
        (`IkStepper.prepare`; the first step with another stack does it itself)."""
        if self._main_task is None:
            raise NotResetError("RedundantIk.prepare: call reset(q) first")
        self._stepper.prepare(self.q_cmd_rad, self.subtasks, frame, None, self._obstacles)

    def flange_position(self, q_rad: np.ndarray) -> np.ndarray:
        """World flange position at `q_rad` (forward kinematics, eq. 8)."""
        self.kinematics.update(q_rad)
        return self._flange_xpos.copy()  # = kin.flange.p_world_m

    @property
    def tracker(self) -> Device | None:
        """The device reporting the obstacles' positions (None: no avoidance input)."""
        return self._obstacles.tracker

    @tracker.setter
    def tracker(self, device: Device | None) -> None:
        self._obstacles.tracker = device

    def step(
        self,
        frame: SensorFrame,
        x_d_xy_m: np.ndarray,
        xd_dot_xy_m_s: np.ndarray,
        tau_ext_nm: np.ndarray | None = None,
    ) -> IkStep:
        """Solve one step toward (x_d, x_d_dot) from q_cmd; the caller decides whether to apply it."""
        if self._main_task is None:
            raise NotResetError("RedundantIk.step: call reset(q) first (it fixes the orientation)")
        ik = self._stepper.step(
            self.q_cmd_rad, self._main_task, self.subtasks, frame, x_d_xy_m, xd_dot_xy_m_s,
            tau_ext_nm, self._obstacles,
        )  # fmt: skip
        self.mode_counts[self._mode_key[ik.mode]] += 1
        return ik
