"""Joint-level controller of the simulated robot: computed torque + PD (the paper's sec. 2.3
"simplified implementation of the feedback linearization controller").

tau = M(q) (qdd_d + Kp (q_d - q) + Kd (qd_d - qd) + Ki int(q_d - q) dt) + c(q, qd) + g(q), evaluated
on the robot's own nominal model (which may carry a configured mass error) from measured q, qd only.
The integral term (`joint_control.integral_time_s`, Ki = Kp / T_i) removes the steady error that
friction and model error leave: per joint the PD stiffness is M_jj Kp, only ~20 Nm/rad on a wrist
joint, so 1 Nm of Coulomb friction alone would leave 3 deg there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from nullspace_balance.config import JointControlConfig
from nullspace_balance.model.build import ModelIndex


@dataclass(frozen=True, eq=False)
class JointGains:
    """Per-joint PD gains of the error dynamics e'' + kd e' + kp e = 0."""

    kp_1_s2: float
    kd_1_s: float
    velocity_feedforward: bool
    ki_1_s3: float = 0.0  # integral gain (0: PD only)
    integral_limit_rad_s: float = 0.0  # anti-windup: |int e dt| <= this

    @staticmethod
    def from_config(config: JointControlConfig) -> JointGains:
        """omega_n = 2 pi bandwidth_hz, kp = omega_n^2, kd = 2 zeta omega_n."""
        omega = 2.0 * math.pi * config.bandwidth_hz
        kp = omega**2
        ti = config.integral_time_s
        return JointGains(
            kp_1_s2=kp,
            kd_1_s=2.0 * config.damping_ratio * omega,
            velocity_feedforward=config.velocity_feedforward,
            ki_1_s3=kp / ti if ti > 0.0 else 0.0,
            integral_limit_rad_s=config.integral_limit_rad * ti,
        )


class ComputedTorqueController:
    """Inverse dynamics of the nominal model (arm + rod held upright as a known payload)."""

    def __init__(
        self,
        nominal_model: mujoco.MjModel,
        gains: JointGains,
        tau_max_nm: np.ndarray,
        timestep_s: float = 0.001,
    ):
        self._model = nominal_model
        self._data = mujoco.MjData(nominal_model)
        self._data.eq_active[:] = 0  # the rod is a payload held upright, never a constraint here
        self._index = ModelIndex.of(nominal_model)
        self._gains = gains
        self._tau_max = np.asarray(tau_max_nm, dtype=float)
        self._qacc = np.zeros(nominal_model.nv)
        self._dt = timestep_s
        self._integral = np.zeros(self._index.n_joints)

    def reset(self) -> None:
        """Clear the integral of the position error."""
        self._integral[:] = 0.0

    @property
    def gains(self) -> JointGains:
        """The PD gains in use."""
        return self._gains

    def torque(
        self,
        q_rad: np.ndarray,
        qd_rad_s: np.ndarray,
        q_d_rad: np.ndarray,
        qd_d_rad_s: np.ndarray,
        qdd_d_rad_s2: np.ndarray | None = None,
    ) -> np.ndarray:
        """Joint torques [Nm] for the setpoint (q_d, qd_d, qdd_d), clipped to the torque limits."""
        g = self._gains
        qd_ref = qd_d_rad_s if g.velocity_feedforward else np.zeros_like(qd_d_rad_s)
        error = q_d_rad - q_rad
        acc = g.kp_1_s2 * error + g.kd_1_s * (qd_ref - qd_rad_s)
        if g.ki_1_s3 > 0.0:
            limit = g.integral_limit_rad_s
            self._integral = np.clip(self._integral + error * self._dt, -limit, limit)
            acc = acc + g.ki_1_s3 * self._integral
        if qdd_d_rad_s2 is not None and g.velocity_feedforward:
            acc = acc + qdd_d_rad_s2
        d = self._data
        ix = self._index
        d.qpos[ix.arm_qpos] = q_rad
        d.qvel[ix.arm_dof] = qd_rad_s
        self._qacc[ix.arm_dof] = acc
        d.qacc[:] = self._qacc
        mujoco.mj_inverse(self._model, d)
        tau = d.qfrc_inverse[ix.arm_dof]
        return np.clip(tau, -self._tau_max, self._tau_max)
