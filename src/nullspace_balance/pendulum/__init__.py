"""Pendulum balancing: linear model (eq. 1-3), LQR (eq. 4), Kalman observer, compensation (eq. 5-7).

No MuJoCo import here: the controller is independent of the simulator.
"""

from nullspace_balance.pendulum.balance import BalanceCommand, BalanceController, BalanceSettings
from nullspace_balance.pendulum.compensation import (
    CartesianCompensator,
    CompensationResponse,
    CompensatorSettings,
    fourth_order_coefficients,
    frequency_responses,
    reduced_coefficients,
)
from nullspace_balance.pendulum.lqr import (
    LqrDesign,
    default_weights_for_rod,
    design_lqr,
    zoh_discretize,
)
from nullspace_balance.pendulum.model import PlaneModel, RodParameters, alpha_plane, beta_plane
from nullspace_balance.pendulum.observer import (
    MEASUREMENT_MATRIX,
    KalmanDesign,
    NoiseParameters,
    PlaneObserver,
    design_kalman,
    measurement_noise_matrix,
    process_noise_model,
)

__all__ = [
    "MEASUREMENT_MATRIX",
    "BalanceCommand",
    "BalanceController",
    "BalanceSettings",
    "CartesianCompensator",
    "CompensationResponse",
    "CompensatorSettings",
    "KalmanDesign",
    "LqrDesign",
    "NoiseParameters",
    "PlaneModel",
    "PlaneObserver",
    "RodParameters",
    "alpha_plane",
    "beta_plane",
    "default_weights_for_rod",
    "design_kalman",
    "design_lqr",
    "fourth_order_coefficients",
    "frequency_responses",
    "measurement_noise_matrix",
    "process_noise_model",
    "reduced_coefficients",
    "zoh_discretize",
]
