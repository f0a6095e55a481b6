"""MuJoCo's C functions for the compiled kernels (`[performance] kernels`, issue 10).

The Python bindings cost 0.3-1 us per call around functions that take 1-5 us; a numba kernel that
calls libmujoco itself (the same shared library the bindings loaded, on the same `mjModel*` /
`mjData*`: `MjModel._address`, `MjData._address`) computes the same values without that overhead
and without the Python glue between the calls. This module finds the functions' addresses (ctypes,
no numba); `native.calls` has the numba intrinsics that call them. `mujoco_c()` is None when
libmujoco cannot be found beside the bindings (the kernels then keep the bindings' calls).

MuJoCo's errors (mju_error) are raised by the bindings' handler as C++ exceptions; the functions
called here (kinematics, dynamics, step) only warn (mju_warning) on the states this package
simulates, and the plant checks `data.warning` after each cycle as before.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os
from dataclasses import dataclass

import mujoco

_FUNCTIONS: tuple[str, ...] = (
    "mj_step1",
    "mj_step2",
    "mj_inverse",
    "mj_kinematics",
    "mj_comPos",
    "mj_makeM",
    "mj_comVel",
    "mj_passive",
    "mj_rne",
    "mj_fullM",
    "mj_jacSite",
    "mj_mulM",
    "mj_applyFT",
    "mj_crb",
    "mj_factorM",
)


@dataclass(frozen=True)
class MujocoC:
    """Addresses of libmujoco's functions (ints, passed to the kernels; see `native.calls`)."""

    step1: int  # void mj_step1(const mjModel*, mjData*)
    step2: int  # void mj_step2(const mjModel*, mjData*)
    inverse: int  # void mj_inverse(const mjModel*, mjData*)
    kinematics: int  # void mj_kinematics(const mjModel*, mjData*)
    com_pos: int  # void mj_comPos(const mjModel*, mjData*)
    make_m: int  # void mj_makeM(const mjModel*, mjData*)
    com_vel: int  # void mj_comVel(const mjModel*, mjData*)
    passive: int  # void mj_passive(const mjModel*, mjData*)
    rne: int  # void mj_rne(const mjModel*, mjData*, int flg_acc, mjtNum* result)
    full_m: int  # void mj_fullM(const mjModel*, const mjData*, mjtNum* dst)
    jac_site: int  # void mj_jacSite(const mjModel*, const mjData*, mjtNum*, mjtNum*, int site)
    mul_m: int  # void mj_mulM(const mjModel*, const mjData*, mjtNum* res, const mjtNum* vec)
    apply_ft: int  # void mj_applyFT(m, d, force[3], torque[3], point[3], int body, mjtNum* qfrc)
    crb: int  # void mj_crb(const mjModel*, mjData*)
    factor_m: int  # void mj_factorM(const mjModel*, mjData*)


def libmujoco_path() -> str | None:
    """The libmujoco shared library shipped beside the bindings (None if there is none)."""
    here = os.path.dirname(mujoco.__file__)
    for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll"):
        found = sorted(glob.glob(os.path.join(here, pattern)))
        if found:
            return found[-1]
    return None


@functools.cache
def _library() -> ctypes.CDLL | None:
    path = libmujoco_path()
    if path is None:
        return None
    try:
        return ctypes.CDLL(path)  # the bindings loaded this file: dlopen returns the same library
    except OSError:
        return None


def function_address(name: str) -> int | None:
    """The address of libmujoco's function `name` (e.g. "mj_sensorPos"), None if absent."""
    lib = _library()
    if lib is None:
        return None
    try:
        value = ctypes.cast(getattr(lib, name), ctypes.c_void_p).value
    except AttributeError:
        return None
    return None if value is None else int(value)


@functools.cache
def mujoco_c() -> MujocoC | None:
    """libmujoco's functions (loaded once per process), or None when they cannot be found."""
    addresses = [function_address(name) for name in _FUNCTIONS]
    if any(a is None for a in addresses):
        return None
    return MujocoC(*[a for a in addresses if a is not None])


def address(obj: mujoco.MjModel | mujoco.MjData) -> int:
    """The `mjModel*` / `mjData*` behind a bindings object (valid while `obj` lives)."""
    return int(obj._address)
