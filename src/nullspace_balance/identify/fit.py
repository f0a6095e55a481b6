"""Fit the identified Cartesian dynamics of paper eq. 5 to a measured frequency response.

Model (sec. 2.3), optionally with a pure delay ``tau`` (``fit_delay=True``; ``delay_s = 0``
otherwise)::

    H(jw) = exp(-j w tau) / ((jw)^2/w_r^2 + 2 xi_r jw/w_r + 1)^2

Residual: relative complex error ``H_model / H_measured - 1`` at every frequency (real and
imaginary parts), so that small high-frequency gains weigh as much as low-frequency ones and the
measured phase may be given wrapped or unwrapped.  Initial guess: the best point of a log grid
in ``(w_r, xi_r)`` plus the -180 deg phase crossing (``|H(j w_r)| = 1/(2 xi_r)^2``); refined by
``scipy.optimize.least_squares`` with positive bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from nullspace_balance.errors import DesignError

__all__ = ["IdentifiedDynamics", "fit_second_order_squared", "second_order_squared_response"]

_XI_BOUNDS = (1e-3, 10.0)
_DELAY_MAX_S = 1.0


@dataclass(frozen=True)
class IdentifiedDynamics:
    """Result of :func:`fit_second_order_squared`.

    ``rms_residual``: RMS of ``|H_model / H_measured - 1|`` over the data (0 for a perfect fit).
    """

    omega_r_rad_s: float
    xi_r: float
    rms_residual: float
    delay_s: float = 0.0

    @property
    def frequency_r_hz(self) -> float:
        """``w_r / (2 pi)`` [Hz]."""
        return self.omega_r_rad_s / (2.0 * math.pi)


def second_order_squared_response(
    freqs_hz: np.ndarray, omega_r_rad_s: float, xi_r: float, delay_s: float = 0.0
) -> np.ndarray:
    """Complex ``H(j 2 pi f)`` of eq. 5 times ``exp(-j w delay_s)``."""
    s = 2j * np.pi * np.asarray(freqs_hz, dtype=float)
    return (
        np.exp(-s * delay_s)
        / (s * s / omega_r_rad_s**2 + 2.0 * xi_r * s / omega_r_rad_s + 1.0) ** 2
    )


def _phase_crossing_guess(
    f: np.ndarray, gain: np.ndarray, phase: np.ndarray
) -> tuple[float, float] | None:
    ph = np.unwrap(phase)
    ph = ph - 2.0 * np.pi * np.round(ph[0] / (2.0 * np.pi))  # lowest frequency near 0 phase
    idx = np.nonzero((ph[:-1] > -np.pi) & (ph[1:] <= -np.pi))[0]
    if idx.size == 0:
        return None
    i = int(idx[0])
    t = (-np.pi - ph[i]) / (ph[i + 1] - ph[i])
    f_c = f[i] + t * (f[i + 1] - f[i])
    g_c = gain[i] + t * (gain[i + 1] - gain[i])
    xi = 0.5 / math.sqrt(max(g_c, 1e-12))
    return 2.0 * math.pi * f_c, float(np.clip(xi, *_XI_BOUNDS))


def fit_second_order_squared(
    freqs_hz: np.ndarray,
    gain_ratio: np.ndarray,
    phase_rad: np.ndarray,
    *,
    fit_delay: bool = False,
) -> IdentifiedDynamics:
    """Fit ``w_r``, ``xi_r`` (and ``delay_s`` if ``fit_delay``) of eq. 5 to ``gain * exp(j phase)``.

    ``freqs_hz``: positive, distinct; ``gain_ratio``: |actual / commanded| > 0; ``phase_rad``:
    phase of actual relative to commanded (negative = lag).  Refuses bad data (``DesignError``).
    """
    f = np.asarray(freqs_hz, dtype=float).reshape(-1)
    g = np.asarray(gain_ratio, dtype=float).reshape(-1)
    p = np.asarray(phase_rad, dtype=float).reshape(-1)
    if not (f.shape == g.shape == p.shape):
        raise DesignError(
            f"freqs_hz, gain_ratio, phase_rad must have equal length, got {f.size}, {g.size}, "
            f"{p.size}"
        )
    n_par = 3 if fit_delay else 2
    if f.size < n_par + 1:
        raise DesignError(f"need at least {n_par + 1} frequency points, got {f.size}")
    for name, arr in (("freqs_hz", f), ("gain_ratio", g), ("phase_rad", p)):
        if not np.all(np.isfinite(arr)):
            raise DesignError(f"{name} must contain only finite values")
    if np.any(f <= 0.0) or np.unique(f).size != f.size:
        raise DesignError("freqs_hz must be positive and distinct")
    if np.any(g <= 0.0):
        raise DesignError("gain_ratio must be positive")
    order = np.argsort(f)
    f, g, p = f[order], g[order], p[order]
    h_meas = g * np.exp(1j * p)

    def residual(theta: np.ndarray) -> np.ndarray:
        tau = theta[2] if fit_delay else 0.0
        r = second_order_squared_response(f, theta[0], theta[1], tau) / h_meas - 1.0
        return np.concatenate([r.real, r.imag])

    def cost(w: float, xi: float) -> float:
        r = second_order_squared_response(f, w, xi) / h_meas - 1.0
        return float(np.sum(np.abs(r) ** 2))

    w_grid = 2.0 * np.pi * np.geomspace(f[0] / 3.0, f[-1] * 3.0, 60)
    xi_grid = np.geomspace(0.05, 3.0, 30)
    candidates = [(cost(w, xi), w, xi) for w in w_grid for xi in xi_grid]
    guess = _phase_crossing_guess(f, g, p)
    if guess is not None:
        candidates.append((cost(*guess), guess[0], guess[1]))
    _, w0, xi0 = min(candidates)
    x0 = [w0, xi0] + ([0.0] if fit_delay else [])
    lower = [1e-6, _XI_BOUNDS[0]] + ([0.0] if fit_delay else [])
    upper = [np.inf, _XI_BOUNDS[1]] + ([_DELAY_MAX_S] if fit_delay else [])
    sol = scipy.optimize.least_squares(
        residual, x0, bounds=(lower, upper), x_scale=np.array(x0) + 1e-3, xtol=1e-12, ftol=1e-12
    )
    if not sol.success or not np.all(np.isfinite(sol.x)):
        raise DesignError(f"fit of eq. 5 did not converge: {sol.message}")
    r = residual(sol.x)
    rms = float(np.sqrt(np.mean(r[: f.size] ** 2 + r[f.size :] ** 2)))
    return IdentifiedDynamics(
        omega_r_rad_s=float(sol.x[0]),
        xi_r=float(sol.x[1]),
        rms_residual=rms,
        delay_s=float(sol.x[2]) if fit_delay else 0.0,
    )
