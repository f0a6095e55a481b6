"""Identification of the robot over any `RobotInterface` (paper sec. 2.3, DESIGN.md section 13).

`identify_robot(robot, config)` runs both experiments and returns an `IdentificationResult` whose
`write_toml(path)` writes one `run --config` file: `regressor` and `dynamics` identify the arm's
inertial parameters, friction and torque-sensor offsets from its joint torque sensors; `experiment`
measures the Cartesian dynamics with circles and `fit` fits eq. 5 to them.
"""

from nullspace_balance.identify.fit import (
    IdentifiedDynamics,
    fit_second_order_squared,
    second_order_squared_response,
)
from nullspace_balance.identify.procedure import IdentificationResult, identify_robot

__all__ = [
    "IdentificationResult",
    "IdentifiedDynamics",
    "fit_second_order_squared",
    "identify_robot",
    "second_order_squared_response",
]
