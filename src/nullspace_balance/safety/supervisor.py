"""Safety supervisor (DESIGN.md section 10): the last check before a command reaches the robot.

It never lets a NaN or an out-of-range joint command through, detects a fallen rod and a stale
inclination sensor, and says why it stopped. Once stopped, the arm is held where it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from nullspace_balance.errors import NotResetError
from nullspace_balance.kernels import use_numba, warm_up
from nullspace_balance.robot import JointCommand, RobotDescription


class StopReason(Enum):
    """Why the supervisor stopped the balancing (NONE while running)."""

    NONE = "none"
    PENDULUM_FALLEN = "pendulum_fallen"
    TILT_SENSOR_STALE = "tilt_sensor_stale"
    NON_FINITE_COMMAND = "non_finite_command"
    EXCESSIVE_FORCE = "excessive_force"  # a reflex: more than a touch, e.g. a collision


@dataclass(frozen=True, eq=False)
class SupervisorSettings:
    """Thresholds of the supervisor."""

    fall_threshold_rad: float
    max_predict_only_cycles: int = 5
    max_non_finite_cycles: int = 3
    reflex_torque_nm: float = 0.0  # |tau_ext| above this on any joint stops (0: no reflex)


_FLOAT64 = np.dtype(np.float64)


@dataclass(frozen=True, eq=False)
class SupervisedCommand:
    """The command actually sent and the supervisor's verdict."""

    command: JointCommand
    stopped: bool
    reason: StopReason
    clipped: bool

    @classmethod
    def of(
        cls, command: JointCommand, stopped: bool, reason: StopReason, clipped: bool
    ) -> SupervisedCommand:
        """``SupervisedCommand(...)`` without the frozen dataclass's per-field
        ``object.__setattr__`` (the hot path)."""
        verdict = object.__new__(cls)
        verdict.__dict__.update(command=command, stopped=stopped, reason=reason, clipped=clipped)
        return verdict


