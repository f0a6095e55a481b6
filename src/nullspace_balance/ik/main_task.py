"""The paper's 5-row main task (eq. 21-22): world x, y and three orientation rows; z is free.

`MainTask.rows` produces the rows (J_main, dx_main); `MainTaskRows.condition(weight)` is the same as
a `LinearCondition`, so the main task can be the equality of the QP (HARD) or a weighted term of its
cost (SOFT, `build_ik_problem(..., main_task_in_cost=True)`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from nullspace_balance.errors import IkInputError
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.linear import LinearCondition

# S of eq. 21: rows x, y, (z removed), rx, ry, rz of the 6-row [linear; angular] Jacobian.
MAIN_TASK_ROWS = np.array([0, 1, 3, 4, 5])


@dataclass(frozen=True, eq=False)
class MainTaskRows:
    """S J (5 x 7) and the desired increment dx_mod (5,) of eq. 22, with the current errors."""

    J_main: np.ndarray
    dx_main: np.ndarray
    position_error_xy_m: np.ndarray  # (2,) x_d - x
    orientation_error_rad: np.ndarray  # (3,) rotation vector of R_d R^T

    def condition(self, weight: float = 1.0, name: str = "main_task") -> LinearCondition:
        """The rows as a condition ``J_main dq = dx_main`` with cost weight `weight` (eq. 16/20)."""
        return LinearCondition(self.J_main, self.dx_main, weight, name)


class MainTask:
    """Keep the flange at (x_d, y_d) horizontally with a fixed orientation (the pendulum mount)."""

    def __init__(self, R_world_flange_desired: np.ndarray, gain: float, sample_time_s: float):
        if not 0.0 < gain <= 1.0:
            raise IkInputError(f"MainTask.gain: the gain k must be in (0, 1], got {gain}")
        self.R_desired = np.array(R_world_flange_desired, dtype=float)
        self.gain = gain
        self.sample_time_s = sample_time_s
        # workspaces of the orientation error: the rotation vector [rad] of R_d R^T in world
        # coordinates, which the angular Jacobian rows act on (replaces the paper's Euler-angle
        # difference of eq. 22; both agree to first order)
        self._R_error = np.empty((3, 3))
        self._R_error_flat = self._R_error.reshape(-1)  # a view
        self._quat = np.empty(4)
        self._rotvec = np.empty(3)

    def rows(
        self,
        kin: ArmKinematics,
        x_d_xy_m: np.ndarray,
        xd_dot_xy_m_s: np.ndarray,
        kernel: Any = None,
    ) -> MainTaskRows:
        """Eq. 22: dx_mod = x_d_dot Ta + k (x_d - x) for x, y; k * orientation error for rx, ry, rz
        (`kernel` as in `write_rows`)."""
        J_main = np.empty((MAIN_TASK_ROWS.size, kin.flange_jacobian().shape[1]))
        dx = np.empty(MAIN_TASK_ROWS.size)
        e_x, e_y = self.write_rows(kin, x_d_xy_m, xd_dot_xy_m_s, J_main, dx, kernel)
        return MainTaskRows(J_main, dx, np.array([e_x, e_y]), self._rotvec.copy())

    def write_rows(
        self,
        kin: ArmKinematics,
        x_d_xy_m: np.ndarray,
        xd_dot_xy_m_s: np.ndarray,
        J_out: np.ndarray,
        dx_out: np.ndarray,
        kernel: Any = None,
    ) -> tuple[float, float]:
        """`rows` into preallocated J_out (5, n) and dx_out (5,) (the hot path); returns the
        position error (x_d - x, y_d - y) [m]. `kernel`: `ik.kernels.main_task_rows` (numba,
        `[performance] kernels`; the same rows to round-off), or None for the numpy path."""
        pose = kin.flange
        if kernel is not None:
            x_d_x, x_d_y = _floats(x_d_xy_m)
            v_x, v_y = _floats(xd_dot_xy_m_s)
            e: tuple[float, float] = kernel(
                self.R_desired, pose.R_world, pose.p_world_m, kin.flange_jacobian(),
                x_d_x, x_d_y, v_x, v_y, self.gain, self.sample_time_s, J_out, dx_out,
                self._rotvec,
            )  # fmt: skip
            return e
        # the orientation error rotvec(R_d R^T) [rad], in preallocated arrays
        np.dot(self.R_desired, pose.R_world.T, out=self._R_error)
        mujoco.mju_mat2Quat(self._quat, self._R_error_flat)
        mujoco.mju_quat2Vel(self._rotvec, self._quat, 1.0)
        # element by element as Python floats: the same IEEE operations as on the small arrays
        p_x, p_y, _p_z = pose.p_world_m.tolist()
        x_d_x, x_d_y = _floats(x_d_xy_m)
        v_x, v_y = _floats(xd_dot_xy_m_s)
        e_x = x_d_x - p_x
        e_y = x_d_y - p_y
        r_x, r_y, r_z = self._rotvec.tolist()
        T = self.sample_time_s
        k = self.gain
        dx_out[0] = v_x * T + k * e_x
        dx_out[1] = v_y * T + k * e_y
        dx_out[2] = k * r_x
        dx_out[3] = k * r_y
        dx_out[4] = k * r_z
        J = kin.flange_jacobian()  # S J of eq. 21: rows 0, 1 and 3, 4, 5 (MAIN_TASK_ROWS)
        J_out[:2] = J[:2]  # two slice copies: half the time of np.take on these sizes
        J_out[2:] = J[3:]
        return e_x, e_y


def _floats(x: np.ndarray) -> list[float]:
    """`x` as a list of Python floats (an ndarray's own values, anything else via float64)."""
    if type(x) is np.ndarray and x.dtype == np.float64:
        return x.tolist()
    return np.asarray(x, dtype=float).tolist()
