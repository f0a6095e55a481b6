# mypy: disable-error-code="attr-defined,call-overload,call-arg,misc"
"""Helpers the compiled control cycle (`sim.kernels.physics_cycle`) calls inside its kernel: ints
and pointers read at addresses, the fused multiply-add, numpy's 3 x 3 matvec as this machine's
BLAS rounds it, the scripted forces' wrenches. Kept apart from `sim.kernels`, whose dispatchers
are all loaded by the plant's warm-up (these only ever run inlined or inside another kernel).
Imported only when the kernels are selected (it imports numba).
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from nullspace_balance.native.calls import void_pointer as pointer


@intrinsic
def fma(typingctx: Any, x: Any, y: Any, z: Any) -> Any:
    """x y + z rounded once (llvm.fma: the hardware's fused multiply-add, else libm's fma)."""
    if not all(t == types.float64 for t in (x, y, z)):
        return None

    def codegen(context: Any, builder: Any, signature: Any, llargs: Any) -> Any:
        double = ir.DoubleType()
        fn_type = ir.FunctionType(double, [double, double, double])
        fn = builder.module.declare_intrinsic("llvm.fma", [double], fn_type)
        return builder.call(fn, llargs)

    return types.float64(x, y, z), codegen


@numba.njit(cache=True, inline="always")
def matvec3_row(m0: float, m1: float, m2: float, p0: float, p1: float, p2: float) -> float:
    """One entry of numpy's (3, 3) @ (3,) on float64 as this machine's BLAS computes it (OpenBLAS'
    dgemv_t for three columns: fma(m2, p2, fma(m0, p0, m1 p1)), added to the zeroed output);
    `matvec3_matches_numpy` checks that before the plant relies on it."""
    return 0.0 + fma(m2, p2, fma(m0, p0, m1 * p1))


@numba.njit(cache=True, inline="always")
def int32_at(address: int) -> int:
    return numba.carray(pointer(address), (1,), numba.int32)[0]


@numba.njit(cache=True, inline="always")
def int64_array(address: int, n: int) -> Any:
    return numba.carray(pointer(address), (n,), numba.int64)


@numba.njit(cache=True)
def total_wrenches(
    forces: np.ndarray,
    outside: np.ndarray,
    xpos: np.ndarray,
    xmat: np.ndarray,
    xipos: np.ndarray,
    out: np.ndarray,
) -> None:
    """`SimulatedRobot._total_wrenches(out=...)`: the outside wrenches plus, per scripted force,
    f and (p_world - xipos) x f at its body's COM (p_world = xpos + xmat @ point, numpy's matvec
    as `matvec3_row`; the moment on floats as np.cross)."""
    for i in range(out.shape[0]):
        out[i] = outside[i]
    for k in range(forces.shape[0]):
        b = int(forces[k, 0])
        f0, f1, f2 = forces[k, 1], forces[k, 2], forces[k, 3]
        p0, p1, p2 = forces[k, 4], forces[k, 5], forces[k, 6]
        m = 9 * b
        w0 = xpos[3 * b] + matvec3_row(xmat[m], xmat[m + 1], xmat[m + 2], p0, p1, p2)
        w1 = xpos[3 * b + 1] + matvec3_row(xmat[m + 3], xmat[m + 4], xmat[m + 5], p0, p1, p2)
        w2 = xpos[3 * b + 2] + matvec3_row(xmat[m + 6], xmat[m + 7], xmat[m + 8], p0, p1, p2)
        r0, r1, r2 = w0 - xipos[3 * b], w1 - xipos[3 * b + 1], w2 - xipos[3 * b + 2]
        row = 6 * b
        out[row] += f0
        out[row + 1] += f1
        out[row + 2] += f2
        out[row + 3] += r1 * f2 - r2 * f1
        out[row + 4] += r2 * f0 - r0 * f2
        out[row + 5] += r0 * f1 - r1 * f0
