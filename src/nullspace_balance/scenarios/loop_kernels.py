# mypy: disable-error-code="call-arg"
"""numba kernel of the closed loop's per-step truth signals (`[performance] kernels`): what
`scenarios.closed_loop`'s numpy path computes from the plant's truth views and writes into its
`LogRow`, in one call on the addresses of one int64 pack (the views live in the plant's MjData,
which outlives the loop).

The numpy path's operations in the same order on the same floats (`math.sqrt` / `atan2` / `asin`
/ `acos` are libm's, the products and sums IEEE's): bit for bit the same values. The rotation
error's matrix product stays numpy's (BLAS) in the caller; its trace is taken here.
The geom distance (a scenario's true obstacle distance) by the same
mj_geomDistance calls as `MinimumGeomDistance`'s kernel. `rotate_rows`: the scripted
interactions' plane-to-world rotations of a whole run at once, as
numpy's matvec rounds them here. Imported only when the kernels are selected (it imports numba).
"""

from __future__ import annotations

import math

import numpy as np

from nullspace_balance.kernels import jit
from nullspace_balance.native import calls  # (a module: its helpers are no kernels here)
from nullspace_balance.sim import cycle_parts as parts

# `truth_into_row`'s int64 pack (`closed_loop._CompiledRowWriter`): addresses, then row offsets
T_VALUES, T_ROD, T_FLANGE, T_ELBOW, T_Q, T_ROT_ERR, T_SETTINGS = range(7)
T_WIDTH, T_N, T_I_T, T_I_TILT, T_I_FLANGE, T_I_ORI, T_I_HEIGHT, T_I_Q = range(7, 15)
T_I_MODE, T_I_STEP_US, T_I_ELBOW, T_I_STOPPED, T_ROD_STRIDE = range(15, 20)
# the geom distance of the row (`ik.distance.MinimumGeomDistance.kernel_arguments`): model, data,
# mj_geomDistance, fromto buffer, the other geom, the row offset, the geom count (0: none), then
# the geoms from T_D_GEOMS on
T_D_MODEL, T_D_DATA, T_D_FN, T_D_FROMTO, T_D_OTHER, T_I_DISTANCE, T_D_COUNT = range(20, 27)
T_D_GEOMS = 27
TRUTH_PACK_SIZE = 27  # without geoms
# its float64 settings (the pack's T_SETTINGS): the flange's start height, the fall threshold
F_Z0, F_FALL_RAD, F_DEG_PER_RAD = range(3)
SETTINGS_SIZE = 3


@jit
def truth_into_row(
    pack: np.ndarray,
    t_s: float,
    mode_code: float,
    step_time_us: float,
    stopped: float,
    distmax_m: float,
) -> bool:
    """The row's truth signals and scalars, as `closed_loop._RowWriter.write` computes them:
    t; the rod's tilt from its axis (`pendulum.tilt.tilt_from_axis`: alpha = atan2(-y, z), beta =
    asin(clip(x / |axis|))) in degrees; the flange position; the orientation error acos(clip((tr(R0
    R^T) - 1) / 2)) in degrees from the product the caller wrote; the height change; the joint
    positions; the IK mode code; the step time; the elbow position; the stop flag; with geoms in
    the pack, their least mj_geomDistance to the other geom within `distmax_m`
    (`ik.distance_kernels.minimum_geom_distance`'s calls, the first of equal values). Returns
    whether |alpha| or |beta| exceeds the fall threshold."""
    width, n = pack[T_WIDTH], pack[T_N]
    values = calls.float_array(pack[T_VALUES], width)
    settings = calls.float_array(pack[T_SETTINGS], SETTINGS_SIZE)
    deg = settings[F_DEG_PER_RAD]
    stride = pack[T_ROD_STRIDE]
    rod = calls.float_array(pack[T_ROD], 2 * stride + 1)
    x, y, z = rod[0], rod[stride], rod[2 * stride]
    norm = math.sqrt(x * x + y * y + z * z)
    ratio = x / norm
    # max(-1.0, min(1.0, ratio)) as Python's min / max pick
    clipped = ratio if ratio < 1.0 else 1.0
    clipped = clipped if clipped > -1.0 else -1.0
    alpha, beta = math.atan2(-y, z), math.asin(clipped)
    rot = calls.float_array(pack[T_ROT_ERR], 9)
    trace = rot[0] + rot[4] + rot[8]
    cosine = (trace - 1.0) / 2.0
    cosine = cosine if cosine < 1.0 else 1.0
    cosine = cosine if cosine > -1.0 else -1.0
    angle = math.acos(cosine)
    flange = calls.float_array(pack[T_FLANGE], 3)
    elbow = calls.float_array(pack[T_ELBOW], 3)
    q = calls.float_array(pack[T_Q], n)
    values[pack[T_I_T]] = t_s
    i_tilt = pack[T_I_TILT]
    values[i_tilt] = alpha * deg
    values[i_tilt + 1] = beta * deg
    i_flange, i_elbow, i_q = pack[T_I_FLANGE], pack[T_I_ELBOW], pack[T_I_Q]
    for i in range(3):
        values[i_flange + i] = flange[i]
        values[i_elbow + i] = elbow[i]
    values[pack[T_I_ORI]] = angle * deg
    values[pack[T_I_HEIGHT]] = flange[2] - settings[F_Z0]
    for i in range(n):
        values[i_q + i] = q[i]
    values[pack[T_I_MODE]] = mode_code
    values[pack[T_I_STEP_US]] = step_time_us
    values[pack[T_I_STOPPED]] = stopped
    count = pack[T_D_COUNT]
    if count > 0:
        m, d, fn, fromto = pack[T_D_MODEL], pack[T_D_DATA], pack[T_D_FN], pack[T_D_FROMTO]
        other = np.int32(pack[T_D_OTHER])
        best = math.inf
        for i in range(count):
            dist: float = calls.c_call_double(
                fn, (m, d, np.int32(pack[T_D_GEOMS + i]), other, distmax_m, fromto)
            )
            if i == 0 or dist < best:
                best = dist
        values[pack[T_I_DISTANCE]] = best
    fall = settings[F_FALL_RAD]
    return abs(alpha) > fall or abs(beta) > fall


@jit
def rotate_rows(rotation: np.ndarray, vectors: np.ndarray, out: np.ndarray) -> None:
    """out[k] = rotation (3 x 3) @ vectors[k], each entry as numpy's (3, 3) @ (3,) rounds it here
    (`sim.cycle_parts.matvec3_row`; the caller checks `sim.kernels.matvec3_matches_numpy`)."""
    for k in range(vectors.shape[0]):
        v0, v1, v2 = vectors[k, 0], vectors[k, 1], vectors[k, 2]
        for i in range(3):
            out[k, i] = parts.matvec3_row(
                rotation[i, 0], rotation[i, 1], rotation[i, 2], v0, v1, v2
            )
