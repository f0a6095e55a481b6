"""One control step of the paper's system, reading straight through (DESIGN.md section 3):

    SensorFrame -> balance.step (Kalman + LQR, eq. 1-4) -> x_d, x_d_dot
      -> [compensation, eq. 7] -> RedundantIk.step (eq. 12-22, subtasks eq. 19-28)
      -> supervisor -> JointCommand

The balance observer sees the *measured* EE position (encoders + kinematics, sec. 2.2), so the robot's
tracking lag is part of what it observes; the IK works on its own commanded configuration.

With `[performance] kernels` numba and libmujoco's functions found, a step whose stages are all on
their compiled paths runs as one kernel call (`controller.kernels.control_step`, `_step_fused`): the
same stage kernels in the same order, bit for bit the staged step; a stack whose IK rows are partly
written in Python runs the stages before the IK in that call. Anything the kernel cannot decide (a
stale, repeated or non-finite reading, a SOFT / HOLD step, a supervisor stop, ...) is finished by the
staged step's own calls. `reset` and `install` allocate what the step needs (the IK's plan, the
kernel's packs), so the first step is an ordinary one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.controller.ik_stage import RedundantIk, ik_solver_settings_from_config
from nullspace_balance.controller.stack import StackRequest, build_stack
from nullspace_balance.errors import ConfigError, NullspaceBalanceError
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.linear import IkMode, IkStep
from nullspace_balance.ik.main_task import MainTask
from nullspace_balance.ik.solve import IkSolver
from nullspace_balance.ik.subtasks import Subtask
from nullspace_balance.kernels import use_numba, warm_up
from nullspace_balance.model.build import (
    check_start_configuration,
    robot_spec,
)
from nullspace_balance.pendulum.balance import BalanceCommand, BalanceController, BalanceSettings
from nullspace_balance.pendulum.compensation import CartesianCompensator, CompensatorSettings
from nullspace_balance.pendulum.model import RodParameters
from nullspace_balance.pendulum.observer import NoiseParameters
from nullspace_balance.pendulum.tilt import tilt_in_world, tilt_in_world_floats
from nullspace_balance.realtime import check_cpu
from nullspace_balance.robot import JointCommand, RobotDescription, SensorFrame
from nullspace_balance.safety.supervisor import StopReason, Supervisor, SupervisorSettings
from nullspace_balance.sensing.external_torque import (
    MomentumObserver,
    external_torque_estimator_from_config,
)
from nullspace_balance.sensing.rest_offset import RestOffsetEstimator

_FLOAT64 = np.dtype(np.float64)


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
    first `NullspaceBalanceError` (DesignError, IkInputError) before anything runs; and refuse a
    `performance.loop_cpu` this process cannot run on."""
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
    check_cpu(config.performance.loop_cpu)  # (its ConfigError names performance.loop_cpu)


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


