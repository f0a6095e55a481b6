"""The paper's 5-row main task (eq. 21-22): world x, y and three orientation rows; z is free.

`MainTask.rows` produces the rows (J_main, dx_main); `MainTaskRows.condition(weight)` is the same as
a `LinearCondition`, so the main task can be the equality of the QP (HARD) or a weighted term of its
cost (SOFT, `build_ik_problem(..., main_task_in_cost=True)`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nullspace_balance.errors import IkInputError
from nullspace_balance.ik.kinematics import ArmKinematics, rotation_error_world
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

    def rows(
        self, kin: ArmKinematics, x_d_xy_m: np.ndarray, xd_dot_xy_m_s: np.ndarray
    ) -> MainTaskRows:
        """Eq. 22: dx_mod = x_d_dot Ta + k (x_d - x) for x, y; k * orientation error for rx, ry, rz."""
        pose = kin.flange
        J = kin.flange_jacobian()
        e_rot = rotation_error_world(self.R_desired, pose.R_world)
        # element by element as Python floats: the same IEEE operations as on the small arrays
        p_x, p_y = pose.p_world_m[:2].tolist()
        x_d_x, x_d_y = np.asarray(x_d_xy_m, dtype=float).tolist()
        v_x, v_y = np.asarray(xd_dot_xy_m_s, dtype=float).tolist()
        e_x = x_d_x - p_x
        e_y = x_d_y - p_y
        r_x, r_y, r_z = e_rot.tolist()
        T = self.sample_time_s
        k = self.gain
        dx = np.array([v_x * T + k * e_x, v_y * T + k * e_y, k * r_x, k * r_y, k * r_z])
        return MainTaskRows(J[MAIN_TASK_ROWS], dx, np.array([e_x, e_y]), e_rot)
