"""The robot as the controller sees it: sensors in, joint setpoints out. No simulator state crosses it.

`SimulatedRobot` implements `RobotInterface`; a driver for a real arm would implement the same three
methods, so the control loop in `scenarios/` runs unchanged on hardware.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True, eq=False)
class RobotDescription:
    """Static facts a controller may rely on: limits and rates."""

    joint_names: tuple[str, ...]
    q_min_rad: np.ndarray
    q_max_rad: np.ndarray
    qd_max_rad_s: np.ndarray
    tau_max_nm: np.ndarray
    sample_time_s: float

    @property
    def n_joints(self) -> int:
        """Number of arm joints."""
        return len(self.joint_names)


@dataclass(frozen=True, eq=False)
class SensorFrame:
    """What a torque-sensing arm with an inclination sensor reports at one control instant."""

    t_s: float
    q_rad: np.ndarray  # (n,) joint encoders
    qd_rad_s: np.ndarray  # (n,) joint velocities
    tau_sensed_nm: np.ndarray  # (n,) link-side joint torque sensors
    tilt_rad: np.ndarray  # (2,) pendulum inclination (alpha about x, beta about y); NaN if missing
    tilt_fresh: bool  # a new inclination sample arrived for this frame


@dataclass(frozen=True, eq=False)
class JointCommand:
    """Joint position target to be reached at the end of the next control period."""

    q_target_rad: np.ndarray  # (n,)


class RobotInterface(Protocol):
    """A torque-controlled arm with position interface, joint torque sensors and a tilt sensor."""

    @property
    def description(self) -> RobotDescription:
        """Limits and sample time."""
        ...

    def read(self) -> SensorFrame:
        """Latest sensor values with their timestamp."""
        ...

    def write(self, command: JointCommand) -> None:
        """Set the joint target; the robot interpolates to it over the next control period."""
        ...

    def wait_for_next_cycle(self) -> None:
        """Block until the next control instant (the simulator advances its physics instead)."""
        ...
