"""Compensation of the robot's Cartesian dynamics (paper sec. 2.3, eq. 5-7, fig. 3).

The identified Cartesian position dynamics (eq. 5)::

    G_assumed(s) = 1 / (s^2/w_r^2 + 2 xi_r s/w_r + 1)^2 = 1 / sum_{i=0}^{4} b_i s^i,   b_0 = 1

(the paper writes ``sum_{i=1}``, but the constant term ``b_0 = 1`` is meant: DC gain 1).
Neglecting ``b_3, b_4`` gives eq. 6, ``G_simpler = 1 / (b_2 s^2 + b_1 s + 1)``; its causal
approximate inverse (eq. 7) is::

    G_comp(s) = (b_2 s^2 + b_1 s + 1) / (s^2/w_e^2 + 2 xi_e s/w_e + 1),  w_e = 1.23 w_r, xi_e = xi_r

:class:`CartesianCompensator` runs ``G_comp`` discretely on each axis of a commanded signal.  Use
one instance for the commanded position and another for the commanded velocity: the same
linear time-invariant filter commutes with differentiation, so the filtered velocity is the
derivative of the filtered position.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nullspace_balance.errors import DesignError
from nullspace_balance.pendulum.validation import positive_finite

__all__ = [
    "DEFAULT_OMEGA_RATIO",
    "CartesianCompensator",
    "CompensationResponse",
    "CompensatorSettings",
    "compensator_coefficients",
    "fourth_order_coefficients",
    "frequency_responses",
    "reduced_coefficients",
]

DEFAULT_OMEGA_RATIO = 1.23
"""``w_e / w_r`` of eq. 7 (paper sec. 2.3)."""


def fourth_order_coefficients(
    omega_r_rad_s: float, xi_r: float
) -> tuple[float, float, float, float]:
    """``(b1, b2, b3, b4)`` of eq. 5: ``(s^2/w^2 + 2 xi s/w + 1)^2 = 1 + b1 s + ... + b4 s^4``.

    ``b1 = 4 xi/w``, ``b2 = (4 xi^2 + 2)/w^2``, ``b3 = 4 xi/w^3``, ``b4 = 1/w^4`` (``b0 = 1``).
    """
    w = positive_finite("omega_r_rad_s", omega_r_rad_s)
    xi = positive_finite("xi_r", xi_r)
    return 4.0 * xi / w, (4.0 * xi * xi + 2.0) / w**2, 4.0 * xi / w**3, 1.0 / w**4


def reduced_coefficients(omega_r_rad_s: float, xi_r: float) -> tuple[float, float]:
    """``(b1, b2)`` of eq. 6 (``G_simpler = 1 / (b2 s^2 + b1 s + 1)``)."""
    b1, b2, _, _ = fourth_order_coefficients(omega_r_rad_s, xi_r)
    return b1, b2


@dataclass(frozen=True)
class CompensatorSettings:
    """Parameters of eq. 7: identified ``omega_r_rad_s``, ``xi_r``; ``w_e = omega_ratio w_r``."""

    omega_r_rad_s: float
    xi_r: float
    sample_time_s: float = 0.006
    omega_ratio: float = DEFAULT_OMEGA_RATIO

    def __post_init__(self) -> None:
        for name in ("omega_r_rad_s", "xi_r", "sample_time_s", "omega_ratio"):
            object.__setattr__(self, name, positive_finite(name, getattr(self, name)))
        if self.omega_r_rad_s * self.sample_time_s >= math.pi / 2:
            raise DesignError(
                f"omega_r_rad_s * sample_time_s = {self.omega_r_rad_s * self.sample_time_s:.3g} "
                "must be below pi/2 (identified dynamics far below the Nyquist frequency)"
            )

    @property
    def omega_e_rad_s(self) -> float:
        """``w_e = omega_ratio * w_r`` [rad/s]."""
        return self.omega_ratio * self.omega_r_rad_s

    @property
    def xi_e(self) -> float:
        """``xi_e = xi_r``."""
        return self.xi_r


def compensator_coefficients(
    settings: CompensatorSettings,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(num_s, den_s, num_z, den_z)`` of eq. 7, continuous and discrete (``den_z[0] = 1``).

    Discretisation: bilinear (Tustin) with prewarping at ``w_r``.  Tustin maps the imaginary axis
    onto the unit circle, so this biproper lead filter keeps its phase: at ``T = 6 ms`` and
    1-5 Hz the phase error is below 0.1 deg and the gain error below 0.1 % (exact at ``w_r``).
    ZOH on the state space assumes a staircase input and is off by about 3.5 deg / 7-10 % there.
    """
    b1, b2 = reduced_coefficients(settings.omega_r_rad_s, settings.xi_r)
    we, xe = settings.omega_e_rad_s, settings.xi_e
    num_s = np.array([b2, b1, 1.0])
    den_s = np.array([1.0 / we**2, 2.0 * xe / we, 1.0])
    w0, T = settings.omega_r_rad_s, settings.sample_time_s
    c = w0 / math.tan(0.5 * w0 * T)

    def sub(p: np.ndarray) -> np.ndarray:  # (p2 s^2 + p1 s + p0)(z+1)^2 with s = c (z-1)/(z+1)
        p2, p1, p0 = p
        return np.array(
            [p2 * c * c + p1 * c + p0, 2.0 * (p0 - p2 * c * c), p2 * c * c - p1 * c + p0]
        )

    num_z, den_z = sub(num_s), sub(den_s)
    return num_s, den_s, num_z / den_z[0], den_z / den_z[0]


