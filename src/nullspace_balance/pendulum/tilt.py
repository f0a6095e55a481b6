"""The rod's inclination between frames (DESIGN.md sec. 13): the inclination sensor is fixed to the
flange and reports the two hinge angles about the flange's x and y axes; the balance controller's
planes (eq. 1-3) are the world's x and y. The flange's yaw (and any small tilt) is whatever the start
configuration gives, so the controller rotates the reading with its kinematics every step.

Angles follow the hinge order of the mount: alpha about x, then beta about the rotated y, so the
rod's axis in the frame they are measured in is (sin b, -sin a cos b, cos a cos b).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def rod_axis(tilt_rad: np.ndarray) -> np.ndarray:
    """Unit vector along the rod for the two-hinge angles (alpha, beta) [rad]."""
    a, b = float(tilt_rad[0]), float(tilt_rad[1])
    cb = math.cos(b)
    return np.array([math.sin(b), -math.sin(a) * cb, math.cos(a) * cb])


def tilt_from_axis(axis: np.ndarray) -> np.ndarray:
    """The two-hinge angles (alpha, beta) [rad] of a rod along `axis` (the inverse of `rod_axis`)."""
    x, y, z = float(axis[0]), float(axis[1]), float(axis[2])
    norm = math.sqrt(x * x + y * y + z * z)
    return np.array([math.atan2(-y, z), math.asin(max(-1.0, min(1.0, x / norm)))])


def tilt_in_world(tilt_flange_rad: np.ndarray, R_world_flange: np.ndarray) -> np.ndarray:
    """A reading in flange axes as the angles about the world's x and y axes (NaN stays NaN).

    `tilt_from_axis(R @ rod_axis(tilt))` on Python floats (the hot path: one call per step)."""
    a, b = float(tilt_flange_rad[0]), float(tilt_flange_rad[1])
    if not (math.isfinite(a) and math.isfinite(b)):
        return np.full(2, np.nan)
    if type(R_world_flange) is np.ndarray and R_world_flange.shape == (3, 3):
        return np.array(tilt_in_world_floats(a, b, R_world_flange.ravel().tolist()))
    return tilt_from_axis(np.asarray(R_world_flange, dtype=float) @ rod_axis(np.array([a, b])))


def tilt_in_world_floats(
    a: float, b: float, R_world_flange: Sequence[float]
) -> tuple[float, float]:
    """`tilt_in_world` of a finite reading (a, b) [rad] with the rotation given as its 9 entries,
    row by row (e.g. MuJoCo's `site_xmat` row as a list): (alpha, beta) in world axes [rad]."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R_world_flange
    cb = math.cos(b)
    u0, u1, u2 = math.sin(b), -math.sin(a) * cb, math.cos(a) * cb
    x = r00 * u0 + r01 * u1 + r02 * u2
    y = r10 * u0 + r11 * u1 + r12 * u2
    z = r20 * u0 + r21 * u1 + r22 * u2
    norm = math.sqrt(x * x + y * y + z * z)
    return math.atan2(-y, z), math.asin(max(-1.0, min(1.0, x / norm)))
