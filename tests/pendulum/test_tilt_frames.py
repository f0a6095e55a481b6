"""The inclination sensor is fixed to the flange: its angles rotate into world axes (DESIGN.md 13)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.pendulum.tilt import rod_axis, tilt_from_axis, tilt_in_world
from nullspace_balance.sim.plant import SimulatedRobot


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("tilt", [(0.1, -0.2), (-0.3, 0.05), (0.0, 0.0), (0.4, 0.4)])
def test_axis_round_trip(tilt: tuple[float, float]) -> None:
    np.testing.assert_allclose(tilt_from_axis(rod_axis(np.array(tilt))), tilt, atol=1e-14)


def test_quarter_turn_of_the_flange_swaps_the_planes() -> None:
    """Flange yawed +90 deg: a tilt toward the flange's +x (beta) is a tilt toward world +y, which
    in the world's hinge convention is a negative alpha."""
    world = tilt_in_world(np.array([0.0, 0.1]), _rz(math.pi / 2))
    np.testing.assert_allclose(world, [-0.1, 0.0], atol=1e-12)
    assert np.all(np.isnan(tilt_in_world(np.array([np.nan, 0.0]), np.eye(3))))


def test_in_mujoco_the_rotated_reading_is_the_rods_world_tilt() -> None:
    """The sign test in the simulator: joint 7 turned by 0.8 rad, the rod started at (5, -3) deg from
    vertical; the sensor's hinge angles rotated with the flange pose equal the rod body's tilt."""
    q = [0.0, 0.3, 0.0, -0.9, 0.0, -1.2, 0.8]
    config = load_config(
        overrides=[
            f"robot.initial_q_rad={q}",
            "pendulum.initial_alpha_deg=5",
            "pendulum.initial_beta_deg=-3",
        ]
    )
    robot = SimulatedRobot(config)
    truth = robot.truth()
    np.testing.assert_allclose(np.degrees(truth.tilt_rad), [5.0, -3.0], atol=1e-9)
    assert np.max(np.abs(truth.tilt_flange_rad - truth.tilt_rad)) > 0.03  # frames really differ
    R = robot.data.site_xmat[robot.index.flange_site].reshape(3, 3)
    np.testing.assert_allclose(tilt_in_world(truth.tilt_flange_rad, R), truth.tilt_rad, atol=1e-12)
    rod_z = robot.data.xmat[robot.index.pendulum_body].reshape(3, 3)[:, 2]
    np.testing.assert_allclose(rod_axis(truth.tilt_rad), rod_z, atol=1e-12)
    assert mujoco.mj_name2id(robot.model, mujoco.mjtObj.mjOBJ_BODY, "pendulum_rod") >= 0
