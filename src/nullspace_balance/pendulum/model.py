"""Linearised inverted-pendulum model per vertical plane (paper eq. 1-3).

Sign convention (the simulator's, NOT the paper's literal eq. 1)
---------------------------------------------------------------
The rod is mounted on the flange by hinge ``alpha`` about world +x, then hinge ``beta`` about +y.

* Positive ``alpha`` tilts the rod top toward -y.  Accelerating the pivot in +y makes the rod fall
  back toward -y, i.e. ``alpha`` grows:  ``alpha_ddot = (g l m / J) alpha + (l m / J) u_y``
  (coupling sign ``s = +1``).  The paper's eq. 1 has ``-`` here: ``alpha_sim = -alpha_paper``.
* Positive ``beta`` tilts the rod top toward +x.  Accelerating the pivot in +x makes ``beta``
  decrease:  ``beta_ddot = (g l m / J) beta - (l m / J) u_x``  (``s = -1``; the paper's eq. 1 has
  ``+``: ``beta_sim = -beta_paper``).

Both couplings are thus opposite to eq. 1 (the paper's angles are defined the other way round).
Taking the paper's signs literally with the simulator's hinges makes the loop diverge within a few
tenths of a second (DESIGN.md sec. 6).  ``paper_signs=True`` reproduces eq. 1 literally.

State of one plane: ``[angle_rad, rate_rad_s, r - r0 _m, r_dot_m_s]``; input ``u`` is the horizontal
end-effector acceleration [m/s^2] along the plane's world axis (eq. 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nullspace_balance.errors import DesignError
from nullspace_balance.pendulum.validation import positive_finite

__all__ = [
    "PlaneModel",
    "RodParameters",
    "alpha_plane",
    "beta_plane",
]


@dataclass(frozen=True)
class RodParameters:
    """Thin homogeneous rod standing on its end (paper sec. 2.1: mass ``m_p``, length ``2l``).

    ``length_m`` is the full rod length ``2l`` [m], ``mass_kg`` its mass [kg].
    """

    length_m: float
    mass_kg: float
    gravity_m_s2: float = 9.81

    def __post_init__(self) -> None:
        for name in ("length_m", "mass_kg", "gravity_m_s2"):
            object.__setattr__(self, name, positive_finite(name, getattr(self, name)))

    @property
    def com_distance_m(self) -> float:
        """Pivot-to-centre-of-mass distance ``l = length / 2`` [m]."""
        return 0.5 * self.length_m

    @property
    def pivot_inertia_kg_m2(self) -> float:
        """Inertia about the pivot, perpendicular to the rod: ``J = m (2l)^2 / 3`` [kg m^2]."""
        return self.mass_kg * self.length_m**2 / 3.0

    @property
    def gravity_gain_1_s2(self) -> float:
        """``g l m / J`` [1/s^2] of eq. 1 (29.43 for a 0.5 m rod); unstable pole at its root."""
        return self.gravity_m_s2 * self.input_gain_1_m

    @property
    def input_gain_1_m(self) -> float:
        """``l m / J`` [1/m] of eq. 1: angular acceleration per unit pivot acceleration."""
        return self.com_distance_m * self.mass_kg / self.pivot_inertia_kg_m2


@dataclass(frozen=True, eq=False)
class PlaneModel:
    """Continuous linear model of one plane, eq. 3 with coupling sign ``s``.

    ``x_dot = A x + B u`` with ``A = [[0,1,0,0],[g l m/J,0,0,0],[0,0,0,1],[0,0,0,0]]`` and
    ``B = [0, s l m/J, 0, 1]``.  ``axis`` names the world axis of ``u`` and of the position
    (``"y"`` for the alpha plane, ``"x"`` for the beta plane).
    """

    rod: RodParameters
    coupling_sign: float
    axis: str
    angle_name: str

    def __post_init__(self) -> None:
        if self.coupling_sign not in (1.0, -1.0):
            raise DesignError(f"coupling_sign must be +1 or -1, got {self.coupling_sign!r}")
        if self.axis not in ("x", "y"):
            raise DesignError(f"axis must be 'x' or 'y', got {self.axis!r}")
        object.__setattr__(self, "coupling_sign", float(self.coupling_sign))

    @property
    def A(self) -> np.ndarray:
        """State matrix (4, 4) of eq. 3."""
        a = np.zeros((4, 4))
        a[0, 1] = 1.0
        a[1, 0] = self.rod.gravity_gain_1_s2
        a[2, 3] = 1.0
        return a

    @property
    def B(self) -> np.ndarray:
        """Input matrix (4, 1) of eq. 3 (column)."""
        return np.array([[0.0], [self.coupling_sign * self.rod.input_gain_1_m], [0.0], [1.0]])

    @property
    def unstable_pole_rad_s(self) -> float:
        """``sqrt(g l m / J)`` [rad/s]."""
        return math.sqrt(self.rod.gravity_gain_1_s2)


def alpha_plane(rod: RodParameters, *, paper_signs: bool = False) -> PlaneModel:
    """Plane of hinge ``alpha`` (about +x), paired with world y.  ``s = +1`` (``-1`` if paper)."""
    return PlaneModel(
        rod=rod, coupling_sign=-1.0 if paper_signs else 1.0, axis="y", angle_name="alpha"
    )


def beta_plane(rod: RodParameters, *, paper_signs: bool = False) -> PlaneModel:
    """Plane of hinge ``beta`` (about +y), paired with world x.  ``s = -1`` (``+1`` if paper)."""
    return PlaneModel(
        rod=rod, coupling_sign=1.0 if paper_signs else -1.0, axis="x", angle_name="beta"
    )
