"""Simulated input devices: what a position tracker would report about the scene's obstacles."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nullspace_balance.devices.base import DeviceSample
from nullspace_balance.sim.plant import SimulatedRobot


@dataclass(frozen=True, eq=False)
class SimulatedTracker:
    """A tracker that measures the mocap obstacles of the plant (e.g. dragged in the viewer).

    The controller gets these positions through the `Device` interface, as from a real tracker
    (the paper used a Polhemus on a data glove); it never reads the simulator itself.
    """

    robot: SimulatedRobot
    obstacles: tuple[int, ...] = (0,)
    name: str = "simulated_tracker"

    def latest(self, t_s: float) -> DeviceSample:
        ix = self.robot.index
        positions = np.array(
            [self.robot.data.mocap_pos[ix.obstacle_mocaps[i]] for i in self.obstacles]
        )
        return DeviceSample(t_s, positions)
