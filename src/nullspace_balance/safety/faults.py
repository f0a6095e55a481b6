"""Fault injection at the robot interface (DESIGN.md section 10): a `RobotInterface` wrapper that
corrupts what the controller reads or drops what it writes, the controller none the wiser.

Each `Fault` is active on [start_s, end_s) of the controller's clock. The wrapper is what a fault
campaign runs against; the same controller and supervisor as in every scenario react to it.
Random corruption (an encoder noise burst) draws from the wrapper's own seeded generator, so a case
is reproducible from its seed.
"""

from __future__ import annotations

import dataclasses
from collections import deque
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
    COMMAND_DELAYED = (
        "command_delayed"  # a control-step overrun: each command arrives a period late
    )
    TORQUE_NAN = "torque_nan"  # the joint torque sensors deliver NaN (a lost sensor bus)
    TORQUE_BIAS_DRIFT = "torque_bias_drift"  # every torque sensor's bias grows by magnitude Nm/s
    TILT_OFFSET = "tilt_offset"  # the inclination reading jumps by magnitude rad (both axes)
    TILT_DELAY_GROWTH = "tilt_delay_growth"  # the tilt's latency grows by magnitude s per s
    ENCODER_NOISE = "encoder_noise"  # white noise of std magnitude rad on every encoder


@dataclass(frozen=True, eq=False)
class Fault:
    """One injected fault and when it is active [s]."""

    kind: FaultKind
    start_s: float
    end_s: float = float("inf")
    magnitude: float = 0.0  # the torque spike [Nm], bias rate [Nm/s], tilt step [rad], ...

    def active(self, t_s: float) -> bool:
        """True while the fault is injected."""
        return self.start_s <= t_s < self.end_s


class FaultyRobot:
    """Wraps a `RobotInterface` and injects `faults`; counts what it did."""

    def __init__(self, robot: RobotInterface, faults: tuple[Fault, ...], seed: int = 0) -> None:
        self.robot = robot
        self.faults = faults
        self._rng = np.random.default_rng(seed)
        self._last_tilt: np.ndarray | None = None
        self._tilt_history: deque[tuple[float, np.ndarray]] = deque(maxlen=1000)
        self._pending: JointCommand | None = None
        self._t_s = 0.0
        self.injected_reads = 0
        self.dropped_writes = 0
        self.delayed_writes = 0

    @property
    def description(self) -> RobotDescription:
        """The wrapped robot's limits."""
        return self.robot.description

    def read(self) -> SensorFrame:
        """The wrapped robot's frame, corrupted by the active read faults."""
        frame = self.robot.read()
        self._t_s = frame.t_s
        self._tilt_history.append((frame.t_s, np.array(frame.tilt_rad)))
        active = [f for f in self.faults if f.active(frame.t_s)]
        corrupted = frame
        for fault in active:
            elapsed_s = frame.t_s - fault.start_s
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
            elif fault.kind is FaultKind.TORQUE_NAN:
                nan = np.full_like(np.asarray(corrupted.tau_sensed_nm, dtype=float), np.nan)
                corrupted = dataclasses.replace(corrupted, tau_sensed_nm=nan)
            elif fault.kind is FaultKind.TORQUE_BIAS_DRIFT:
                tau = np.asarray(corrupted.tau_sensed_nm, dtype=float) + fault.magnitude * elapsed_s
                corrupted = dataclasses.replace(corrupted, tau_sensed_nm=tau)
            elif fault.kind is FaultKind.TILT_OFFSET:
                tilt = np.asarray(corrupted.tilt_rad, dtype=float) + fault.magnitude
                corrupted = dataclasses.replace(corrupted, tilt_rad=tilt)
            elif fault.kind is FaultKind.TILT_DELAY_GROWTH:
                corrupted = dataclasses.replace(
                    corrupted, tilt_rad=self._delayed_tilt(frame.t_s - fault.magnitude * elapsed_s)
                )
            elif fault.kind is FaultKind.ENCODER_NOISE:
                q = np.asarray(corrupted.q_rad, dtype=float)
                q = q + fault.magnitude * self._rng.standard_normal(q.shape)
                corrupted = dataclasses.replace(corrupted, q_rad=q)
        if corrupted is not frame:
            self.injected_reads += 1
        if not any(f.kind is FaultKind.TILT_FROZEN for f in active):
            self._last_tilt = np.array(frame.tilt_rad)
        return corrupted

    def _delayed_tilt(self, t_s: float) -> np.ndarray:
        """The newest kept tilt reading taken at or before `t_s` (the oldest kept if none)."""
        for t_k, tilt in reversed(self._tilt_history):
            if t_k <= t_s + 1e-12:
                return tilt.copy()
        return self._tilt_history[0][1].copy()

    def write(self, command: JointCommand) -> None:
        """Forward the command unless a COMMAND_DROPPED fault is active; while a COMMAND_DELAYED
        fault is active the previous command is forwarded and this one waits a period."""
        if any(f.kind is FaultKind.COMMAND_DROPPED and f.active(self._t_s) for f in self.faults):
            self.dropped_writes += 1
            return
        if any(f.kind is FaultKind.COMMAND_DELAYED and f.active(self._t_s) for f in self.faults):
            late, self._pending = self._pending, command
            self.delayed_writes += 1
            if late is not None:
                self.robot.write(late)
            return
        self._pending = None
        self.robot.write(command)

    def wait_for_next_cycle(self) -> None:
        """The wrapped robot's clock."""
        self.robot.wait_for_next_cycle()
