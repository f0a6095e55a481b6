"""Forward kinematics and Jacobians of the arm (eq. 8-10) on the controller's own model instance.

The controller owns a separate `MjData` of the nominal model and writes only measured joint angles into
it, so it never touches the simulator's state: the same code runs against a real robot.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from nullspace_balance.model.build import ModelIndex


@dataclass(frozen=True, eq=False)
class FramePose:
    """Pose of a frame in the world: position [m] and rotation matrix."""

    p_world_m: np.ndarray  # (3,)
    R_world: np.ndarray  # (3, 3)


class ArmKinematics:
    """FK and world-frame Jacobians [linear; angular] (6 x n) of the arm's sites and points.

    The flange pose and Jacobian are computed at most once per `update` and shared by every caller
    of that configuration (the main task and the height-hold subtask, eq. 21-22): `flange` and
    `flange_jacobian` return read-only arrays that stay valid (unchanged) after later updates.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.index = ModelIndex.of(model)
        # [J_p; J_r] in one buffer: MuJoCo writes its two (contiguous) row blocks, the arm's
        # columns leave it in one copy
        self._jac = np.zeros((6, model.nv))
        self._jp = self._jac[:3]
        self._jr = self._jac[3:]
        self.q_rad = np.full(self.index.n_joints, np.nan)
        # contiguous addresses (the usual case) index as slices: a view instead of a gather
        self._qpos_index = _as_slice(self.index.arm_qpos)
        self._dof_index = _as_slice(self.index.arm_dof)
        self._flange_pose: FramePose | None = None
        self._flange_jacobian: np.ndarray | None = None
        # `use_native`: (ik.kernels.kinematics_update, its int64 workspace), or None
        self._native: tuple[Any, np.ndarray] | None = None
        self._q_shape = (self.index.n_joints,)

    def use_native(self) -> bool:
        """Run `update`'s MuJoCo calls in a numba kernel that calls libmujoco directly
        (`native.mujoco_c()`: the same functions on the same data, bit for bit; numba must be
        importable). False, and the bindings stay, where libmujoco's functions cannot be found
        or the arm's qpos addresses are not one ascending run."""
        if self._native is not None:
            return True
        from nullspace_balance import native

        mj = native.mujoco_c()
        if mj is None or not isinstance(self._qpos_index, slice):
            return False
        from nullspace_balance.ik import kernels
        from nullspace_balance.kernels import warm_up

        iw = np.zeros(kernels.IW_SIZE, dtype=np.int64)
        self.native_workspace(iw)
        warm_up(kernels.kinematics_update, np.zeros(self.index.n_joints), iw)
        self._native = (kernels.kinematics_update, iw)
        return True

    def native_workspace(self, iw: np.ndarray) -> None:
        """Write this instance's entries of an `ik.kernels` int workspace (IW_MODEL to IW_JAC,
        IW_SITE_XPOS, IW_SITE_XMAT: addresses valid while this instance lives)."""
        from nullspace_balance import native
        from nullspace_balance.ik import kernels as k

        mj = native.mujoco_c()
        assert mj is not None and isinstance(self._qpos_index, slice)
        d = self.data
        site = self.index.flange_site
        iw[k.IW_MODEL] = native.address(self.model)
        iw[k.IW_DATA] = native.address(d)
        iw[k.IW_FN_KINEMATICS] = mj.kinematics
        iw[k.IW_FN_COM_POS] = mj.com_pos
        iw[k.IW_FN_JAC_SITE] = mj.jac_site
        iw[k.IW_QPOS] = d.qpos.ctypes.data + 8 * int(self._qpos_index.start)
        iw[k.IW_N] = self.index.n_joints
        iw[k.IW_SITE] = site
        iw[k.IW_NV] = self.model.nv
        iw[k.IW_DOF] = self._dof_index.start if isinstance(self._dof_index, slice) else -1
        iw[k.IW_JAC] = self._jac.ctypes.data
        iw[k.IW_SITE_XPOS] = d.site_xpos.ctypes.data + 8 * 3 * site
        iw[k.IW_SITE_XMAT] = d.site_xmat.ctypes.data + 8 * 9 * site

    def update(self, q_rad: np.ndarray) -> None:
        """Set the arm joints (pendulum hinges stay upright) and compute kinematics."""
        q = np.array(q_rad, dtype=float)
        self.q_rad = q
        native = self._native
        if native is not None and q.shape == self._q_shape:
            native[0](q, native[1])  # the same calls, without the bindings' overhead
        else:
            self.data.qpos[self._qpos_index] = q
            mujoco.mj_kinematics(self.model, self.data)
            mujoco.mj_comPos(self.model, self.data)
        self._flange_pose = None
        self._flange_jacobian = None

    def updated_natively(self, q_copy: np.ndarray) -> None:
        """Record an update that a kernel did on `data` (`ik.kernels.native_rows`): q_copy is
        this update's own copy of q."""
        self.q_rad = q_copy
        self._flange_pose = None
        self._flange_jacobian = None

    def site_pose(self, site_id: int) -> FramePose:
        """World pose of a site at the last `update`."""
        d = self.data
        return FramePose(d.site_xpos[site_id].copy(), d.site_xmat[site_id].reshape(3, 3).copy())

    def site_jacobian(self, site_id: int) -> np.ndarray:
        """(6, n) world-frame Jacobian [J_p; J_r] of a site (eq. 10, geometric)."""
        mujoco.mj_jacSite(self.model, self.data, self._jp, self._jr, site_id)
        return self._stack_arm_columns()

    def body_jacobian(self, body_id: int) -> np.ndarray:
        """(6, n) world-frame Jacobian [J_p; J_r] of a body frame's origin (eq. 23's J_m)."""
        mujoco.mj_jacBody(self.model, self.data, self._jp, self._jr, body_id)
        return self._stack_arm_columns()

    def _stack_arm_columns(self) -> np.ndarray:
        """[J_p; J_r] restricted to the arm's dofs, as a new (6, n) array."""
        dof = self._dof_index
        if isinstance(dof, slice):
            return self._jac[:, dof].copy()  # C-contiguous
        return self._jac[:, dof]  # a gather: a new array

    def point_jacobian(self, p_world_m: np.ndarray, body_id: int) -> np.ndarray:
        """(3, n) translational Jacobian of a world point rigidly attached to `body_id`."""
        mujoco.mj_jac(self.model, self.data, self._jp, None, p_world_m, body_id)
        return self._jp[:, self._dof_index].copy()

    @property
    def flange(self) -> FramePose:
        """Pose of the flange site (the pendulum pivot); read-only arrays, computed once per
        `update`."""
        pose = self._flange_pose
        if pose is None:
            pose = self.site_pose(self.index.flange_site)
            pose.p_world_m.setflags(write=False)
            pose.R_world.setflags(write=False)
            self._flange_pose = pose
        return pose

    def flange_jacobian(self) -> np.ndarray:
        """(6, n) Jacobian of the flange site; read-only, computed once per `update`."""
        J = self._flange_jacobian
        if J is None:
            J = self.site_jacobian(self.index.flange_site)
            J.setflags(write=False)
            self._flange_jacobian = J
        return J


def _as_slice(index: np.ndarray) -> slice | np.ndarray:
    """`index` as an equivalent slice if it is a contiguous ascending run, else unchanged."""
    start = int(index[0]) if index.size else 0
    if index.size and np.array_equal(index, np.arange(start, start + index.size)):
        return slice(start, start + index.size)
    return index
