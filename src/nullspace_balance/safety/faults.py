"""Fault injection at the robot interface (DESIGN.md section 10): a `RobotInterface` wrapper that
corrupts what the controller reads or drops what it writes, the controller none the wiser.

Each `Fault` is active on [start_s, end_s) of the controller's clock. The wrapper is what a fault
campaign runs against; the same controller and supervisor as in every scenario react to it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import Enum

import numpy as np

from nullspace_balance.robot import (
    JointCommand,
    RobotDescription,
    RobotInterface,
    SensorFrame,
)


class FaultKind(Enum):
    """What goes wrong."""

    TILT_NAN = "tilt_nan"  # the inclination sensor delivers NaN
    TILT_FROZEN = "tilt_frozen"  # it repeats its last value (a hung sensor bus)
    ENCODER_NAN = "encoder_nan"  # one or more encoder readings are NaN
    TORQUE_SPIKE = "torque_spike"  # a torque sensor reads a large spike
    COMMAND_DROPPED = "command_dropped"  # the controller's command does not reach the robot


@dataclass(frozen=True, eq=False)
class Fault:
    """One injected fault and when it is active [s]."""

    kind: FaultKind
    start_s: float
    end_s: float = float("inf")
    magnitude: float = 0.0  # e.g. the torque spike [Nm]

    def active(self, t_s: float) -> bool:
        """True while the fault is injected."""
        return self.start_s <= t_s < self.end_s


class FaultyRobot:
    """Wraps a `RobotInterface` and injects `faults`; counts what it did."""

    def __init__(self, robot: RobotInterface, faults: tuple[Fault, ...]) -> None:
        self.robot = robot
        self.faults = faults
        self._last_tilt: np.ndarray | None = None
        self._t_s = 0.0
        self.injected_reads = 0
        self.dropped_writes = 0

    @property
    def description(self) -> RobotDescription:
        """The wrapped robot's limits."""
        return self.robot.description

    def read(self) -> SensorFrame:
        """The wrapped robot's frame, corrupted by the active read faults."""
        frame = self.robot.read()
        self._t_s = frame.t_s
        active = [f for f in self.faults if f.active(frame.t_s)]
        corrupted = frame
        for fault in active:
            if fault.kind is FaultKind.TILT_NAN:
                corrupted = dataclasses.replace(
                    corrupted, tilt_rad=np.full(2, np.nan), tilt_fresh=False
                )
            elif fault.kind is FaultKind.TILT_FROZEN and self._last_tilt is not None:
                corrupted = dataclasses.replace(corrupted, tilt_rad=self._last_tilt.copy())
            elif fault.kind is FaultKind.ENCODER_NAN:
                q = np.array(corrupted.q_rad)
                q[3] = np.nan
                corrupted = dataclasses.replace(corrupted, q_rad=q)
            elif fault.kind is FaultKind.TORQUE_SPIKE:
                tau = np.array(corrupted.tau_sensed_nm)
                tau[1] += fault.magnitude
                corrupted = dataclasses.replace(corrupted, tau_sensed_nm=tau)
        if corrupted is not frame:
            self.injected_reads += 1
        if not any(f.kind is FaultKind.TILT_FROZEN for f in active):
            self._last_tilt = np.array(frame.tilt_rad)
        return corrupted

    def write(self, command: JointCommand) -> None:
        """Forward the command unless a COMMAND_DROPPED fault is active."""
        if any(f.kind is FaultKind.COMMAND_DROPPED and f.active(self._t_s) for f in self.faults):
            self.dropped_writes += 1
            return
        self.robot.write(command)

    def wait_for_next_cycle(self) -> None:
        """The wrapped robot's clock."""
        self.robot.wait_for_next_cycle()