def _kernel_array(array: object, shape: tuple[int, ...], written: bool) -> bool:
    """`array` is what a compiled kernel indexes at its address: a C-contiguous float64
    ndarray of `shape` (writeable if the kernel writes it)."""
    return (
        type(array) is np.ndarray
        and array.dtype == np.float64
        and array.shape == shape
        and array.flags.c_contiguous
        and (array.flags.writeable or not written)
    )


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
        self._reset_frame: SensorFrame | None = None  # the frame of the last `reset`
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
        # `[performance] kernels` with libmujoco's functions: the whole step in one call where
        # every stage is on its compiled path (`controller.kernels.control_step`, `_step_fused`)
        self.fused_steps = 0  # steps the fused kernel decided entirely
        self.fused_partial_steps = 0  # ... up to the IK or the supervisor (the rest staged)
        self._q_shape = (description.n_joints,)
        self._fused: Any = None
        self._setup_fused(config.performance.kernels)

    def _setup_fused(self, kernels: str) -> None:
        """Load the fused step's kernel (warmed up here, outside any timed loop) and allocate its
        packs; they are filled at the first step that can take the fused path (`_fill_packs`)."""
        if not use_numba(kernels):
            return
        from nullspace_balance import native

        if native.mujoco_c() is None or self.balance._kernel is None:
            return
        from nullspace_balance.controller import kernels as k

        n = self._description.n_joints
        layout = k.layout(n)
        ipack = np.zeros(k.INT_PACK_SIZE, dtype=np.int64)
        fpack = np.zeros(k.FLOAT_PACK_SIZE)
        v, f = np.zeros(n), 0.0  # the frame's arrays and q_cmd: owned float64
        warm_up(k.control_step, v, v, v, np.zeros(2), v, ipack, fpack, np.empty(layout[-1]),
                np.empty(4, dtype=bool), True, f, f, 0, f, f, f, f, f, f, f, f)  # fmt: skip
        self._fused = (k, layout, ipack, fpack)
        self._fused_refs: tuple[object, ...] | None = None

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
        if self._reset_frame is not None:  # the step's arrays now, not in the first step
            self.ik.prepare(self._reset_frame)
            self._prefill_fused()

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
        # no reading yet: NaN equals no sample, so the first is never taken for a repeat, and the
        # first step runs on the compiled paths too
        self._last_tilt = np.full(2, np.nan)
        self.external_torque.reset(frame)
        self.supervisor.reset(self.ik.q_cmd_rad)
        for subtask in self.ik.subtasks:
            subtask.reset()
        self._reset_frame = frame
        self.ik.prepare(frame)  # the step's arrays for the stack now, not in the first step
        self._prefill_fused()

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

    def _fill_packs(self, ik_iw: np.ndarray, ik_fw: np.ndarray, refs: tuple[object, ...]) -> bool:
        """Write the fused kernel's packs (addresses of the arrays in `refs` and of the stages'
        own packs, the constant settings); False when an array is not what the kernel indexes
        (then the staged step runs)."""
        k, _, ipack, fpack = self._fused
        b = self.balance
        oa, ob = b._obs_alpha, b._obs_beta
        last, x_a, x_b, x_d, xd_dot, u_prev, r0, k_a, k_b, R, rotvec = refs[:11]
        rows = int(oa._G.shape[0])
        sup, n = self.supervisor, self._q_shape
        arrays: tuple[tuple[int, object, tuple[int, ...], bool], ...] = (  # (.., written)
            (k.K_LAST_TILT, last, (2,), True), (k.K_X_ALPHA, x_a, (rows,), True),
            (k.K_X_BETA, x_b, (rows,), True), (k.K_X_D, x_d, (2,), True),
            (k.K_XD_DOT, xd_dot, (2,), True), (k.K_U_PREV, u_prev, (2,), True),
            (k.K_R0, r0, (2,), False), (k.K_K_ALPHA, k_a, (rows,), False),
            (k.K_K_BETA, k_b, (rows,), False), (k.K_G_ALPHA, oa._G, (rows, rows + 3), False),
            (k.K_G_BETA, ob._G, (rows, rows + 3), False), (k.K_R_DESIRED, R, (3, 3), False),
            (k.K_ROTVEC, rotvec, (3,), True), (k.K_Q_MIN, sup._q_min, n, False),
            (k.K_Q_MAX, sup._q_max, n, False), (k.K_Q_PROPOSED, sup._q_proposed, n, True),
            (k.K_IK_FW, ik_fw, ik_fw.shape, False),
        )  # fmt: skip
        for index, array, shape, written in arrays:
            if not _kernel_array(array, shape, written):
                return False
            ipack[index] = array.ctypes.data  # type: ignore[attr-defined]
        if not (ik_iw.dtype == np.int64 and ik_iw.flags.c_contiguous):
            return False
        ipack[k.K_IK_IW] = ik_iw.ctypes.data
        ipack[k.K_IK_IW_SIZE] = ik_iw.size
        ipack[k.K_IK_FW_SIZE] = ik_fw.size
        ipack[k.K_G_ROWS] = rows
        ipack[k.K_G_COLS] = rows + 3
        ipack[k.K_N] = self._q_shape[0]
        mo, rest = refs[11], refs[12]
        assert isinstance(mo, MomentumObserver)
        if mo._n != n[0] or (isinstance(rest, RestOffsetEstimator) and rest._offset.shape != n):
            return False
        ipack[k.K_MOMENTUM] = mo._pack.ctypes.data
        if isinstance(rest, RestOffsetEstimator):
            ipack[k.K_REST] = rest._pack.ctypes.data
            fpack[k.F_STARTUP_ALPHA] = rest._T / (rest.settings.window_s / 4.0 + rest._T)
        else:
            ipack[k.K_REST] = 0
        comp = self._compensator
        ipack[k.K_COMPENSATOR] = 0 if comp is None else 1
        if comp is not None:
            fpack[k.F_B0 : k.F_B2 + 1] = comp._bf
            fpack[k.F_A1] = comp._af[1]
            fpack[k.F_A2] = comp._af[2]
        fpack[k.F_LIM] = b._settings.max_accel_m_s2
        fpack[k.F_T_BALANCE] = b._T
        fpack[k.F_T] = self._T
        fpack[k.F_EQ_TOL] = self.ik._stepper._eq_tol
        reflex_nm, fall_rad, max_predict = self.supervisor._step_settings
        fpack[k.F_REFLEX] = reflex_nm
        fpack[k.F_FALL] = fall_rad
        fpack[k.F_MAX_PREDICT] = max_predict
        self._fused_refs = refs
        return True

    def _fused_estimator(
        self, started: bool = True
    ) -> tuple[MomentumObserver, RestOffsetEstimator | None] | None:
        """The momentum observer on its compiled step (and `started` unless False), and the rest
        offset around it (or None), when the external-torque estimate is one of those; else
        None."""
        est = self.external_torque
        rest = None
        if type(est) is RestOffsetEstimator:
            rest = est
            est = est.inner
            if rest._fused is None:
                return None
        if type(est) is not MomentumObserver or est._step_kernel is None:
            return None
        if started and not est._started:
            return None
        return est, rest

    def _fused_workspaces(
        self, main_task: MainTask
    ) -> tuple[tuple[np.ndarray, np.ndarray], bool] | None:
        """The IK workspaces (iw, fw) that the fused kernel runs on, and whether it runs the IK's
        direct step (`IkStepper.fused_pack`; else only the stages before the IK, on the
        kinematics' own workspace); None without a native kinematics."""
        ik = self.ik
        workspaces = ik._stepper.fused_pack(main_task, ik.subtasks)
        if workspaces is not None:
            return workspaces, True
        kin_native = ik.kinematics._native
        if kin_native is None:
            return None
        return (kin_native[1], self._fused[3]), False

    def _packs_current(
        self,
        last: np.ndarray,
        mo: MomentumObserver,
        rest: RestOffsetEstimator | None,
        main_task: MainTask,
        workspaces: tuple[np.ndarray, np.ndarray],
    ) -> bool:
        """The fused kernel's packs point to the stages' current arrays: filled anew
        (`_fill_packs`) when one of them was replaced, only the last reading's address when it
        alone is new (a staged step's `_usable_tilt` makes its own array). False when an array
        is not what the kernel indexes (then the staged step runs)."""
        b = self.balance
        oa, ob = b._obs_alpha, b._obs_beta
        refs = self._fused_refs
        if (
            refs is None
            or oa._x is not refs[1]
            or ob._x is not refs[2]
            or b._x_d is not refs[3]
            or b._xd_dot is not refs[4]
            or b._u_prev is not refs[5]
            or b._r0 is not refs[6]
            or b.lqr_alpha.k is not refs[7]
            or b.lqr_beta.k is not refs[8]
            or main_task.R_desired is not refs[9]
            or main_task._rotvec is not refs[10]
            or mo is not refs[11]
            or rest is not refs[12]
            or workspaces[0] is not refs[13]
        ):
            refs = (
                last, oa._x, ob._x, b._x_d, b._xd_dot, b._u_prev, b._r0, b.lqr_alpha.k,
                b.lqr_beta.k, main_task.R_desired, main_task._rotvec, mo, rest, workspaces[0],
            )  # fmt: skip
            if not self._fill_packs(workspaces[0], workspaces[1], refs):
                self._fused_refs = None
                return False
            return True
        if last is not refs[0]:
            if not _kernel_array(last, (2,), True):
                return False
            k, ipack = self._fused[0], self._fused[2]
            ipack[k.K_LAST_TILT] = last.ctypes.data
            self._fused_refs = (last, *refs[1:])
        return True

    def _prefill_fused(self) -> None:
        """Fill the fused kernel's packs at `reset` and `install`, not in the first fused step
        (with a placeholder for the last reading, whose own array that step points to)."""
        main_task = self.ik._main_task
        estimator = self._fused_estimator(started=False)
        if self._fused is None or main_task is None or estimator is None:
            return
        chosen = self._fused_workspaces(main_task)
        if chosen is not None:
            self._packs_current(np.zeros(2), *estimator, main_task, chosen[0])

    def _step_fused(self, frame: SensorFrame, t0: float) -> ControlStep | None:
        """`step` in one kernel call (`controller.kernels.control_step`) when every stage is on
        its compiled path; a stage that the kernel cannot decide is finished here by the staged
        step's own calls. None (nothing changed) when the whole staged step must run."""
        k, layout, ipack, fpack = self._fused
        last = self._last_tilt
        q, qd, tau, tilt = frame.q_rad, frame.qd_rad_s, frame.tau_sensed_nm, frame.tilt_rad
        fresh, t = frame.tilt_fresh, frame.t_s
        array, f64, shape = np.ndarray, _FLOAT64, self._q_shape
        ik = self.ik
        q_cmd = ik.q_cmd_rad
        if not (
            last is not None
            and type(q) is array
            and type(qd) is array
            and type(tau) is array
            and type(tilt) is array
            and type(q_cmd) is array
            and q.dtype == qd.dtype == tau.dtype == tilt.dtype == q_cmd.dtype == f64
            and q.shape == qd.shape == tau.shape == q_cmd.shape == shape
            and tilt.shape == (2,)
            and type(fresh) is bool
            and math.isfinite(t)
        ):
            return None
        b, comp, sup = self.balance, self._compensator, self.supervisor
        main_task = ik._main_task
        if (
            not b._initialized
            or (comp is not None and not comp._initialized)
            or sup._step_kernel is None
            or sup.reason is not StopReason.NONE
            or main_task is None
            or self._x_d_now.shape != (2,)
        ):
            return None
        estimator = self._fused_estimator()
        if estimator is None:
            return None
        stepper = ik._stepper
        chosen = self._fused_workspaces(main_task)
        if chosen is None:
            return None
        workspaces, direct_ik = chosen
        tau_in = 0  # the interaction program's tau_ext input (`fused_stage`), or 0
        direct = 0  # the stages before the IK in the kernel, the IK's own step after
        if direct_ik:  # the interaction program's inputs but tau_ext (the kernel writes it)
            tau_in = stepper.fused_stage(t, ik._obstacles)
            direct = 1 if tau_in >= 0 else 0  # refused: the IK's own step (it falls back)
        mo, rest = estimator
        if not self._packs_current(last, mo, rest, main_task, workspaces):
            return None
        # the external torque: the mode, and the momentum observer's dt and K_d (`_compiled_timing`)
        if rest is None:
            mode = k.EST_MOMENTUM
        elif rest._startup_count >= rest._window_frames:
            if not rest._has_learned_pose:
                return None
            mode = k.EST_REST
        else:
            mode = k.EST_STARTUP if rest._startup_count else k.EST_STARTUP_FIRST
        dt = t - mo._t_prev
        if not (dt > 0.0):
            dt = mo._T
        kd = mo.gain_for_step(dt)
        z0: Sequence[float] = (0.0, 0.0)
        z1: Sequence[float] = (0.0, 0.0)
        if comp is not None:
            z0, z1 = comp._z0, comp._z1
        ipack[k.K_IK_DIRECT] = direct
        ipack[k.K_TAU_IN] = tau_in if direct else 0
        x_d_x, x_d_y = self._x_d_now.tolist()
        out = np.empty(layout[-1])
        flags = np.empty(4, dtype=bool)  # the balance command's clipped_xy and measurement_used
        ret = k.control_step(
            q, qd, tau, tilt, q_cmd, ipack, fpack, out, flags, fresh, dt, kd, mode, x_d_x, x_d_y,
            z0[0], z0[1], z1[0], z1[1], float(main_task.gain), float(main_task.sample_time_s),
        )  # fmt: skip
        code = ret & 15
        if code == k.STAGED:
            return None
        # balance (`BalanceController.step_reading`): the state is written, the command is `out`'s
        bal = b._commit_compiled(out, ret >> 4, flags[:2], flags[2:], state_written=True)
        # external torque
        o_target, o_now, o_vel, o_z, o_res, o_q, o_dq, o_good, o_cmd, o_qcmd, _ = layout
        n = shape[0]
        if code == k.ESTIMATE:  # the observer's step refused the frame: its own update
            tau_ext = self.external_torque.update(frame)
        elif code == k.REST:  # ... the rest offset's update on its raw estimate
            assert rest is not None
            mo._t_prev = t
            tau_ext = rest._update_after(-mo._r, frame)
        else:
            mo._t_prev = t
            tau_ext = out[k.O_TAU : k.O_TAU + n]
            if rest is not None and mode != k.EST_REST:  # `RestOffsetEstimator._startup`
                rest._startup_count += 1
                rest._has_learned_pose = True
                if not rest.starting_up:
                    rest.learned_count += 1
        # compensator, target, IK
        if k.REST <= code <= k.FOLLOW or code == k.ESTIMATE:  # the compensator has not run
            ik_step, x_target = self.follow(frame, bal.x_d_xy_m, tau_ext)
        else:
            z00, z01, z10, z11, residual, iterations = out[o_z : o_res + 2].tolist()
            if comp is not None:
                comp._z0[0], comp._z0[1], comp._z1[0], comp._z1[1] = z00, z01, z10, z11
            x_d = self._x_d_now
            self._x_d_now = out[o_now : o_now + 2]
            x_target = out[o_target : o_target + 2]
            if code == k.IK:  # not run here (rows in Python, inputs not staged): the IK's own step
                ik.kinematics.updated_natively(q.copy())  # as `flange_position` leaves it
                ik_step = ik.step(frame, x_d, out[o_vel : o_vel + 2], tau_ext)
            else:  # the IK's direct kernel ran (`IkStepper._native_step`'s rest)
                obstacles = ik._obstacles if ik.tracker is not None else None
                stepper.fused_done(out[o_q : o_q + n], tau_ext, t, obstacles)
                if code == k.IK_SOLVE:  # not an accepted HARD step: the checked solve
                    ik_step = stepper.fused_solve()
                    ik.mode_counts[ik._mode_key[ik_step.mode]] += 1
                else:
                    ik.mode_counts["hard"] += 1
                    ik_step = IkStep.of(
                        out[o_dq : o_dq + n], IkMode.HARD, residual, "daqp: optimal",
                        int(iterations),
                    )  # fmt: skip
        # supervisor
        reason: StopReason
        if code <= k.DONE_CLIPPED:
            sup._non_finite = 0
            sup._last_good = out[o_good : o_good + n]
            command = JointCommand.of(out[o_cmd : o_cmd + n])
            stopped, reason = False, sup.reason
            ik.q_cmd_rad = out[o_qcmd : o_qcmd + n]
            self.fused_steps += 1
        else:
            self.fused_partial_steps += 1
            verdict = sup.check_step(
                q_cmd, ik_step.dq_rad, bal.state_alpha, bal.state_beta, 0, tau_ext
            )
            command, stopped, reason = verdict.command, verdict.stopped, verdict.reason
            ik.q_cmd_rad = np.array(command.q_target_rad)
        return ControlStep.of(
            command=command,
            balance=bal,
            ik=ik_step,
            x_d_xy_m=x_target,
            stopped=stopped,
            stop_reason=reason,
            step_time_us=1e6 * (time.perf_counter() - t0),
            tau_ext_nm=tau_ext,
        )

    def step(self, frame: SensorFrame) -> ControlStep:
        """One control period Ta."""
        t0 = time.perf_counter()
        if self._fused is not None:
            fused = self._step_fused(frame, t0)
            if fused is not None:
                return fused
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
