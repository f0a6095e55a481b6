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
        self._neg_tau_max = -self._tau_max
        n = self._index.n_joints
        self._error = np.zeros(n)
        self._acc = np.zeros(n)
        self._tmp = np.zeros(n)
        d = self._data
        self._qpos_slice = _contiguous(self._index.arm_qpos)
        self._dof_slice = _contiguous(self._index.arm_dof)
        self._qpos = d.qpos
        self._qvel = d.qvel
        self._qacc_view = d.qacc
        self._qfrc_inverse = d.qfrc_inverse

    def kernel_views(self) -> tuple[np.ndarray, ...] | None:
        """What `sim.kernels` needs to run `torque` around its mj_inverse: views of the nominal
        model's arm qpos, qvel and qfrc_inverse, its whole qacc, the first arm dof (as an array),
        the gains [kp, kd, ki, limit, dt], the integral, tau_max; None if the arm's addresses are
        not contiguous."""
        qs, ds = self._qpos_slice, self._dof_slice
        if not (isinstance(qs, slice) and isinstance(ds, slice)):
            return None
        g = self._gains
        gains = np.array(
            [g.kp_1_s2, g.kd_1_s, g.ki_1_s3, g.integral_limit_rad_s, self._dt], dtype=float
        )
        return (
            self._qpos[qs],
            self._qvel[ds],
            self._qfrc_inverse[ds],
            self._qacc_view,
            np.array([ds.start or 0]),
            gains,
            self._integral,
            self._tau_max,
        )

    @property
    def model(self) -> mujoco.MjModel:
        """The nominal model of the inverse dynamics."""
        return self._model

    @property
    def data(self) -> mujoco.MjData:
        """Its own MjData (the arm's state written by `torque`)."""
        return self._data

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
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Joint torques [Nm] for the setpoint (q_d, qd_d, qdd_d), clipped to the torque limits;
        into `out` if given (the plant's 1 kHz loop), else a new array. The same operations in
        the same order either way, on preallocated work arrays."""
        g = self._gains
        error = np.subtract(q_d_rad, q_rad, out=self._error)
        acc = np.multiply(error, g.kp_1_s2, out=self._acc)
        tmp = self._tmp
        if g.velocity_feedforward:
            np.subtract(qd_d_rad_s, qd_rad_s, out=tmp)
        else:
            np.subtract(0.0, qd_rad_s, out=tmp)  # (zeros - qd), as before
        np.multiply(tmp, g.kd_1_s, out=tmp)
        np.add(acc, tmp, out=acc)
        if g.ki_1_s3 > 0.0:
            limit = g.integral_limit_rad_s
            integral = self._integral
            np.multiply(error, self._dt, out=tmp)
            np.add(integral, tmp, out=integral)
            np.maximum(integral, -limit, out=integral)  # = np.clip(integral, -limit, limit)
            np.minimum(integral, limit, out=integral)
            np.multiply(integral, g.ki_1_s3, out=tmp)
            np.add(acc, tmp, out=acc)
        if qdd_d_rad_s2 is not None and g.velocity_feedforward:
            np.add(acc, qdd_d_rad_s2, out=acc)
        self._qpos[self._qpos_slice] = q_rad
        self._qvel[self._dof_slice] = qd_rad_s
        qacc = self._qacc_view
        qacc[:] = 0.0
        qacc[self._dof_slice] = acc
        mujoco.mj_inverse(self._model, self._data)
        tau = self._qfrc_inverse[self._dof_slice]
        if out is None:
            out = np.empty(self._index.n_joints)
        np.maximum(tau, self._neg_tau_max, out=out)  # = np.clip (NaN propagates alike)
        np.minimum(out, self._tau_max, out=out)
        return out


def _contiguous(index: np.ndarray) -> slice | np.ndarray:
    """`index` as an equal slice if it is a contiguous ascending run, else unchanged."""
    start = int(index[0]) if index.size else 0
    if index.size and np.array_equal(index, np.arange(start, start + index.size)):
        return slice(start, start + index.size)
    return index