class CartesianCompensator:
    """Discrete ``G_comp`` (eq. 7) per axis; ``reset(value)`` starts at steady state (no jump).

    ``step(value)`` takes and returns an ``(n_axes,)`` array.  Non-finite input is refused
    (``DesignError``): the filter state would be corrupted for every later sample.
    """

    def __init__(self, settings: CompensatorSettings, n_axes: int = 2) -> None:
        if not isinstance(settings, CompensatorSettings):
            raise DesignError(
                f"settings must be a CompensatorSettings, got {type(settings).__name__}"
            )
        if int(n_axes) != n_axes or n_axes < 1:
            raise DesignError(f"n_axes must be a positive integer, got {n_axes!r}")
        self._settings = settings
        self._n = int(n_axes)
        _, _, self._b, self._a = compensator_coefficients(settings)
        # the coefficients as Python floats (the hot path runs on floats: the same IEEE operations)
        self._bf = tuple(float(v) for v in self._b)
        self._af = tuple(float(v) for v in self._a)
        # direct form II transposed states per axis, as Python floats
        self._z0 = [0.0] * self._n
        self._z1 = [0.0] * self._n
        self._initialized = False

    @property
    def settings(self) -> CompensatorSettings:
        """The filter parameters."""
        return self._settings

    def _vector(self, value: np.ndarray | float) -> np.ndarray:
        if (
            type(value) is np.ndarray
            and value.dtype == np.float64
            and value.shape == (self._n,)
            and math.isfinite(np.vdot(value, value))
        ):
            return value  # what the conversion and checks below would give (it is only read)
        v = np.asarray(value, dtype=float).reshape(-1)
        if v.shape == (1,) and self._n > 1:
            v = np.full(self._n, v[0])
        if v.shape != (self._n,):
            raise DesignError(f"value must have shape ({self._n},), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise DesignError(f"value must be finite, got {v!r}")
        return v

    def reset(self, initial_value: np.ndarray | float) -> None:
        """Put the filter at steady state for a constant input ``initial_value`` (output equal)."""
        u0 = self._vector(initial_value).tolist()
        b, a = self._bf, self._af
        self._z1 = [(b[2] - a[2]) * u for u in u0]
        self._z0 = [(b[1] - a[1]) * u + z1 for u, z1 in zip(u0, self._z1, strict=True)]
        self._initialized = True

    def step_pair(self, x0: float, x1: float) -> tuple[float, float] | None:
        """:meth:`step` of a two-channel filter on the floats (the same operations); None, with
        nothing changed, when it is not a started two-channel filter or a value is not finite
        (:meth:`step` then decides)."""
        if self._n != 2 or not self._initialized or not (math.isfinite(x0) and math.isfinite(x1)):
            return None
        b0, b1, b2 = self._bf[0], self._bf[1], self._bf[2]
        a1, a2 = self._af[1], self._af[2]
        z0, z1 = self._z0, self._z1
        y0 = b0 * x0 + z0[0]
        z0[0] = b1 * x0 - a1 * y0 + z1[0]
        z1[0] = b2 * x0 - a2 * y0
        y1 = b0 * x1 + z0[1]
        z0[1] = b1 * x1 - a1 * y1 + z1[1]
        z1[1] = b2 * x1 - a2 * y1
        return y0, y1

    def step(self, value: np.ndarray | float) -> np.ndarray:
        """Filter one sample; the first call without :meth:`reset` resets at ``value``."""
        u = self._vector(value)
        if not self._initialized:
            self.reset(u)
        b0, b1, b2 = self._bf[0], self._bf[1], self._bf[2]
        a1, a2 = self._af[1], self._af[2]
        z0, z1 = self._z0, self._z1
        y = []
        for i, x in enumerate(u.tolist()):
            yi = b0 * x + z0[i]
            z0[i] = b1 * x - a1 * yi + z1[i]
            z1[i] = b2 * x - a2 * yi
            y.append(yi)
        return np.array(y)


@dataclass(frozen=True, eq=False)
class CompensationResponse:
    """Complex frequency responses for fig. 3 at ``freqs_hz``; ``compensated_discrete`` is the
    discrete ``G_comp`` (at ``sample_time_s``) times ``G_assumed``."""

    freqs_hz: np.ndarray
    assumed: np.ndarray
    simpler: np.ndarray
    compensate: np.ndarray
    compensated: np.ndarray
    compensated_discrete: np.ndarray


def frequency_responses(
    freqs_hz: np.ndarray, settings: CompensatorSettings
) -> CompensationResponse:
    """Evaluate ``G_assumed`` (eq. 5), ``G_simpler`` (6), ``G_comp`` (7), ``G_assumed G_comp``."""
    f = np.asarray(freqs_hz, dtype=float).reshape(-1)
    if f.size == 0 or not np.all(np.isfinite(f)) or np.any(f < 0.0):
        raise DesignError("freqs_hz must be a non-empty array of finite, non-negative frequencies")
    s = 2j * np.pi * f
    w, xi = settings.omega_r_rad_s, settings.xi_r
    b1, b2 = reduced_coefficients(w, xi)
    assumed = 1.0 / (s * s / w**2 + 2.0 * xi * s / w + 1.0) ** 2
    simpler = 1.0 / (b2 * s * s + b1 * s + 1.0)
    num_s, den_s, num_z, den_z = compensator_coefficients(settings)
    comp = np.polyval(num_s, s) / np.polyval(den_s, s)
    zinv = np.exp(-s * settings.sample_time_s)
    comp_d = np.polyval(num_z[::-1], zinv) / np.polyval(den_z[::-1], zinv)
    return CompensationResponse(
        freqs_hz=f,
        assumed=assumed,
        simpler=simpler,
        compensate=comp,
        compensated=assumed * comp,
        compensated_discrete=assumed * comp_d,
    )
