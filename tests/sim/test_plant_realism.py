"""The realistic plant ([plant]): a robot that is not its model, seeded and bounded."""

from __future__ import annotations

import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.model.build import build_model, build_nominal_model
from nullspace_balance.robot import JointCommand
from nullspace_balance.sim.plant import SimulatedRobot

QUIET = [
    "sensors.torque_noise_nm=0",
    "sensors.velocity_noise_rad_s=0",
    "sensors.encoder_noise_rad=0",
]


def _link_masses(robot: SimulatedRobot) -> np.ndarray:
    return robot.model.body_mass[robot.index.arm_bodies]


def test_ideal_plant_equals_the_published_model() -> None:
    robot = SimulatedRobot(load_config(overrides=["plant.profile=ideal"]))
    published = build_model(robot.config)
    np.testing.assert_array_equal(robot.model.body_mass, published.body_mass)
    np.testing.assert_array_equal(robot.model.dof_damping, 0.0)
    np.testing.assert_array_equal(robot.model.dof_armature, 0.0)


def test_link_errors_are_seeded_and_bounded() -> None:
    nominal = build_nominal_model(load_config()).body_mass[
        SimulatedRobot(load_config()).index.arm_bodies
    ]
    a = _link_masses(SimulatedRobot(load_config()))
    b = _link_masses(SimulatedRobot(load_config(), seed=7))  # sensor seed: same model error
    c = _link_masses(SimulatedRobot(load_config(overrides=["plant.model_error_seed=1"])))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    ratio = a / nominal
    assert np.all(np.abs(ratio - 1.0) <= 0.05 + 1e-12)
    assert np.max(np.abs(ratio - 1.0)) > 0.01  # the error is really there
    ten = _link_masses(SimulatedRobot(load_config(overrides=["plant.link_mass_error_percent=10"])))
    assert np.all(np.abs(ten / nominal - 1.0) <= 0.10 + 1e-12)


def test_torque_sensor_offsets_are_constant_and_bounded() -> None:
    with_offset = SimulatedRobot(load_config(overrides=QUIET)).read().tau_sensed_nm
    zero = (
        SimulatedRobot(load_config(overrides=[*QUIET, "plant.torque_sensor_offset_nm=0"]))
        .read()
        .tau_sensed_nm
    )
    offset = with_offset - zero
    assert np.all(np.abs(offset) <= 0.3) and np.max(np.abs(offset)) > 0.05


@pytest.mark.parametrize("speed_rad_s", [0.3, -0.3])
def test_friction_is_motor_side_of_the_torque_sensor(speed_rad_s: float) -> None:
    """Joint 1 turning at constant speed: the sensor (link side) does not see the friction, the
    motor command does: tau_commanded - tau_sensed = b qd + F_c sign(qd) (viscous 0.5, Coulomb 1)."""
    config = load_config(
        overrides=[*QUIET, "plant.torque_sensor_offset_nm=0", "plant.link_mass_error_percent=0"]
    )
    robot = SimulatedRobot(config)
    q = robot.read().q_rad.copy()
    T = config.control.sample_time_s
    gaps = []
    for k in range(200):
        q = q.copy()
        q[0] += speed_rad_s * T
        robot.write(JointCommand(q))
        robot.wait_for_next_cycle()
        frame = robot.read()
        if k > 120:
            assert frame.tau_commanded_nm is not None
            gaps.append(frame.tau_commanded_nm[0] - frame.tau_sensed_nm[0])
    expected = 0.5 * speed_rad_s + 1.0 * np.sign(speed_rad_s)
    assert np.mean(gaps) == pytest.approx(expected, abs=0.03)
