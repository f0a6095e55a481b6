"""Steady-state discrete Kalman filter per plane (paper sec. 2.2, "linear observers").

Model (ZOH of eq. 3, known input ``u``, sample ``k``)::

    x[k+1] = A_d x[k] + B_d u[k] + G w[k],   w ~ N(0, Q_n)
    y[k]   = C x[k] + v[k],                  v ~ N(0, R_n),   C = [[1,0,0,0],[0,0,1,0]]

``y = [angle_rad, r - r0 _m]``.  Process noise used by :func:`process_noise_model` (explicit):
``w = [input acceleration error (m/s^2), rod angular-acceleration disturbance (rad/s^2)]``, both
piecewise constant over one sample, entering through ``G = [B_d, E_d]`` with ``E_d`` the ZOH
input column of ``[0, 1, 0, 0]``.  The first models the robot not realising the commanded
acceleration exactly (eq. 2), the second unmodelled torques on the rod.

Gains (``P`` = steady-state *a-priori* covariance, DARE solution)::

    filter gain    M   = P C^T (C P C^T + R_n)^-1      x[k|k]   = x[k|k-1] + M (y[k] - C x[k|k-1])
    predictor gain L_p = A_d M                          x[k+1|k] = A_d x[k|k-1] + B_d u + L_p (...)

python-control's ``dlqe(A, G, C, QN, RN)`` returns ``L_p`` (the predictor gain, poles of
``A - L_p C``) and ``P``; ``M`` is the gain of the filter form used by :class:`PlaneObserver`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from nullspace_balance.errors import DesignError
from nullspace_balance.pendulum.lqr import zoh_discretize
from nullspace_balance.pendulum.validation import (
    check_finite_matrix,
    check_state_space,
    positive_finite,
    unreachable_unstable_mode,
)

__all__ = [
    "MEASUREMENT_MATRIX",
    "KalmanDesign",
    "NoiseParameters",
    "PlaneObserver",
    "design_kalman",
    "measurement_noise_matrix",
    "process_noise_model",
]

MEASUREMENT_MATRIX = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
"""``C``: measured angle [rad] and position ``r - r0`` [m]."""


@dataclass(frozen=True)
class NoiseParameters:
    """Noise standard deviations of one plane's observer (defaults: recommended for the sim).

    ``angle_std_rad``, ``position_std_m``: measurement noise; ``input_accel_std_m_s2``,
    ``angle_accel_std_rad_s2``: process noise (see module docstring).  ``input_accel_std_m_s2``
    must be positive (it is what makes the position modes observable to the filter); a positive
    ``angle_accel_std_rad_s2`` makes the filter trust the rod model less (faster, noisier rate).
    """

    angle_std_rad: float = 8.7e-4  # 0.05 deg, the simulator's inclination noise (defaults.toml)
    position_std_m: float = 1e-4
    input_accel_std_m_s2: float = 0.5
    angle_accel_std_rad_s2: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "angle_std_rad", positive_finite("angle_std_rad", self.angle_std_rad)
        )
        object.__setattr__(
            self, "position_std_m", positive_finite("position_std_m", self.position_std_m)
        )
        for name in ("input_accel_std_m_s2", "angle_accel_std_rad_s2"):
            object.__setattr__(
                self, name, positive_finite(name, getattr(self, name), allow_zero=True)
            )
        if self.input_accel_std_m_s2 == 0.0 and self.angle_accel_std_rad_s2 == 0.0:
            raise DesignError(
                "input_accel_std_m_s2 and angle_accel_std_rad_s2 are both 0: at least one process "
                "noise must be positive (otherwise the filter stops correcting)"
            )


def process_noise_model(
    A: np.ndarray, B: np.ndarray, sample_time_s: float, noise: NoiseParameters
) -> tuple[np.ndarray, np.ndarray]:
    """``(G, Q_n)`` of the process noise: ``G = [B_d, E_d]`` (4, 2), ``Q_n = diag(std^2)``."""
    A = check_finite_matrix("A", A, (4, 4))
    B = check_finite_matrix("B", B).reshape(4, 1)
    E = np.array([[0.0], [1.0], [0.0], [0.0]])
    _, BE_d = zoh_discretize(A, np.hstack([B, E]), sample_time_s)
    Qn = np.diag([noise.input_accel_std_m_s2**2, noise.angle_accel_std_rad_s2**2])
    return BE_d, Qn


def measurement_noise_matrix(noise: NoiseParameters) -> np.ndarray:
    """``R_n = diag(angle_std_rad^2, position_std_m^2)``."""
    return np.diag([noise.angle_std_rad**2, noise.position_std_m**2])


@dataclass(frozen=True, eq=False)
class KalmanDesign:
    """Steady-state Kalman filter of one plane (see module docstring for the two gain forms).

    ``filter_gain`` (n, p) ``M``; ``predictor_gain`` (n, p) ``L_p = A_d M`` (= python-control's
    ``dlqe`` L); ``P_prior``/``P_posterior`` steady-state covariances; ``estimator_poles``:
    eigenvalues of ``A_d - L_p C`` (equal to those of ``(I - M C) A_d``).
    """

    A_d: np.ndarray
    B_d: np.ndarray
    C: np.ndarray
    filter_gain: np.ndarray
    predictor_gain: np.ndarray
    P_prior: np.ndarray
    P_posterior: np.ndarray
    estimator_poles: np.ndarray


def _check_symmetric(name: str, M: np.ndarray, *, definite: bool) -> np.ndarray:
    if not np.allclose(M, M.T, rtol=1e-10, atol=1e-15):
        raise DesignError(f"{name} must be symmetric")
    M = 0.5 * (M + M.T)
    ev = np.linalg.eigvalsh(M)
    scale = max(float(np.max(np.abs(ev))), 1e-300)
    if definite and ev[0] <= 0.0:
        raise DesignError(
            f"{name} must be positive definite (every measurement needs a positive noise "
            f"variance), smallest eigenvalue {ev[0]:.3g}"
        )
    if not definite and ev[0] < -1e-10 * scale:
        raise DesignError(f"{name} must be positive semidefinite, smallest eigenvalue {ev[0]:.3g}")
    return M


def design_kalman(
    A_d: np.ndarray,
    B_d: np.ndarray,
    C: np.ndarray,
    Qn: np.ndarray,
    Rn: np.ndarray,
    G: np.ndarray | None = None,
) -> KalmanDesign:
    """Steady-state Kalman gains from the DARE (scipy).  ``G = None`` means ``G = I`` (n, n).

    Refuses (``DesignError``): non-finite or wrongly shaped matrices, non-symmetric / indefinite
    ``Qn``, ``Rn`` not positive definite, an undetectable ``(A_d, C)``, or an unstable estimator.
    """
    A_d, B_d = check_state_space(A_d, B_d, ("A_d", "B_d"))
    n = A_d.shape[0]
    C = check_finite_matrix("C", C)
    if C.ndim != 2 or C.shape[1] != n:
        raise DesignError(f"C must have shape (p, {n}), got {C.shape}")
    p = C.shape[0]
    G = np.eye(n) if G is None else check_finite_matrix("G", G)
    if G.ndim != 2 or G.shape[0] != n:
        raise DesignError(f"G must have shape ({n}, q), got {G.shape}")
    q = G.shape[1]
    Qn = _check_symmetric("Qn", check_finite_matrix("Qn", Qn, (q, q)), definite=False)
    Rn = _check_symmetric("Rn", check_finite_matrix("Rn", Rn, (p, p)), definite=True)
    lam = unreachable_unstable_mode(A_d.T, C.T)  # detectability by duality
    if lam is not None:
        raise DesignError(
            f"(A_d, C) is not detectable: the mode with eigenvalue {lam:.6g} is not seen "
            "by the measurements; C must measure the angle and the position"
        )
    try:
        P = scipy.linalg.solve_discrete_are(A_d.T, C.T, G @ Qn @ G.T, Rn)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(
            f"Kalman Riccati equation has no stabilising solution: {exc}; the process noise must "
            "excite every marginally stable mode (use input_accel_std_m_s2 > 0)"
        ) from exc
    P = 0.5 * (P + P.T)
    S = C @ P @ C.T + Rn
    M = np.linalg.solve(S, C @ P).T  # P C^T S^-1 (S symmetric)
    L_p = A_d @ M
    poles = np.linalg.eigvals(A_d - L_p @ C)
    rho = float(np.max(np.abs(poles))) if np.all(np.isfinite(poles)) else math.inf
    if not np.all(np.isfinite(P)) or rho >= 1.0 - 1e-8:
        raise DesignError(
            f"Kalman estimator is not stable (spectral radius {rho:.10g}); the process noise must "
            "excite every marginally stable mode (use input_accel_std_m_s2 > 0)"
        )
    P_post = (np.eye(n) - M @ C) @ P
    return KalmanDesign(
        A_d=A_d,
        B_d=B_d,
        C=C,
        filter_gain=M,
        predictor_gain=L_p,
        P_prior=P,
        P_posterior=0.5 * (P_post + P_post.T),
        estimator_poles=poles,
    )


class PlaneObserver:
    """Stateful fixed-gain Kalman filter (filter form) of one plane.

    ``update(y, u_prev)`` predicts with the input applied over the last sample, then corrects with
    ``y``.  A measurement with any non-finite entry is not used: the step predicts only,
    ``last_measurement_used`` becomes False and ``predict_only_count`` /
    ``consecutive_predict_only`` count it (a supervisor should stop after a few such cycles:
    the plant is unstable).  A non-finite ``u_prev`` is replaced by 0 and counted in
    ``bad_input_count``.  The state never becomes non-finite: if a step would produce one, the
    previous state is kept.
    """

    def __init__(self, design: KalmanDesign, x0: np.ndarray | None = None) -> None:
        self._design = design
        self._n = design.A_d.shape[0]
        self._p = design.C.shape[0]
        # the design's arrays themselves (not copies), looked up once instead of every step
        self._A_d = design.A_d
        self._b_d = design.B_d[:, 0]
        self._C = design.C
        self._M = design.filter_gain
        # the filter form in one product, x_new = [(I - M C) A, (I - M C) b, M] [x; u; y]
        # (equal to predict-then-correct up to round-off): the hot path of a finite step
        I_MC = np.eye(self._n) - self._M @ self._C
        self._G = np.hstack([I_MC @ self._A_d, (I_MC @ self._b_d)[:, None], self._M])
        self._x = np.zeros(self._n)
        self.predict_only_count = 0
        self.consecutive_predict_only = 0
        self.bad_input_count = 0
        self.last_measurement_used = False
        self.reset(x0)

    @property
    def n_measurements(self) -> int:
        """Rows of the measurement ``y`` (2: ``[angle, r - r0]``)."""
        return self._p

    @property
    def design(self) -> KalmanDesign:
        """The Kalman design this observer runs."""
        return self._design

    @property
    def state(self) -> np.ndarray:
        """Current estimate ``x[k|k]`` (copy), ``[angle_rad, rate_rad_s, r - r0 _m, r_dot_m_s]``."""
        return self._x.copy()

    def reset(self, x0: np.ndarray | None = None) -> None:
        """Set the estimate to ``x0`` (zeros if None) and clear the counters."""
        x = np.zeros(self._n) if x0 is None else check_finite_matrix("x0", x0, (self._n,))
        self._x = x.astype(float).copy()
        self.predict_only_count = 0
        self.consecutive_predict_only = 0
        self.bad_input_count = 0
        self.last_measurement_used = False

    def shift_state(self, delta: np.ndarray) -> None:
        """Add ``delta`` to the estimate (e.g. a change of the equilibrium ``r0``)."""
        d = check_finite_matrix("delta", delta, (self._n,))
        self._x = self._x + d

    def update(self, y_measured: np.ndarray, u_applied_previous: float) -> np.ndarray:
        """One step: predict with ``u_applied_previous``, correct with ``y_measured`` if finite."""
        u = u_applied_previous
        if type(u) is not float:
            u = float(np.asarray(u, dtype=float).reshape(-1)[0])
        if not math.isfinite(u):
            self.bad_input_count += 1
            u = 0.0
        x_pred = self._A_d.dot(self._x) + self._b_d * u
        y = y_measured
        if type(y) is not np.ndarray or y.dtype != np.float64 or y.ndim != 1:
            y = np.asarray(y_measured, dtype=float).reshape(-1)
        use = y.shape == (self._p,) and _all_finite(y)
        x_new = x_pred + self._M.dot(y - self._C.dot(x_pred)) if use else x_pred
        if not _all_finite(x_new):
            use = False
            x_new = self._x.copy()
        self.last_measurement_used = use
        if use:
            self.consecutive_predict_only = 0
        else:
            self.predict_only_count += 1
            self.consecutive_predict_only += 1
        self._x = x_new
        return self._x.copy()

    def update_pair(self, y0: float, y1: float, u_applied_previous: float) -> np.ndarray:
        """`update(np.array([y0, y1]), u)` for a plane with two measurements, given as floats;
        a finite step runs as one product (`_G`), anything else through `update`."""
        u = u_applied_previous
        isfinite = math.isfinite
        if self._p == 2 and isfinite(u) and isfinite(y0) and isfinite(y1):
            x_new = self._G.dot(np.array([*self._x.tolist(), u, y0, y1]))
            if math.isfinite(x_new.dot(x_new)):
                self.last_measurement_used = True
                self.consecutive_predict_only = 0
                self._x = x_new
                return x_new.copy()
        return self.update(np.array([y0, y1]), u)


def _all_finite(x: np.ndarray) -> bool:
    """True iff every entry of the float array `x` is finite: x.x is NaN/inf iff an entry is
    (or the sum overflows, then the entries are checked one by one). About 4x cheaper than
    ``np.all(np.isfinite(x))`` on the few entries of a plane's state."""
    return math.isfinite(np.vdot(x, x)) or bool(np.isfinite(x).all())
