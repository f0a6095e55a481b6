"""Minimal distance between the arm's link geoms and tracked obstacle spheres (paper sec. 3.4, eq. 26-28).

Runs on the controller's own kinematic model (`ArmKinematics.model/data`), never on the simulator: the
tracked obstacle positions are written into that data's mocap bodies, `mj_kinematics` places them, and
`mj_geomDistance` gives the signed distance d and its witness points. The gradient needed by eq. 27-28 is

    dd/dq = n^T J_p(p_robot),  n = unit vector from the obstacle's witness point to the robot's one

(for a sphere obstacle, n is along the line through the sphere center, so any point of the robot body on
that line gives the same row). mj_geomDistance's `fromto` runs from g1 (robot) to g2 (obstacle); in
penetration (d < 0) the two surface points cross over, so n = sign(d) (p_robot - p_obstacle) / |...|
is used, which stays correct even with the obstacle center inside the link. Cost: about 1 us per
geom pair plus one mj_kinematics + mj_comPos; one call with 7 links measured at ~22 us for one
obstacle and ~58 us for three (Python loop over the pairs dominates). `ObstacleDistanceQuery`
resolves the addresses and allocates the buffers once, for the controller's per-step call; with
`kernels="numba"` (`[performance] kernels`) the whole query is one numba kernel calling libmujoco
directly (`ik.distance_kernels`: the same distances and witness points bit for bit, dd/dq to
round-off), ~6 us for one obstacle instead of ~21 us.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from nullspace_balance.devices.base import Device, fresh_value
from nullspace_balance.errors import NullspaceBalanceError
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.kernels import use_numba, warm_up
from nullspace_balance.native import address, function_address, mujoco_c

_MIN_WITNESS_SEPARATION_M = 1e-9


@dataclass(frozen=True)
class ObstacleDistance:
    """Closest approach of the robot to one obstacle (eq. 26's d) and its gradient dd/dq (eq. 27).

    Inactive (`active` False): no robot geom within `distmax_m`; then distance_m = distmax_m, the
    gradient is zero, the robot witness point is NaN and robot_geom = robot_body = -1.
    """

    distance_m: float
    p_world_robot_m: np.ndarray  # (3,) witness point on the robot geom
    p_world_obstacle_m: np.ndarray  # (3,) witness point on the obstacle (its center if inactive)
    robot_geom: int
    robot_body: int
    gradient_1_per_rad: np.ndarray  # (n,) dd/dq
    active: bool = True


def nearest_obstacle_distance(
    kin: ArmKinematics,
    obstacle_positions_world_m: Sequence[np.ndarray],
    robot_geoms: Sequence[int] | np.ndarray | None = None,
    distmax_m: float = 0.15,
) -> list[ObstacleDistance]:
    """One `ObstacleDistance` per tracked obstacle: the minimum over `robot_geoms`.

    `obstacle_positions_world_m[i]` is the center of obstacle mocap i (at most as many as the model
    has); `robot_geoms` defaults to `ModelIndex.arm_geoms` (links 1-7; pass a subset to exclude e.g.
    link 1). The arm configuration is the one of the last `kin.update(q)`. A non-finite position gives
    an inactive result.
    """
    return ObstacleDistanceQuery(kin, robot_geoms, distmax_m)(obstacle_positions_world_m)


class ObstacleDistanceQuery:
    """`nearest_obstacle_distance` for fixed kinematics, robot geoms and distmax, with its
    addresses resolved and its buffers allocated once (the controller's per-step query)."""

    def __init__(
        self,
        kin: ArmKinematics,
        robot_geoms: Sequence[int] | np.ndarray | None = None,
        distmax_m: float = 0.15,
        kernels: str = "python",
    ) -> None:
        ix = kin.index
        self._kin = kin
        geoms = ix.arm_geoms if robot_geoms is None else np.asarray(robot_geoms, dtype=int)
        self._geoms = [int(g) for g in geoms]
        self._obstacle_geoms = [int(g) for g in ix.obstacle_geoms]
        self._obstacle_mocaps = [int(b) for b in ix.obstacle_mocaps]
        self._geom_body = [int(b) for b in kin.model.geom_bodyid]
        self._arm_dof = ix.arm_dof
        self._n_joints = ix.n_joints
        self.distmax_m = distmax_m
        self._fromto = np.zeros(6)
        self._best_fromto = np.zeros(6)
        self._jac_p = np.zeros((3, kin.model.nv))
        # `[performance] kernels`: the whole query in one numba kernel calling libmujoco
        # (`ik.distance_kernels`), or None (the bindings' calls below)
        self._kernel: Any = None
        if use_numba(kernels) and mujoco_c() is not None:
            self._init_kernel()

    def _init_kernel(self) -> None:
        from nullspace_balance.ik import distance_kernels as dk

        kin = self._kin
        m, d = kin.model, kin.data
        mj = mujoco_c()
        geom_distance = function_address("mj_geomDistance")
        jac = function_address("mj_jac")
        if mj is None or geom_distance is None or jac is None:
            return
        header = np.zeros(dk.HEADER_SIZE, dtype=np.int64)
        header[dk.H_MODEL] = address(m)
        header[dk.H_DATA] = address(d)
        header[dk.H_KINEMATICS] = mj.kinematics
        header[dk.H_COM_POS] = mj.com_pos
        header[dk.H_GEOM_DISTANCE] = geom_distance
        header[dk.H_JAC] = jac
        header[dk.H_MOCAP_POS] = d.mocap_pos.ctypes.data
        header[dk.H_GEOM_XPOS] = d.geom_xpos.ctypes.data
        header[dk.H_NMOCAP] = m.nmocap
        header[dk.H_NGEOM] = len(self._geoms)
        header[dk.H_NV] = m.nv
        index = np.array(
            [*self._geoms, *(self._geom_body[g] for g in self._geoms),
             *(int(i) for i in np.asarray(self._arm_dof).reshape(-1)),
             *self._obstacle_geoms, *self._obstacle_mocaps],
            dtype=np.int64,
        )  # fmt: skip
        self._header = header
        self._index = index
        self._scratch = np.zeros(12 + 3 * m.nv)
        k = len(self._obstacle_mocaps)
        self._out = np.zeros((k, dk.OUT_FIXED + self._n_joints))
        self._out_rows = [self._out[: i + 1] for i in range(k)]
        self._kernel = dk.obstacle_distances
        positions = np.zeros((1, 3))
        warm_up(dk.obstacle_distances, header, index, positions, 0.15, self._scratch, self._out)
        # the tracker's samples are read-only (devices/base.py, scenarios): that type too
        positions.setflags(write=False)
        warm_up(dk.obstacle_distances, header, index, positions, 0.15, self._scratch, self._out)

    def __call__(
        self, obstacle_positions_world_m: Sequence[np.ndarray] | np.ndarray
    ) -> list[ObstacleDistance]:
        """The distances at the kinematics' last `update` (see `nearest_obstacle_distance`);
        the positions as a sequence of (3,) or a (k, 3) array (one row per obstacle)."""
        kin = self._kin
        m, d = kin.model, kin.data
        mocaps = self._obstacle_mocaps
        if len(obstacle_positions_world_m) > len(mocaps):
            raise NullspaceBalanceError(
                f"{len(obstacle_positions_world_m)} obstacles given, the model tracks at most "
                f"{len(mocaps)}"
            )
        if self._kernel is not None:
            positions_k = obstacle_positions_world_m
            if not (
                type(positions_k) is np.ndarray
                and positions_k.dtype == np.float64
                and positions_k.ndim == 2
                and positions_k.shape[1] == 3
                and positions_k.flags.c_contiguous
            ):
                positions_k = np.array(
                    [np.asarray(p, dtype=float).reshape(3) for p in obstacle_positions_world_m]
                ).reshape(-1, 3)
            return self._compiled(positions_k)
        positions = [np.asarray(p, dtype=float).reshape(3) for p in obstacle_positions_world_m]
        valid = [math.isfinite(np.vdot(p, p)) or bool(np.all(np.isfinite(p))) for p in positions]
        mocap_pos = d.mocap_pos
        for i, (p, ok) in enumerate(zip(positions, valid, strict=True)):
            if ok:
                mocap_pos[mocaps[i]] = p
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)  # mj_jac needs subtree_com / cdof of this configuration

        distmax_m = self.distmax_m
        fromto, best_fromto, jac_p = self._fromto, self._best_fromto, self._jac_p
        geom_distance = mujoco.mj_geomDistance
        results: list[ObstacleDistance] = []
        for i, (p, ok) in enumerate(zip(positions, valid, strict=True)):
            obstacle_geom = self._obstacle_geoms[i]
            best_d = distmax_m
            best_geom = -1
            if ok:
                for g in self._geoms:
                    dist = geom_distance(m, d, g, obstacle_geom, distmax_m, fromto)
                    if dist < best_d:
                        best_d, best_geom = dist, g
                        best_fromto[:] = fromto
            if best_geom < 0:
                results.append(
                    ObstacleDistance(
                        distance_m=float(distmax_m),
                        p_world_robot_m=np.full(3, np.nan),
                        p_world_obstacle_m=p.copy(),
                        robot_geom=-1,
                        robot_body=-1,
                        gradient_1_per_rad=np.zeros(self._n_joints),
                        active=False,
                    )
                )
                continue
            p_robot = best_fromto[:3].copy()
            p_obstacle = best_fromto[3:].copy()
            separation = p_robot - p_obstacle
            norm = math.sqrt(separation.dot(separation))  # = np.linalg.norm (sqrt of x.x)
            if norm > _MIN_WITNESS_SEPARATION_M:
                n = np.sign(best_d) * separation / norm
            else:  # touching: fall back to the direction from the sphere center
                away = p_robot - d.geom_xpos[obstacle_geom]
                n = away / max(math.sqrt(away.dot(away)), _MIN_WITNESS_SEPARATION_M)
            body = self._geom_body[best_geom]
            mujoco.mj_jac(m, d, jac_p, None, p_robot, body)
            results.append(
                ObstacleDistance(
                    distance_m=float(best_d),
                    p_world_robot_m=p_robot,
                    p_world_obstacle_m=p_obstacle,
                    robot_geom=best_geom,
                    robot_body=body,
                    gradient_1_per_rad=n @ jac_p[:, self._arm_dof],
                )
            )
        return results

    def _compiled(self, positions: np.ndarray) -> list[ObstacleDistance]:
        """`__call__` on the kernel (positions: a float64 C-contiguous (k, 3) array)."""
        k = positions.shape[0]
        if k == 0:
            return []
        out = self._out_rows[k - 1]
        self._kernel(self._header, self._index, positions, self.distmax_m, self._scratch, out)
        results: list[ObstacleDistance] = []
        new = object.__new__
        for row in out:
            values = row.copy()  # one array per result: its parts are views of it
            geom = int(values[7])
            result = new(ObstacleDistance)
            # the frozen dataclass's fields, set without its per-field object.__setattr__
            result.__dict__.update(
                distance_m=float(values[0]),
                p_world_robot_m=values[1:4],
                p_world_obstacle_m=values[4:7],
                robot_geom=geom,
                robot_body=int(values[8]),
                gradient_1_per_rad=values[9:],
                active=geom >= 0,
            )
            results.append(result)
        return results


class MinimumGeomDistance:
    """min over `geoms` of mj_geomDistance(model, data, g, other_geom, distmax) (e.g. the plant's
    true arm-obstacle distance for a log), with `kernels="numba"` in one compiled call to libmujoco
    (the same values); it only reads the data's state."""

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        geoms: Sequence[int] | np.ndarray,
        other_geom: int,
        distmax_m: float,
        kernels: str = "python",
    ) -> None:
        self._model = model  # kept alive: the kernel holds their addresses
        self._data = data
        self._geoms = [int(g) for g in geoms]
        self._other = int(other_geom)
        self.distmax_m = float(distmax_m)
        self._fromto = np.zeros(6)
        self._kernel: Any = None
        fn = function_address("mj_geomDistance") if use_numba(kernels) else None
        if fn is not None and self._geoms:
            from nullspace_balance.ik.distance_kernels import minimum_geom_distance

            self._header = np.array([address(model), address(data), fn], dtype=np.int64)
            self._geom_array = np.array(self._geoms, dtype=np.int64)
            warm_up(minimum_geom_distance, self._header, self._geom_array, 0, 1.0, self._fromto)
            self._kernel = minimum_geom_distance

    def kernel_arguments(self) -> tuple[int, int, int, int, int, tuple[int, ...]] | None:
        """For a kernel that runs this query in its own call (`scenarios.loop_kernels`): the
        addresses of the model, the data, mj_geomDistance and the fromto buffer, the other geom
        and the geoms (in order); None without the compiled query. The caller keeps this object
        alive while it may run."""
        if self._kernel is None:
            return None
        model, data, fn = (int(v) for v in self._header)
        return model, data, fn, self._fromto.ctypes.data, self._other, tuple(self._geoms)

    def __call__(self) -> float:
        """The least signed distance [m] (distmax where nothing is within it)."""
        if self._kernel is not None:
            return float(
                self._kernel(
                    self._header, self._geom_array, self._other, self.distmax_m, self._fromto
                )
            )
        m, d, fromto = self._model, self._data, self._fromto
        geom_distance = mujoco.mj_geomDistance
        return min(
            [geom_distance(m, d, g, self._other, self.distmax_m, fromto) for g in self._geoms]
        )


class TrackedObstacles:
    """`obstacles(t_s)` of an IK step (`SubtaskContext.obstacles`): `query` on the tracker's fresh
    positions, one row per obstacle (None: no tracker, or its data is stale). `IkStepper`'s native
    step stages `positions(t_s)` and runs the query's kernel itself (the same calls)."""

    def __init__(self, query: ObstacleDistanceQuery, timeout_s: float) -> None:
        self.query = query
        self.timeout_s = timeout_s
        self.tracker: Device | None = None

    def positions(self, t_s: float) -> np.ndarray | None:
        """The tracker's fresh positions at `t_s`, or None (no tracker, stale or non-finite)."""
        tracker = self.tracker
        if tracker is None:
            return None
        return fresh_value(tracker, t_s, self.timeout_s)

    def __call__(self, t_s: float) -> tuple[ObstacleDistance, ...] | None:
        positions = self.positions(t_s)
        if positions is None:
            return None
        return tuple(self.query(np.atleast_2d(positions)))
