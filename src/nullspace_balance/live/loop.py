"""The real-time loop shared by `live` (MuJoCo desktop viewer) and `lab` (browser scene).

`RealTimeSession` owns the plant and the controller and runs one control period per `step()`;
`pace()` sleeps to a fixed schedule (late wake-ups do not add up to a slow clock) and counts the
periods whose computation took longer than Ta. The front ends only add what they show and what
their user does between two steps (forces, obstacle moves, a teach device).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.controller.loop import ControlStep, NullspaceBalanceController
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.sim.plant import PlantTruth, SimulatedRobot, true_obstacle_distance_m

# where the draggable obstacle waits at start: beside the elbow, outside the influence distance
OBSTACLE_START_OFFSET_M = np.array([0.05, 0.40, 0.05])

StackFactory = Callable[[SimulatedRobot], StackRequest]


@dataclass(frozen=True, eq=False)
class LiveSummary:
    """How a live session went."""

    control_steps: int
    simulated_time_s: float
    wall_time_s: float
    overruns: int  # control periods whose computation + physics took longer than Ta
    stop_reason: str
    tilt_max_deg: float
    elbow_displacement_max_m: float
    min_obstacle_distance_m: float  # ground truth, arm links to the sphere
    real_time_factor: float  # simulated time / wall time
    interrupted_by: str = ""  # "SIGINT" / "SIGTERM" when a signal ended the session


class RealTimeSession:
    """Plant + controller + the session's statistics; `reset()` starts afresh (a new plant)."""

    def __init__(
        self, config: Config, stack: StackFactory, *, seed: int = 0, real_time: bool = True
    ) -> None:
        self.config = config
        self.seed = seed
        self.real_time = real_time
        self._stack = stack
        self.T_s = config.control.sample_time_s
        self.steps = self.overruns = 0
        self.simulated_time_s = 0.0
        self.tilt_max_deg = self.elbow_max_m = 0.0
        self.min_distance_m = math.inf
        self.wall0_s = time.perf_counter()
        self._schedule0_s = self.wall0_s
        self._paced_steps = 0
        self._t0_s = self.wall0_s
        self.reset()

    def reset(self) -> None:
        """A new plant at the start pose (rod released as configured), a new controller."""
        self.robot = SimulatedRobot(self.config, seed=self.seed)
        self.controller = NullspaceBalanceController(self.config, self.robot.description)
        self.controller.reset(self.robot.read())
        self.elbow0_m = self.robot.truth().p_world_elbow_m
        self.obstacle0_m = self.elbow0_m + OBSTACLE_START_OFFSET_M
        self.robot.set_obstacle_position(self.obstacle0_m)
        self.request = self._stack(self.robot)
        self.controller.install(self.request)
        self.truth: PlantTruth = self.robot.truth()
        self.last_step: ControlStep | None = None
        self.restart_schedule()

    def start_clock(self) -> None:
        """Count wall time from now (once the front end is up: a window, a server)."""
        self.wall0_s = time.perf_counter()
        self.restart_schedule()

    def restart_schedule(self) -> None:
        """Pace from now on (after a pause, a reset, a stalled window)."""
        self._schedule0_s = time.perf_counter()
        self._paced_steps = 0

    def step(self) -> ControlStep:
        """One control period: sensors -> controller -> command -> physics; statistics updated."""
        self._t0_s = time.perf_counter()
        robot = self.robot
        step = self.controller.step(robot.read())
        robot.write(step.command)
        robot.wait_for_next_cycle()
        truth = self.truth = robot.truth()
        self.last_step = step
        self.steps += 1
        self.simulated_time_s += self.T_s
        self.tilt_max_deg = max(
            self.tilt_max_deg, float(np.max(np.abs(np.degrees(truth.tilt_rad))))
        )
        self.elbow_max_m = max(
            self.elbow_max_m, float(np.linalg.norm(truth.p_world_elbow_m - self.elbow0_m))
        )
        self.min_distance_m = min(self.min_distance_m, true_obstacle_distance_m(robot))
        return step

    def pace(self) -> None:
        """Count an overrun if the period took longer than Ta; sleep to the schedule."""
        now = time.perf_counter()
        if now - self._t0_s > self.T_s:
            self.overruns += 1
        self._paced_steps += 1
        if not self.real_time:
            return
        due = self._schedule0_s + self._paced_steps * self.T_s
        if due - now < -0.1:  # too far behind (e.g. a stalled window): start afresh
            self.restart_schedule()
        elif due > now:
            time.sleep(due - now)

    def real_time_factor(self) -> float:
        """Simulated time / wall time since the session started."""
        wall = time.perf_counter() - self.wall0_s
        return self.simulated_time_s / wall if wall > 0 else math.nan

    def summary(self, interrupted_by: str = "") -> LiveSummary:
        """The session's figures so far."""
        return LiveSummary(
            control_steps=self.steps,
            simulated_time_s=self.simulated_time_s,
            wall_time_s=time.perf_counter() - self.wall0_s,
            overruns=self.overruns,
            stop_reason=self.controller.supervisor.reason.value,
            tilt_max_deg=self.tilt_max_deg,
            elbow_displacement_max_m=self.elbow_max_m,
            min_obstacle_distance_m=self.min_distance_m,
            real_time_factor=self.real_time_factor(),
            interrupted_by=interrupted_by,
        )
