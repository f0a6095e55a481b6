"""The contract between the controller and any robot: sensors in, joint setpoints out.

No simulator state crosses it. `sim.plant.SimulatedRobot` is one implementation; a driver for a real
arm (or another simulator) implements the same four members, and every loop of the package (scenarios,
live mode, identification) runs on it unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True, eq=False)
class RobotDescription:
    """Static facts a controller may rely on: the arm's name, joints, limits and the control rate."""

    name: str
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
    """What a torque-sensing arm with a flange-mounted inclination sensor reports at one instant.

    `tilt_rad` is the rod's inclination in the *flange* frame (alpha about the flange x axis, beta
    about its y axis), as a sensor fixed to the flange measures it. `tau_commanded_nm` is the drive's
    motor-side torque command (period mean), where the robot reports one (iiwa: commanded torque,
    Panda: tau_J_d): motor torque minus gearbox friction is what the link-side sensor reads.
    """

    t_s: float
    q_rad: np.ndarray  # (n,) joint encoders
    qd_rad_s: np.ndarray  # (n,) joint velocities
    tau_sensed_nm: np.ndarray  # (n,) link-side joint torque sensors
    tilt_rad: np.ndarray  # (2,) rod inclination in the flange frame; NaN if missing
    tilt_fresh: bool  # a new inclination sample arrived for this frame
    tau_commanded_nm: np.ndarray | None = None  # (n,) motor-side torque command, if reported


@dataclass(frozen=True, eq=False)
class JointCommand:
    """Joint position target to be reached at the end of the next control period."""

    q_target_rad: np.ndarray  # (n,)

    @classmethod
    def of(cls, q_target_rad: np.ndarray) -> JointCommand:
        """``JointCommand(q_target_rad)`` without the frozen dataclass's ``object.__setattr__``
        (the hot path)."""
        command = object.__new__(cls)
        command.__dict__["q_target_rad"] = q_target_rad
        return command


class RobotInterface(Protocol):
    """A torque-controlled arm with position interface, joint torque sensors and a tilt sensor."""

    @property
    def description(self) -> RobotDescription:
        """Name, limits and sample time."""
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
