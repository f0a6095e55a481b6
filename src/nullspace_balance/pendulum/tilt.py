"""The rod's inclination between frames (DESIGN.md sec. 13): the inclination sensor is fixed to the
flange and reports the two hinge angles about the flange's x and y axes; the balance controller's
planes (eq. 1-3) are the world's x and y. The flange's yaw (and any small tilt) is whatever the start
configuration gives, so the controller rotates the reading with its kinematics every step.

Angles follow the hinge order of the mount: alpha about x, then beta about the rotated y, so the
rod's axis in the frame they are measured in is (sin b, -sin a cos b, cos a cos b).
"""

from __future__ import annotations

import math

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
    """A reading in flange axes as the angles about the world's x and y axes (NaN stays NaN)."""
    if not (math.isfinite(tilt_flange_rad[0]) and math.isfinite(tilt_flange_rad[1])):
        return np.full(2, np.nan)
    return tilt_from_axis(R_world_flange @ rod_axis(tilt_flange_rad))
