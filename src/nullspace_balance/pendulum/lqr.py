"""Discrete LQR on the ZOH-discretised plane model (paper sec. 2.2, eq. 4, ``T_a = 6 ms``).

Convention: ``u = k^T x`` as the paper writes it, i.e. ``k = -K`` of python-control's ``dlqr``
(which uses ``u = -K x``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from nullspace_balance.errors import DesignError
from nullspace_balance.pendulum.model import RodParameters
from nullspace_balance.pendulum.validation import (
    check_finite_matrix,
    check_state_space,
    positive_finite,
    unreachable_unstable_mode,
)

__all__ = [
    "DEFAULT_Q_U",
    "DEFAULT_Q_X",
    "LqrDesign",
    "default_weights_for_rod",
    "design_lqr",
    "zoh_discretize",
]

DEFAULT_Q_X: tuple[float, float, float, float] = (100.0, 1.0, 10.0, 1.0)
"""Diagonal of ``Q_x`` per plane (DESIGN.md sec. 6): angle, rate, position, velocity."""
_MARGIN = 1e-8  # a spectral radius within this of 1 counts as unstable (marginal modes)
DEFAULT_Q_U: float = 0.1
"""Input weight ``q_u`` per plane [s^4/m^2]."""


def zoh_discretize(
    A: np.ndarray, B: np.ndarray, sample_time_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation: ``expm([[A, B], [0, 0]] T) = [[A_d, B_d], [0, I]]``."""
    A, B = check_state_space(A, B)
    n = A.shape[0]
    T = float(sample_time_s)
    if not np.isfinite(T) or T <= 0.0:
        raise DesignError(f"sample_time_s must be a positive finite number, got {sample_time_s!r}")
    m = B.shape[1]
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = A
    aug[:n, n:] = B
    e = scipy.linalg.expm(aug * T)
    return e[:n, :n].copy(), e[:n, n:].copy()


@dataclass(frozen=True, eq=False)
class LqrDesign:
    """Result of :func:`design_lqr`.

    ``k`` (n,): feedback ``u = k^T x`` (paper sec. 2.2); ``closed_loop_poles``: eigenvalues of
    ``A_d + B_d k^T``; ``riccati_P``: stabilising DARE solution; ``spectral_radius`` < 1.
    """

    k: np.ndarray
    closed_loop_poles: np.ndarray
    riccati_P: np.ndarray  # noqa: N815 (matrix name)
    spectral_radius: float


def _check_stabilisable(A_d: np.ndarray, B_d: np.ndarray) -> None:
    """Refuse a pair whose unstable modes the input cannot influence (PBH test)."""
    lam = unreachable_unstable_mode(A_d, B_d)
    if lam is not None:
        raise DesignError(
            f"(A_d, B_d) is not stabilisable: the mode with eigenvalue {lam:.6g} cannot be "
            "influenced by the input; check the model's input matrix B (the coupling gain "
            "l m / J must be nonzero)"
        )


def design_lqr(A_d: np.ndarray, B_d: np.ndarray, Q_x: np.ndarray, q_u: float) -> LqrDesign:
    """Infinite-horizon discrete LQR minimising eq. 4, ``sum x^T Q_x x + q_u u^2``.

    Refuses (``DesignError``): non-finite input, non-symmetric or not positive semidefinite
    ``Q_x``, ``q_u <= 0``, an unstabilisable pair, a DARE without stabilising solution, or a
    closed loop with spectral radius >= 1.
    """
    A_d, B_d = check_state_space(A_d, B_d, ("A_d", "B_d"))
    n = A_d.shape[0]
    if B_d.shape != (n, 1):
        raise DesignError(f"B_d must have shape ({n},) or ({n}, 1) (one input), got {B_d.shape}")
    Q = check_finite_matrix("Q_x", Q_x, (n, n))
    if not np.allclose(Q, Q.T, rtol=1e-10, atol=1e-12):
        raise DesignError("Q_x must be symmetric (Q_x == Q_x.T)")
    Q = 0.5 * (Q + Q.T)
    min_eig = float(np.min(np.linalg.eigvalsh(Q)))
    if min_eig < -1e-10 * max(1.0, float(np.max(np.abs(Q)))):
        raise DesignError(f"Q_x must be positive semidefinite, smallest eigenvalue {min_eig:.3g}")
    qu = positive_finite("q_u", q_u)
    _check_stabilisable(A_d, B_d)
    R = np.array([[qu]])
    try:
        P = scipy.linalg.solve_discrete_are(A_d, B_d, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(
            f"discrete Riccati equation has no stabilising solution for Q_x, q_u: {exc}; "
            "make Q_x weight the angle and the position (positive diagonal entries)"
        ) from exc
    if not np.all(np.isfinite(P)):
        raise DesignError("discrete Riccati solution is not finite; check Q_x and q_u")
    K = np.linalg.solve(R + B_d.T @ P @ B_d, B_d.T @ P @ A_d)  # u = -K x
    k = -K.ravel()
    poles = np.linalg.eigvals(A_d + B_d @ k.reshape(1, n))
    rho = float(np.max(np.abs(poles)))
    if not np.isfinite(rho) or rho >= 1.0 - _MARGIN:
        raise DesignError(
            f"closed loop is not stable (spectral radius {rho:.10g} >= 1); every state that is "
            "unstable in open loop must be weighted in Q_x"
        )
    return LqrDesign(k=k, closed_loop_poles=poles, riccati_P=P, spectral_radius=rho)


def default_weights_for_rod(rod: RodParameters) -> tuple[np.ndarray, float]:
    """Default ``(Q_x, q_u)`` per plane: ``Q_x = diag(100, 1, 10, 1)``, ``q_u = 0.1``.

    These weights (DESIGN.md sec. 6) are used unchanged for every rod: the closed loop at
    ``T = 6 ms`` is stable for rods of 0.3-1.2 m and 0.05-0.5 kg (tested on a grid).  The mass
    cancels from eq. 1 (``l m / J = 3 / (2 * length)``), and longer rods are slower, so no
    rescaling is needed; ``rod`` is validated and kept for a future rod-dependent rule.
    """
    if not isinstance(rod, RodParameters):
        raise DesignError(f"rod must be a RodParameters, got {type(rod).__name__}")
    return np.diag(np.array(DEFAULT_Q_X, dtype=float)), DEFAULT_Q_U