class Supervisor:
    """Checks each proposed joint command against the robot's limits and the pendulum's state."""

    def __init__(
        self, description: RobotDescription, settings: SupervisorSettings, kernels: str = "python"
    ) -> None:
        """`kernels` is `[performance] kernels`: "numba" runs the reflex test and the clip of a
        running step in one compiled kernel (`safety.kernels.check_command`, the same decisions)."""
        self._description = description
        self._settings = settings
        self._last_good: np.ndarray | None = None
        self._non_finite = 0
        self.reason = StopReason.NONE
        self._kernel: Any = None
        self._step_kernel: Any = None
        if use_numba(kernels):
            from nullspace_balance.safety.kernels import check_command, check_step

            self._kernel = check_command
            self._step_kernel = check_step
            self._step_settings = (
                float(settings.reflex_torque_nm),
                float(settings.fall_threshold_rad),
                int(settings.max_predict_only_cycles),
            )
            self._no_torque = np.zeros(0)
            self._q_min = np.ascontiguousarray(description.q_min_rad, dtype=np.float64)
            self._q_max = np.ascontiguousarray(description.q_max_rad, dtype=np.float64)
            q = np.zeros(self._q_min.shape)  # the loop's q_cmd + dq and tau_ext: owned float64
            self._q_proposed = np.zeros(self._q_min.shape)
            warm_up(check_command, q, self._q_min, self._q_max, q, 0.0, q)
            x = np.zeros(4)  # the balance command's state views (float64, contiguous)
            warm_up(check_step, q, q, self._q_min, self._q_max, q, 0.0, x, x, 0.0, 0, 0, q, q)

    @property
    def description(self) -> RobotDescription:
        """The limits this supervisor enforces."""
        return self._description

    @property
    def stopped(self) -> bool:
        """True once any stop condition fired."""
        return self.reason is not StopReason.NONE

    def reset(self, q_rad: np.ndarray) -> None:
        """Start running, holding `q_rad` as the last good command."""
        self._last_good = np.array(q_rad, dtype=float)
        self._non_finite = 0
        self.reason = StopReason.NONE

    def check(
        self,
        q_proposed_rad: np.ndarray,
        tilt_estimate_rad: np.ndarray,
        predict_only_cycles: int,
        tau_ext_nm: np.ndarray | None = None,
    ) -> SupervisedCommand:
        """Pass, clip or replace the proposed joint target; latch a stop when a condition fires."""
        if self._last_good is None:
            raise NotResetError("Supervisor.check: call reset(q) first (it sets the held command)")
        d = self._description
        if (
            self._kernel is not None
            and self.reason is StopReason.NONE
            and type(q_proposed_rad) is np.ndarray
            and q_proposed_rad.dtype == np.float64
            and q_proposed_rad.shape == self._q_min.shape
            and (tau_ext_nm is None or _is_vector(tau_ext_nm))
        ):
            verdict = self._check_compiled(
                q_proposed_rad, tilt_estimate_rad, predict_only_cycles, tau_ext_nm
            )
            if verdict is not None:
                return verdict
        if self.reason is StopReason.NONE:
            # NaN propagates through max (and then compares False), as with np.max
            if _abs_max(tilt_estimate_rad) > self._settings.fall_threshold_rad:
                self.reason = StopReason.PENDULUM_FALLEN
            elif predict_only_cycles > self._settings.max_predict_only_cycles:
                self.reason = StopReason.TILT_SENSOR_STALE
            elif (
                tau_ext_nm is not None
                and self._settings.reflex_torque_nm > 0.0
                and float(np.abs(tau_ext_nm).max()) > self._settings.reflex_torque_nm
            ):
                self.reason = StopReason.EXCESSIVE_FORCE
        if self.reason is not StopReason.NONE:
            return SupervisedCommand(JointCommand(self._last_good.copy()), True, self.reason, False)
        q = q_proposed_rad
        if type(q) is not np.ndarray or q.dtype != np.float64:
            q = np.asarray(q_proposed_rad, dtype=float)
        # q.q is finite iff every entry is (an overflowing sum falls back to the entry-wise test)
        if not (math.isfinite(np.vdot(q, q)) or np.isfinite(q).all()):
            self._non_finite += 1
            if self._non_finite > self._settings.max_non_finite_cycles:
                self.reason = StopReason.NON_FINITE_COMMAND
            return SupervisedCommand(
                JointCommand(self._last_good.copy()), self.stopped, self.reason, False
            )
        self._non_finite = 0
        # np.clip(q, q_min, q_max) for a finite q, without np.clip's dispatch overhead
        q_clipped = np.minimum(np.maximum(q, d.q_min_rad), d.q_max_rad)
        clipped = bool((q_clipped != q).any())
        self._last_good = q_clipped
        return SupervisedCommand(JointCommand(q_clipped.copy()), False, self.reason, clipped)

    def check_step(
        self,
        q_cmd_rad: np.ndarray,
        dq_rad: np.ndarray,
        state_alpha: np.ndarray,
        state_beta: np.ndarray,
        predict_only_cycles: int,
        tau_ext_nm: np.ndarray,
    ) -> SupervisedCommand:
        """`check(q_cmd + dq, [state_alpha[0], state_beta[0]], predict_only_cycles, tau_ext)`:
        the proposed command of an IK step and the tilt estimates of the balance command's
        plane states; a running step that passes or is clipped in one compiled call."""
        kernel = self._step_kernel
        array, f64 = np.ndarray, _FLOAT64
        if (
            kernel is not None
            and self.reason is StopReason.NONE
            and type(q_cmd_rad) is array
            and type(dq_rad) is array
            and type(state_alpha) is array
            and type(state_beta) is array
            and type(tau_ext_nm) is array
            and q_cmd_rad.dtype == dq_rad.dtype == state_alpha.dtype == f64
            and state_beta.dtype == tau_ext_nm.dtype == f64
            and q_cmd_rad.shape == dq_rad.shape == self._q_min.shape
            and state_alpha.ndim == state_beta.ndim == tau_ext_nm.ndim == 1
        ):  # `_is_vector` of the five, in one test
            reflex_nm, fall_rad, max_predict = self._step_settings
            q_out = np.empty(q_cmd_rad.shape[0])
            code = kernel(
                q_cmd_rad, dq_rad, self._q_min, self._q_max, tau_ext_nm, reflex_nm, state_alpha,
                state_beta, fall_rad, predict_only_cycles, max_predict, self._q_proposed, q_out,
            )  # fmt: skip
            if code == 0 or code == 1:  # passed or clipped; anything else: `check` decides
                self._non_finite = 0
                self._last_good = q_out
                return SupervisedCommand.of(
                    JointCommand.of(q_out.copy()), False, self.reason, code == 1
                )
        return self.check(
            q_cmd_rad + dq_rad,
            np.array([state_alpha[0], state_beta[0]]),
            predict_only_cycles,
            tau_ext_nm,
        )

    def _check_compiled(
        self,
        q: np.ndarray,
        tilt_estimate_rad: np.ndarray,
        predict_only_cycles: int,
        tau_ext_nm: np.ndarray | None,
    ) -> SupervisedCommand | None:
        """A running step of `check` with the reflex test and the clip in the kernel; None when
        a stop condition fires or the command is not finite (`check` then decides, as always)."""
        settings = self._settings
        if (
            _abs_max(tilt_estimate_rad) > settings.fall_threshold_rad
            or predict_only_cycles > settings.max_predict_only_cycles
        ):
            return None
        tau = self._no_torque if tau_ext_nm is None else tau_ext_nm
        q_out = np.empty_like(q)
        code = self._kernel(q, self._q_min, self._q_max, tau, settings.reflex_torque_nm, q_out)
        if code < 0 or code > 1:  # non-finite command or reflex: the checked path decides
            return None
        self._non_finite = 0
        self._last_good = q_out
        return SupervisedCommand.of(JointCommand.of(q_out.copy()), False, self.reason, code == 1)


def _is_vector(x: object) -> bool:
    return type(x) is np.ndarray and x.dtype == np.float64 and x.ndim == 1


def _abs_max(values: np.ndarray) -> float:
    """float(np.abs(values).max()): NaN if any entry is NaN. On Python floats for a pair (the
    tilt estimate), where numpy's per-call cost dominates."""
    if type(values) is np.ndarray and values.shape == (2,) and values.dtype == np.float64:
        a, b = values.tolist()
        if a != a or b != b:
            return math.nan
        return max(abs(a), abs(b))
    return float(np.abs(values).max())
