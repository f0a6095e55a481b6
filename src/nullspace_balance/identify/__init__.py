"""Identification of the robot's Cartesian dynamics from a frequency response (paper sec. 2.3)."""

from nullspace_balance.identify.fit import (
    IdentifiedDynamics,
    fit_second_order_squared,
    second_order_squared_response,
)

__all__ = ["IdentifiedDynamics", "fit_second_order_squared", "second_order_squared_response"]
