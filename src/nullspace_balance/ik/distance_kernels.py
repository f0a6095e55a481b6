# mypy: disable-error-code="attr-defined,call-overload,call-arg"
"""numba kernel of `ObstacleDistanceQuery` (`[performance] kernels`): the whole query in one call.

`obstacle_distances` places the tracked spheres (mocap), runs mj_kinematics + mj_comPos, the
mj_geomDistance minimum over the robot geoms per obstacle and mj_jac at the robot's witness point,
calling libmujoco directly (`nullspace_balance.native`) on the query's `mjModel*` / `mjData*`: the
same calls in the same order as the Python path, so the distances, witness points and bodies are
bit for bit those of the bindings; the normal and dd/dq = n^T J_p do the numpy path's arithmetic
element by element (equal to round-off: numpy's 3-vector dot products may sum in another order).
Imported only when the kernels are selected (it imports numba).
"""

from __future__ import annotations

import math

import numpy as np

from nullspace_balance.kernels import jit
from nullspace_balance.native.calls import c_call, c_call_double, float_matrix

MIN_WITNESS_SEPARATION_M = 1e-9  # = distance._MIN_WITNESS_SEPARATION_M

# layout of the query's int64 header (`ObstacleDistanceQuery._header`)
H_MODEL, H_DATA, H_KINEMATICS, H_COM_POS, H_GEOM_DISTANCE, H_JAC = 0, 1, 2, 3, 4, 5
H_MOCAP_POS, H_GEOM_XPOS, H_NMOCAP, H_NGEOM, H_NV = 6, 7, 8, 9, 10
HEADER_SIZE = 11
# columns of the output rows: distance, p_robot (3), p_obstacle (3), geom, body, then dd/dq (n)
OUT_FIXED = 9


@jit
def obstacle_distances(
    header: np.ndarray,
    index: np.ndarray,
    positions: np.ndarray,
    distmax_m: float,
    scratch: np.ndarray,
    out: np.ndarray,
) -> None:
    """`ObstacleDistanceQuery.__call__`'s values for the k rows of `positions` into out (k, 9 + n);
    `index` = [robot geoms (G), their bodies (G), arm dofs (n), obstacle geoms, obstacle mocaps];
    scratch: fromto (6), best fromto (6), then J_p (3, nv). An inactive obstacle (non-finite
    position or no geom within distmax): distance = distmax, geom = body = -1, gradient 0."""
    m = header[H_MODEL]
    d = header[H_DATA]
    n_geoms = header[H_NGEOM]
    nv = header[H_NV]
    k = positions.shape[0]
    n = out.shape[1] - OUT_FIXED
    n_obstacles = (index.shape[0] - 2 * n_geoms - n) // 2
    o_dof = 2 * n_geoms
    o_ogeom = o_dof + n
    o_mocap = o_ogeom + n_obstacles
    mocap_pos = float_matrix(header[H_MOCAP_POS], header[H_NMOCAP], 3)
    geom_xpos_address = header[H_GEOM_XPOS]
    valid = np.empty(k, dtype=np.bool_)
    for i in range(k):
        ok = True
        for j in range(3):
            if not math.isfinite(positions[i, j]):
                ok = False
        valid[i] = ok
        if ok:
            row = index[o_mocap + i]
            for j in range(3):
                mocap_pos[row, j] = positions[i, j]
    c_call(header[H_KINEMATICS], (m, d))
    c_call(header[H_COM_POS], (m, d))  # mj_jac needs subtree_com / cdof of this configuration
    fromto = scratch[0:6]
    best = scratch[6:12]
    jac_p = scratch[12 : 12 + 3 * nv]
    gd = header[H_GEOM_DISTANCE]
    for i in range(k):
        obstacle_geom = index[o_ogeom + i]
        best_d = distmax_m
        best_geom = -1
        if valid[i]:
            for gi in range(n_geoms):
                g = index[gi]
                dist: float = c_call_double(
                    gd, (m, d, np.int32(g), np.int32(obstacle_geom), distmax_m, fromto.ctypes.data)
                )
                if dist < best_d:
                    best_d = dist
                    best_geom = g
                    best[:] = fromto
        row = out[i]
        if best_geom < 0:
            row[0] = distmax_m
            for j in range(3):
                row[1 + j] = math.nan
                row[4 + j] = positions[i, j]
            row[7] = -1.0
            row[8] = -1.0
            row[OUT_FIXED:] = 0.0
            continue
        row[0] = best_d
        for j in range(3):
            row[1 + j] = best[j]
            row[4 + j] = best[3 + j]
        s0 = best[0] - best[3]
        s1 = best[1] - best[4]
        s2 = best[2] - best[5]
        norm = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
        if norm > MIN_WITNESS_SEPARATION_M:
            sign = 1.0 if best_d > 0.0 else (-1.0 if best_d < 0.0 else 0.0)  # np.sign
            n0 = sign * s0 / norm
            n1 = sign * s1 / norm
            n2 = sign * s2 / norm
        else:  # touching: fall back to the direction from the sphere center
            center = float_matrix(geom_xpos_address + 24 * obstacle_geom, 1, 3)
            a0 = best[0] - center[0, 0]
            a1 = best[1] - center[0, 1]
            a2 = best[2] - center[0, 2]
            scale = max(math.sqrt(a0 * a0 + a1 * a1 + a2 * a2), MIN_WITNESS_SEPARATION_M)
            n0 = a0 / scale
            n1 = a1 / scale
            n2 = a2 / scale
        body = index[n_geoms + _geom_position(index, n_geoms, best_geom)]
        row[7] = best_geom
        row[8] = body
        # the witness point on the robot: best[0:3] (a contiguous view mj_jac reads)
        c_call(header[H_JAC], (m, d, jac_p.ctypes.data, np.int64(0), best.ctypes.data,
                               np.int32(body)))  # fmt: skip
        for c in range(n):
            col = index[o_dof + c]
            row[OUT_FIXED + c] = n0 * jac_p[col] + n1 * jac_p[nv + col] + n2 * jac_p[2 * nv + col]


@jit
def _geom_position(index: np.ndarray, n_geoms: int, geom: int) -> int:
    """Where `geom` is among the query's robot geoms (the first n_geoms entries of index)."""
    for i in range(n_geoms):
        if index[i] == geom:
            return i
    return -1


@jit
def minimum_geom_distance(
    header: np.ndarray, geoms: np.ndarray, other: int, distmax_m: float, fromto: np.ndarray
) -> float:
    """min over `geoms` of mj_geomDistance(m, d, g, other, distmax, fromto), in their order (the
    first of equal values, as Python's min); header = [mjModel*, mjData*, mj_geomDistance]."""
    m = header[0]
    d = header[1]
    fn = header[2]
    best = math.inf
    for i in range(geoms.shape[0]):
        dist: float = c_call_double(
            fn, (m, d, np.int32(geoms[i]), np.int32(other), distmax_m, fromto.ctypes.data)
        )
        if i == 0 or dist < best:
            best = dist
    return best
