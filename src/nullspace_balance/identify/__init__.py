"""Identification of the robot's Cartesian dynamics from a frequency response (paper sec. 2.3).

`fit` fits eq. 5 to a frequency response; `experiment` measures it on the robot with circular paths
(import it explicitly: it pulls in the plant and the controller).
"""

from nullspace_balance.identify.fit import (
    IdentifiedDynamics,
    fit_second_order_squared,
    second_order_squared_response,
)

__all__ = ["IdentifiedDynamics", "fit_second_order_squared", "second_order_squared_response"]
