"""The directions scripted interactions act along, derived from the arm's start pose (any robot).

The interaction scenarios (paper sec. 3.2-3.4) move the elbow, push it and bring an obstacle to it
*perpendicular to the arm's plane*: the plane through the shoulder (joint 2's origin), the elbow and
the wrist (joint n-1's origin) of the S-R-S arms (iiwa, Panda), the direction in which the nullspace
swivels the elbow. Scripts are written in the frame `R_world_plane` (columns: in-plane horizontal,
plane normal, in-plane up); for the iiwa's planar home it is exactly the identity, so its scripts in
world coordinates are unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.errors import ConfigError
from nullspace_balance.sim.plant import SimulatedRobot


@dataclass(frozen=True, eq=False)
class ArmPlane:
    """The start pose's elbow and the frame of the arm's plane."""

    p_world_elbow_m: np.ndarray
    R_world_plane: np.ndarray  # columns: in-plane horizontal, plane normal, in-plane up

    @property
    def normal_world(self) -> np.ndarray:
        """Unit normal of the arm's plane, (elbow - shoulder) x (wrist - shoulder)."""
        return self.R_world_plane[:, 1]

    def to_world(self, v_plane: np.ndarray) -> np.ndarray:
        """A vector given in the plane frame, in world coordinates."""
        return self.R_world_plane @ np.asarray(v_plane, dtype=float)


def plane_frame(
    p_world_shoulder_m: np.ndarray, p_world_elbow_m: np.ndarray, p_world_wrist_m: np.ndarray
) -> np.ndarray:
    """R_world_plane of the plane through shoulder, elbow and wrist (see the module docstring)."""
    normal = np.cross(p_world_elbow_m - p_world_shoulder_m, p_world_wrist_m - p_world_shoulder_m)
    norm = float(np.linalg.norm(normal))
    if norm < 1e-6:
        raise ConfigError(
            "robot.initial_q_rad: shoulder, elbow and wrist are on one line there (a straight "
            "elbow): the interactions need a bent elbow to define the arm's plane"
        )
    normal = normal / norm
    z = np.array([0.0, 0.0, 1.0])
    up = z - (z @ normal) * normal
    up = up / np.linalg.norm(up)
    horizontal = np.cross(normal, up)
    return np.column_stack([horizontal, normal, up])


def arm_plane(config: Config) -> ArmPlane:
    """The arm plane of the configured robot at its start pose."""
    robot = SimulatedRobot(config, seed=0)
    ix = robot.index
    xpos = robot.data.xpos
    elbow = robot.truth().p_world_elbow_m
    R = plane_frame(xpos[ix.arm_bodies[1]], elbow, xpos[ix.arm_bodies[-2]])
    return ArmPlane(elbow, R)
