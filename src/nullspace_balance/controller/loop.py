"""One control step of the paper's system, reading straight through (DESIGN.md section 3):

    SensorFrame -> balance.step (Kalman + LQR, eq. 1-4) -> x_d, x_d_dot
      -> main task rows (eq. 21-22) + subtask rows (eq. 19-20) -> IK solve (eq. 14-18)
      -> supervisor -> JointCommand

The IK integrates its own commanded configuration q_cmd (eq. 12): Jacobians and the main-task error
are evaluated there, exactly and without sensor noise; the balance observer sees the *measured* EE
position (encoders + kinematics), so the robot's tracking lag is part of what it observes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.ik.bounds import joint_step_bounds
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.linear import IkMode, IkStep
from nullspace_balance.ik.main_task import MainTask
from nullspace_balance.ik.solve import IkSolver, IkSolverSettings
from nullspace_balance.ik.subtasks import Subtask, SubtaskContext
from nullspace_balance.model.build import build_model
from nullspace_balance.pendulum.balance import BalanceCommand, BalanceController, BalanceSettings
from nullspace_balance.pendulum.compensation import CartesianCompensator
from nullspace_balance.pendulum.model import RodParameters
from nullspace_balance.pendulum.observer import NoiseParameters
from nullspace_balance.safety.supervisor import StopReason, Supervisor, SupervisorSettings
from nullspace_balance.sim.interface import JointCommand, RobotDescription, SensorFrame


def balance_settings_from_config(config: Config) -> BalanceSettings:
    """The balance controller's design parameters, all from the validated configuration."""
    c = config.control
    return BalanceSettings(
        rod=RodParameters(
            length_m=config.pendulum.length_m,
            mass_kg=config.pendulum.mass_kg,
            gravity_m_s2=config.sim.gravity_m_s2,
        ),
        sample_time_s=c.sample_time_s,
        Q_x=np.diag(c.lqr_q_diag),
        q_u=c.lqr_q_u,
        noise=NoiseParameters(
            angle_std_rad=math.radians(c.observer_angle_noise_deg),
            position_std_m=c.observer_position_noise_m,
            input_accel_std_m_s2=c.observer_acceleration_noise_m_s2,
            angle_accel_std_rad_s2=c.observer_angle_acceleration_noise_rad_s2,
        ),
        max_accel_m_s2=c.max_acceleration_m_s2,
    )


@dataclass(frozen=True)
class ControlStep:
    """Everything one control step decided, as data (for logs, tests and the supervisor)."""

    command: JointCommand
    balance: BalanceCommand
    ik: IkStep
    x_d_xy_m: np.ndarray  # desired EE position sent to the IK (after compensation, if on)
    stopped: bool
    stop_reason: StopReason
    step_time_us: float


class NullspaceBalanceController:
    """Balances the rod with the main task while the subtasks use the two redundant DOF."""

    def __init__(
        self,
        config: Config,
        description: RobotDescription,
        subtasks: Sequence[Subtask] = (),
        compensator: CartesianCompensator | None = None,
    ) -> None:
        self._config = config
        self._description = description
        self._T = config.control.sample_time_s
        self.kinematics = ArmKinematics(build_model(config))
        self.balance = BalanceController(balance_settings_from_config(config))
        self.subtasks = list(subtasks)
        self._compensator = compensator
        self._compensator_velocity = (
            CartesianCompensator(compensator.settings) if compensator is not None else None
        )
        self._solver = IkSolver(
            description.n_joints,
            5,
            IkSolverSettings(
                solver=config.ik.solver,
                damping=config.ik.damping,
                soft_main_task_weight=config.ik.soft_main_task_weight,
            ),
        )
        self.supervisor = Supervisor(
            description,
            SupervisorSettings(fall_threshold_rad=math.radians(config.control.fall_threshold_deg)),
        )
        self._main_task: MainTask | None = None
        self.q_cmd_rad = np.zeros(description.n_joints)
        self.mode_counts = {m.name.lower(): 0 for m in IkMode}

    def reset(self, frame: SensorFrame) -> None:
        """Start from the measured configuration: its flange orientation is the one to keep (eq. 22,
        phi(0)) and its horizontal position the initial equilibrium r0."""
        self.q_cmd_rad = np.array(frame.q_rad, dtype=float)
        self.kinematics.update(self.q_cmd_rad)
        flange = self.kinematics.flange
        self._main_task = MainTask(flange.R_world, self._config.ik.main_task_gain, self._T)
        ee_xy = flange.p_world_m[:2].copy()
        self.balance.set_equilibrium(ee_xy)
        self.balance.reset(ee_xy, frame.tilt_rad)
        if self._compensator is not None and self._compensator_velocity is not None:
            self._compensator.reset(ee_xy)
            self._compensator_velocity.reset(np.zeros(2))
        self.supervisor.reset(self.q_cmd_rad)

    def measured_flange_xy(self, q_rad: np.ndarray) -> np.ndarray:
        """EE position from the encoders and the kinematic model (sec. 2.2)."""
        self.kinematics.update(q_rad)
        return self.kinematics.flange.p_world_m[:2].copy()

    def step(self, frame: SensorFrame) -> ControlStep:
        """One control period Ta."""
        assert self._main_task is not None, "reset() first"
        t0 = time.perf_counter()
        ee_xy = self.measured_flange_xy(frame.q_rad)
        bal = self.balance.step(frame.tilt_rad, ee_xy)
        x_d, xd_dot = bal.x_d_xy_m, bal.xd_dot_xy_m_s
        if self._compensator is not None and self._compensator_velocity is not None:
            x_d = self._compensator.step(x_d)
            xd_dot = self._compensator_velocity.step(xd_dot)
        kin = self.kinematics
        kin.update(self.q_cmd_rad)
        rows = self._main_task.rows(kin, x_d, xd_dot)
        ctx = SubtaskContext(frame.t_s, self.q_cmd_rad, kin, frame, self._T)
        conditions = [c for c in (s.rows(ctx) for s in self.subtasks) if c is not None]
        d = self._description
        lo, hi = joint_step_bounds(
            self.q_cmd_rad,
            d.q_min_rad,
            d.q_max_rad,
            d.qd_max_rad_s,
            self._T,
            position_margin_rad=self._config.ik.position_margin_rad,
            velocity_scale=self._config.ik.velocity_scale,
        )
        ik = self._solver.solve(rows.J_main, rows.dx_main, conditions, lo, hi)
        self.mode_counts[ik.mode.name.lower()] += 1
        tilt_est = np.array([bal.state_alpha[0], bal.state_beta[0]])
        verdict = self.supervisor.check(
            self.q_cmd_rad + ik.dq_rad, tilt_est, self.balance.consecutive_predict_only
        )
        self.q_cmd_rad = np.array(verdict.command.q_target_rad)
        return ControlStep(
            command=verdict.command,
            balance=bal,
            ik=ik,
            x_d_xy_m=np.asarray(x_d, dtype=float).copy(),
            stopped=verdict.stopped,
            stop_reason=verdict.reason,
            step_time_us=1e6 * (time.perf_counter() - t0),
        )
