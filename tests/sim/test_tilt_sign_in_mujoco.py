"""The sign convention of eq. 1 in the simulator itself (not on the package's linear model).

Accelerating the pivot along +y makes the rod fall back toward -y: alpha grows; along +x, beta
decreases (the opposite of the paper's literal eq. 1, DESIGN.md sec. 6). The flange is accelerated by
turning joint 1 of the iiwa, whose flange then moves tangentially.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.pendulum.model import RodParameters, alpha_plane, beta_plane
from nullspace_balance.robot import JointCommand
from nullspace_balance.sim.plant import SimulatedRobot

QUIET = [
    "plant.profile=ideal",
    "pendulum.initial_alpha_deg=0",
    "pendulum.initial_beta_deg=0",
    "sensors.tilt_noise_deg=0",
    "sensors.encoder_noise_rad=0",
    "sensors.velocity_noise_rad_s=0",
    "joint_control.velocity_feedforward=true",
]


def _accelerate(q1_start_rad: float, joint1_acc_rad_s2: float) -> tuple[np.ndarray, np.ndarray]:
    """Turn joint 1 with a constant acceleration for 60 ms; return the flange's mean acceleration
    [m/s^2] (x, y) and the rod's true tilt from vertical (alpha, beta) at the end."""
    home = [q1_start_rad, 0.3, 0.0, -0.9, 0.0, -1.2, 0.0]
    robot = SimulatedRobot(load_config(overrides=[*QUIET, f"robot.initial_q_rad={home}"]))
    T = robot.config.control.sample_time_s
    q = np.array(home)
    p = [robot.truth().p_world_flange_m[:2].copy()]
    for k in range(1, 11):
        target = q.copy()
        target[0] += 0.5 * joint1_acc_rad_s2 * (k * T) ** 2
        robot.write(JointCommand(target))
        robot.wait_for_next_cycle()
        p.append(robot.truth().p_world_flange_m[:2].copy())
    t = np.arange(len(p)) * T
    acc = np.polyfit(t, np.array(p), 2)[0] * 2.0  # (x, y) of the fitted parabola
    return acc, robot.truth().tilt_rad


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_pivot_along_y_drives_alpha_along_x_drives_beta(sign: float) -> None:
    rod = RodParameters(length_m=0.5, mass_kg=0.11, gravity_m_s2=9.81)
    # home: the flange at +x, so joint 1 moves it along y
    acc, tilt = _accelerate(0.0, sign * 3.0)
    assert abs(acc[1]) > 1.0 and abs(acc[0]) < 0.3 * abs(acc[1])
    assert np.sign(tilt[0]) == np.sign(acc[1]) == sign  # +y: alpha grows
    assert np.sign(alpha_plane(rod).B[1, 0]) == 1.0  # the model's coupling has that sign
    # joint 1 at +90 deg: the flange at +y, so joint 1 moves it along -x
    acc, tilt = _accelerate(math.pi / 2, sign * 3.0)
    assert abs(acc[0]) > 1.0 and abs(acc[1]) < 0.3 * abs(acc[0])
    assert np.sign(tilt[1]) == -np.sign(acc[0])  # +x: beta decreases
    assert np.sign(beta_plane(rod).B[1, 0]) == -1.0
