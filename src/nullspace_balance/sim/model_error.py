"""A simulated robot that is not its model (DESIGN.md sec. 13, `[plant]`): seeded link-parameter
errors, joint friction on the motor side of the torque sensors, constant torque-sensor offsets.

Only the plant's MuJoCo model is changed; the controller keeps the published parameters (or the ones
`identify` found), as on a real arm.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from nullspace_balance.config import PlantConfig
from nullspace_balance.model.build import ModelIndex

COM_SHIFT_SCALE_M = 0.1  # a COM shifts by up to link_mass_error_percent % of this per axis


@dataclass(frozen=True, eq=False)
class PlantImperfections:
    """What was applied to one plant, for logs and tests (never given to the controller)."""

    mass_factor: np.ndarray  # (n,) link mass (and inertia) scale
    inertia_factor: np.ndarray  # (n, 3) extra scale of the principal inertias
    com_shift_m: np.ndarray  # (n, 3) in the link frame
    torque_offset_nm: np.ndarray  # (n,) added to the link-side torque sensors
    viscous_nm_s_rad: float
    coulomb_nm: float
    armature_kg_m2: np.ndarray  # (n,) reflected motor inertia (motor side of the sensors)


def apply_imperfections(
    model: mujoco.MjModel, index: ModelIndex, plant: PlantConfig, armature_kg_m2: np.ndarray
) -> PlantImperfections:
    """Perturb `model` in place as `plant` says (nothing for the ideal profile); return what was done.

    Each link's mass is scaled by 1 + e (|e| <= link_mass_error_percent %), its principal inertias by
    the same factor times 1 + e_i, its COM shifted by up to that percentage of COM_SHIFT_SCALE_M per
    axis; friction: `dof_damping` (viscous) and `dof_frictionloss` (Coulomb) on the arm's dofs;
    the motors' reflected inertia as `dof_armature` (the ideal plant is a rigid-body arm without it).
    """
    n = index.n_joints
    if not plant.realistic:
        zeros = np.zeros(n)
        return PlantImperfections(
            np.ones(n), np.ones((n, 3)), np.zeros((n, 3)), zeros, 0.0, 0.0, zeros
        )
    rng = np.random.default_rng(plant.model_error_seed)
    bound = plant.link_mass_error_percent / 100.0
    mass_factor = 1.0 + rng.uniform(-bound, bound, n)
    inertia_factor = 1.0 + rng.uniform(-bound, bound, (n, 3))
    com_shift = rng.uniform(-bound, bound, (n, 3)) * COM_SHIFT_SCALE_M
    offsets = rng.uniform(-plant.torque_sensor_offset_nm, plant.torque_sensor_offset_nm, n)
    for i, body in enumerate(index.arm_bodies):
        model.body_mass[body] *= mass_factor[i]
        model.body_inertia[body] *= mass_factor[i] * inertia_factor[i]
        model.body_ipos[body] += com_shift[i]
    model.dof_damping[index.arm_dof] = plant.joint_friction_viscous_nm_s_rad
    model.dof_frictionloss[index.arm_dof] = plant.joint_friction_coulomb_nm
    model.dof_armature[index.arm_dof] = armature_kg_m2
    mujoco.mj_setConst(model, mujoco.MjData(model))
    return PlantImperfections(
        mass_factor,
        inertia_factor,
        com_shift,
        offsets,
        plant.joint_friction_viscous_nm_s_rad,
        plant.joint_friction_coulomb_nm,
        np.array(armature_kg_m2, dtype=float),
    )


def motor_side_torque_nm(model: mujoco.MjModel, data: mujoco.MjData, dof: np.ndarray) -> np.ndarray:
    """What acts between the motor and the link-side torque sensor in the last step, as applied to
    the joint: friction (viscous `qfrc_damper` plus the frictionloss constraint forces, opposing the
    motion) minus the torque that accelerates the motor's reflected inertia (armature * qacc). The
    sensor reads the motor torque plus this."""
    friction = np.array(data.qfrc_damper[dof]) - model.dof_armature[dof] * data.qacc[dof]
    rows = np.nonzero(data.efc_type[: data.nefc] == mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF)[0]
    if rows.size:
        total = np.zeros(model.nv)
        np.add.at(total, data.efc_id[rows], data.efc_force[rows])
        friction += total[dof]
    return friction


class MotorSideTorque:
    """`motor_side_torque_nm` of one model with preallocated buffers (the plant's 1 kHz loop).

    When the only friction rows are the arm's dof frictionloss rows, one per arm dof in dof order
    and no tendon friction (the model `apply_imperfections` makes), MuJoCo instantiates them as the
    constraint rows [ne, ne + nf) in dof order; then their forces are read as a slice. Otherwise (or
    when a step's rows are not that block) it calls `motor_side_torque_nm`. Both give the same bits:
    `np.add.at` onto zeros is 0.0 + f per dof, which the slice path adds as well.
    """

    def __init__(self, model: mujoco.MjModel, dof: np.ndarray) -> None:
        self._model = model
        self._dof = np.asarray(dof)
        n = self._dof.size
        start = int(self._dof[0]) if n else 0
        self._dof_slice = slice(start, start + n)
        friction_dofs = np.nonzero(model.dof_frictionloss > 0.0)[0]
        tendon_friction = bool(model.ntendon) and bool(np.any(model.tendon_frictionloss > 0.0))
        contiguous = n > 0 and np.array_equal(self._dof, np.arange(start, start + n))
        self._rows = int(friction_dofs.size)
        self._fast = contiguous and not tendon_friction and np.array_equal(friction_dofs, self._dof)
        self._armature = (
            np.array(model.dof_armature[self._dof_slice]) if contiguous else np.zeros(n)
        )
        self._out = np.zeros(n)
        self._tmp = np.zeros(n)
        self._data: mujoco.MjData | None = None
        self._qacc = self._out
        self._damper = self._out

    @property
    def fast(self) -> bool:
        """True when the friction rows are one per arm dof in dof order (read as a slice)."""
        return self._fast

    @property
    def friction_rows(self) -> int:
        """How many dof friction rows the model has (the fast path needs data.nf equal)."""
        return self._rows

    @property
    def dof_slice(self) -> slice:
        """The arm's dofs as a slice (valid when `fast`)."""
        return self._dof_slice

    @property
    def armature(self) -> np.ndarray:
        """The arm dofs' armature [kg m^2] (zeros when the dofs are not contiguous)."""
        return self._armature

    def __call__(self, data: mujoco.MjData) -> np.ndarray:
        """The motor-side torque of the last step (a buffer, overwritten by the next call)."""
        if not self._fast:
            return motor_side_torque_nm(self._model, data, self._dof)
        ne, nf = int(data.ne), int(data.nf)
        if nf != self._rows:
            return motor_side_torque_nm(self._model, data, self._dof)
        out, tmp, dofs = self._out, self._tmp, self._dof_slice
        if data is not self._data:  # views of the fixed-size arrays, taken once per MjData
            self._data = data
            self._qacc = data.qacc[dofs]
            self._damper = data.qfrc_damper[dofs]
        np.multiply(self._armature, self._qacc, out=tmp)
        np.subtract(self._damper, tmp, out=out)
        if nf:
            np.add(data.efc_force[ne : ne + nf], 0.0, out=tmp)  # total[dof] of the add.at
            out += tmp
        return out
