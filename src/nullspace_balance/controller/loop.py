"""One control step of the paper's system, reading straight through (DESIGN.md section 3):

    SensorFrame -> balance.step (Kalman + LQR, eq. 1-4) -> x_d, x_d_dot
      -> [compensation, eq. 7] -> RedundantIk.step (eq. 12-22, subtasks eq. 19-28)
      -> supervisor -> JointCommand

The balance observer sees the *measured* EE position (encoders + kinematics, sec. 2.2), so the robot's
tracking lag is part of what it observes; the IK works on its own commanded configuration.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.controller.ik_stage import RedundantIk, ik_solver_settings_from_config
from nullspace_balance.controller.stack import StackRequest, build_stack
from nullspace_balance.errors import ConfigError, NullspaceBalanceError
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.linear import IkStep
from nullspace_balance.ik.solve import IkSolver
from nullspace_balance.ik.subtasks import Subtask
from nullspace_balance.model.build import (
    check_start_configuration,
    robot_spec,
)
from nullspace_balance.pendulum.balance import BalanceCommand, BalanceController, BalanceSettings
from nullspace_balance.pendulum.compensation import CartesianCompensator, CompensatorSettings
from nullspace_balance.pendulum.model import RodParameters
from nullspace_balance.pendulum.observer import NoiseParameters
from nullspace_balance.pendulum.tilt import tilt_in_world, tilt_in_world_floats
from nullspace_balance.robot import JointCommand, RobotDescription, SensorFrame
from nullspace_balance.safety.supervisor import StopReason, Supervisor, SupervisorSettings
from nullspace_balance.sensing.external_torque import external_torque_estimator_from_config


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


def compensator_settings_from_config(config: Config) -> CompensatorSettings | None:
    """Eq. 7 settings when `compensation.enabled`, else None."""
    c = config.compensation
    if not c.enabled:
        return None
    return CompensatorSettings(
        omega_r_rad_s=c.omega_r_rad_s,
        xi_r=c.xi_r,
        sample_time_s=config.control.sample_time_s,
        omega_ratio=c.omega_ratio,
    )


def check_design(config: Config) -> None:
    """Design everything the controller designs (LQR, Kalman, compensator, IK solver) and raise the
    first `NullspaceBalanceError` (DesignError, IkInputError) before anything runs."""
    stages: tuple[tuple[str, Callable[[], object]], ...] = (
        (
            "control.lqr_q_diag / lqr_q_u / observer_* (pendulum.length_m, mass_kg)",
            lambda: BalanceController(balance_settings_from_config(config)),
        ),
        ("compensation", lambda: _compensator_or_none(config)),
        (
            "ik.solver",
            lambda: IkSolver(
                robot_spec(config).n_joints, 5, ik_solver_settings_from_config(config)
            ),
        ),
        ("robot.initial_q_rad", lambda: check_start_configuration(config)),
    )
    for fields, design in stages:
        try:
            design()
        except NullspaceBalanceError as exc:
            raise ConfigError(f"{fields}: {exc}") from None


def _compensator_or_none(config: Config) -> CartesianCompensator | None:
    comp = compensator_settings_from_config(config)
    return None if comp is None else CartesianCompensator(comp)


@dataclass(frozen=True, eq=False)
class ControlStep:
    """Everything one control step decided, as data (for logs, tests and the supervisor)."""

    command: JointCommand
    balance: BalanceCommand
    ik: IkStep
    x_d_xy_m: np.ndarray  # desired EE position due at the end of this period (compensated, if on)
    stopped: bool
    stop_reason: StopReason
    step_time_us: float
    tau_ext_nm: np.ndarray  # external joint torque estimate (paper sign, -J^T F)

    @classmethod
    def of(
        cls,
        command: JointCommand,
        balance: BalanceCommand,
        ik: IkStep,
        x_d_xy_m: np.ndarray,
        stopped: bool,
        stop_reason: StopReason,
        step_time_us: float,
        tau_ext_nm: np.ndarray,
    ) -> ControlStep:
        """The same as ``ControlStep(...)``, built without the frozen dataclass's per-field
        ``object.__setattr__`` (the hot path)."""
        step = object.__new__(cls)
        step.__dict__.update(
            command=command, balance=balance, ik=ik, x_d_xy_m=x_d_xy_m, stopped=stopped,
            stop_reason=stop_reason, step_time_us=step_time_us, tau_ext_nm=tau_ext_nm,
        )  # fmt: skip
        return step


class NullspaceBalanceController:
    """Balances the rod with the main task while the subtasks use the two redundant DOF."""

    def __init__(
        self,
        config: Config,
        description: RobotDescription,
        subtasks: Sequence[Subtask] = (),
    ) -> None:
        self._config = config
        self._description = description
        self.balance = BalanceController(
            balance_settings_from_config(config), kernels=config.performance.kernels
        )
        self.ik = RedundantIk(config, description, subtasks)
        kin = self.ik.kinematics  # built once with the IK: its data's arrays stay where they are
        self._flange_xmat = kin.data.site_xmat[kin.index.flange_site]
        self._T = config.control.sample_time_s
        comp = compensator_settings_from_config(config)
        self._compensator = None if comp is None else CartesianCompensator(comp)
        self._x_d_now = np.zeros(2)  # the trajectory's position due at the current instant t_k
        self._last_tilt: np.ndarray | None = None
        self.supervisor = Supervisor(
            description,
            SupervisorSettings(
                fall_threshold_rad=math.radians(config.control.fall_threshold_deg),
                reflex_torque_nm=config.control.reflex_torque_nm,
            ),
            kernels=config.performance.kernels,
        )
        # sensing (sec. 3.3): the touch subtask and the supervisor's reflex read the same estimate
        self.external_torque = external_torque_estimator_from_config(config)

    @property
    def kinematics(self) -> ArmKinematics:
        """The controller's kinematic model (updated at the commanded configuration)."""
        return self.ik.kinematics

    @property
    def subtasks(self) -> list[Subtask]:
        """The nullspace subtask stack (eq. 20), editable between steps."""
        return self.ik.subtasks

    @subtasks.setter
    def subtasks(self, stack: Sequence[Subtask]) -> None:
        self.ik.subtasks = list(stack)

    def install(self, request: StackRequest) -> None:
        """Build the subtask stack of `request` at the current configuration (after `reset`) and
        give the controller its tracker (eq. 26-28's distances are measured once per step)."""
        self.ik.kinematics.update(self.ik.q_cmd_rad)
        self.ik.subtasks = build_stack(self._config, self.kinematics, self._description, request)
        self.ik.tracker = request.tracker

    def set_balance_weights(self, q_diag: Sequence[float], q_u: float) -> None:
        """Re-tune the LQR of eq. 4 between two steps: Q_x = diag(q_diag) over [angle, rate,
        r - r0, r_dot], input weight q_u. The gains of both planes are designed anew (the observer,
        the trajectory and r0 carry on); a weight set that is invalid or whose design fails is
        refused with a ConfigError and the running design stays in place. (`balance.settings`
        keeps the weights the controller was built with; `balance.lqr_alpha` / `lqr_beta` hold the
        running design.)"""
        q = np.asarray(q_diag, dtype=float).reshape(-1)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.any(q < 0.0):
            raise ConfigError(
                f"control.lqr_q_diag {list(q_diag)}: four finite numbers >= 0 accepted"
            )
        if not (math.isfinite(q_u) and q_u > 0.0):
            raise ConfigError(f"control.lqr_q_u {q_u}: a finite number > 0 accepted")
        settings = replace(self.balance.settings, Q_x=np.diag(q), q_u=float(q_u))
        try:
            designed = BalanceController(settings)  # the design only (its gains are taken)
        except NullspaceBalanceError as exc:
            raise ConfigError(f"control.lqr_q_diag / lqr_q_u: {exc}") from None
        self.balance.lqr_alpha, self.balance.lqr_beta = designed.lqr_alpha, designed.lqr_beta

    @property
    def mode_counts(self) -> dict[str, int]:
        """How many steps were solved HARD, SOFT, HOLD."""
        return self.ik.mode_counts

    @property
    def q_cmd_rad(self) -> np.ndarray:
        """The commanded configuration (the IK's integrated state)."""
        return self.ik.q_cmd_rad

    def reset(self, frame: SensorFrame) -> None:
        """Start from the measured configuration; its horizontal flange position is r0."""
        ee_xy = self.ik.reset(frame.q_rad)[:2]
        self.balance.set_equilibrium(ee_xy)
        self.balance.reset(ee_xy, tilt_in_world(frame.tilt_rad, self.kinematics.flange.R_world))
        if self._compensator is not None:
            self._compensator.reset(ee_xy)
        self._x_d_now = ee_xy.copy()
        self._last_tilt = None
        self.external_torque.reset(frame)
        self.supervisor.reset(self.ik.q_cmd_rad)
        for subtask in self.ik.subtasks:
            subtask.reset()

    def follow(
        self,
        frame: SensorFrame,
        x_next_xy_m: np.ndarray,
        tau_ext_nm: np.ndarray | None = None,
    ) -> tuple[IkStep, np.ndarray]:
        """Drive the flange toward the horizontal position due at the end of this period (eq. 17,
        22), through the compensator (eq. 7) if configured. Returns the IK step and the target sent.

        Eq. 17 takes the position due now and the velocity over the coming period, so that
        x_d + x_d_dot Ta is the next target; feeding it the next target and its velocity would run
        the commanded arm one period ahead of the trajectory."""
        x_d = self._x_d_now
        comp = self._compensator
        if (
            type(x_next_xy_m) is np.ndarray
            and x_next_xy_m.dtype == np.float64
            and x_next_xy_m.shape == (2,)
            and x_d.shape == (2,)
        ):  # the operations below on the floats
            n0, n1 = x_next_xy_m.tolist()
            pair = (n0, n1) if comp is None else comp.step_pair(n0, n1)
            if pair is not None:
                (n0, n1), (d0, d1), T = pair, x_d.tolist(), self._T
                xd_dot = np.array([(n0 - d0) / T, (n1 - d1) / T])
                self._x_d_now = np.array(pair)
                return self.ik.step(frame, x_d, xd_dot, tau_ext_nm), np.array(pair)
        x_next = np.asarray(x_next_xy_m, dtype=float)
        if comp is not None:
            x_next = comp.step(x_next)
        if x_next.shape == (2,) and x_d.shape == (2,):  # (x_next - x_d) / T on the floats
            (n0, n1), (d0, d1), T = x_next.tolist(), x_d.tolist(), self._T
            xd_dot = np.array([(n0 - d0) / T, (n1 - d1) / T])
        else:
            xd_dot = (x_next - x_d) / self._T
        self._x_d_now = np.array(x_next, dtype=float)
        return self.ik.step(frame, x_d, xd_dot, tau_ext_nm), self._x_d_now.copy()

    def _float_pairs(self, tilt: object) -> tuple[float, float, float, float] | None:
        """The reading and the previous one as floats (a, b, a0, b0) when both are float64
        pairs, else None."""
        last = self._last_tilt
        if (
            type(tilt) is np.ndarray
            and tilt.dtype == np.float64
            and tilt.shape == (2,)
            and last is not None
            and last.shape == (2,)
        ):
            a, b = tilt.tolist()
            a0, b0 = last.tolist()
            return a, b, a0, b0
        return None

    def _usable_tilt(self, frame: SensorFrame) -> np.ndarray:
        """The inclination sample, or NaN (the observer then predicts) when it is not new: flagged
        stale, or bit-identical to the previous one (a hung sensor repeating its last value; a
        live, noisy sensor never does)."""
        tilt, last = frame.tilt_rad, self._last_tilt
        pairs = self._float_pairs(tilt)
        if pairs is not None:  # np.array_equal on the floats (NaN never equals, -0.0 == 0.0)
            a, b, a0, b0 = pairs
            repeated = a == a0 and b == b0
        else:
            repeated = last is not None and bool(np.array_equal(tilt, last))
        self._last_tilt = np.array(tilt, dtype=float)
        if frame.tilt_fresh and not repeated:
            return tilt
        return np.full(2, np.nan)

    def _tilt_world(self, frame: SensorFrame, xmat: np.ndarray) -> np.ndarray:
        """The usable inclination (`_usable_tilt`) in world axes (`tilt_in_world`); for a pair of
        float64, on the floats (the same operations), else through the arrays."""
        tilt, last = frame.tilt_rad, self._last_tilt
        pairs = self._float_pairs(tilt)
        if pairs is None or last is None:
            return tilt_in_world(self._usable_tilt(frame), xmat.reshape(3, 3))
        a, b, a0, b0 = pairs
        last[0] = a  # = np.array(tilt) of `_usable_tilt`, in the array it owns
        last[1] = b
        if not frame.tilt_fresh or (a == a0 and b == b0):
            return np.full(2, np.nan)  # = tilt_in_world of the NaN pair
        if math.isfinite(a) and math.isfinite(b):
            return np.array(tilt_in_world_floats(a, b, xmat.tolist()))
        return tilt_in_world(tilt, xmat.reshape(3, 3))

    def step(self, frame: SensorFrame) -> ControlStep:
        """One control period Ta."""
        t0 = time.perf_counter()
        p_flange = self.ik.flange_position(frame.q_rad)  # kinematics at the measured q
        xmat = self._flange_xmat  # = flange.R_world, row by row (a view of the kinematics' data)
        last = self._last_tilt
        bal = None
        if last is not None:  # a usable reading in one compiled call (None: the general path)
            bal = self.balance.step_reading(frame.tilt_rad, frame.tilt_fresh, last, xmat, p_flange)
        if bal is None:
            tilt_world = self._tilt_world(frame, xmat)
            bal = self.balance.step(tilt_world, p_flange[:2])  # its x_d is due at t_{k+1}
            predict_only = self.balance.consecutive_predict_only
        else:
            predict_only = 0  # a compiled step used both planes' measurements
        tau_ext = self.external_torque.update(frame)  # eq. 25's tau_sens - tau_nom
        ik, x_target = self.follow(frame, bal.x_d_xy_m, tau_ext)
        verdict = self.supervisor.check_step(
            self.ik.q_cmd_rad,
            ik.dq_rad,
            bal.state_alpha,
            bal.state_beta,
            predict_only,
            tau_ext,
        )
        self.ik.q_cmd_rad = np.array(verdict.command.q_target_rad)
        return ControlStep.of(
            command=verdict.command,
            balance=bal,
            ik=ik,
            x_d_xy_m=x_target,
            stopped=verdict.stopped,
            stop_reason=verdict.reason,
            step_time_us=1e6 * (time.perf_counter() - t0),
            tau_ext_nm=tau_ext,
        )
