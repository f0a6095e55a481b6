"""Closed-loop physics of the plant: torque sensors, holding, the rod's unstable pole, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from nullspace_balance.config import EXACT_PLANT_OVERRIDES, load_config
from nullspace_balance.model.build import build_model
from nullspace_balance.robot import JointCommand
from nullspace_balance.scenarios.base import RunRequest
from nullspace_balance.scenarios.hold import HOLD, fit_step_bandwidth, second_order_step
from nullspace_balance.sim.joint_controller import ComputedTorqueController, JointGains
from nullspace_balance.sim.plant import SimulatedRobot, tilt_growth_rate_1_s


def _hold(robot: SimulatedRobot, q: np.ndarray, seconds: float) -> None:
    for _ in range(round(seconds / robot.description.sample_time_s)):
        robot.write(JointCommand(q))
        robot.wait_for_next_cycle()


def test_torque_sensor_reads_link_side_torque_minus_jt_f() -> None:
    config = load_config(overrides=[*EXACT_PLANT_OVERRIDES, "pendulum.locked=true"])
    robot = SimulatedRobot(config, seed=5)
    q_home = robot.truth().q_rad
    force_n = np.array([3.0, 20.0, -5.0])
    robot.apply_force("push", "link4", force_n, np.array([0.0, 0.1, 0.0]))
    _hold(robot, q_home, 2.0)  # let the PD settle
    nominal = ComputedTorqueController(
        build_model(config), JointGains.from_config(config.joint_control), np.full(7, 1e9)
    )
    samples = []
    for _ in range(200):
        frame = robot.read()
        tau_nom = nominal.torque(frame.q_rad, np.zeros(7), frame.q_rad, np.zeros(7))
        samples.append(frame.tau_sensed_nm - tau_nom)
        robot.write(JointCommand(q_home))
        robot.wait_for_next_cycle()
    tau_ext = np.mean(samples, axis=0)
    truth = robot.truth()
    assert np.linalg.norm(truth.tau_ext_true_nm) > 3.0  # the push is felt
    np.testing.assert_allclose(tau_ext, -truth.tau_ext_true_nm, atol=0.05)


@pytest.mark.acceptance
def test_hold_scenario_drift_and_bandwidth() -> None:
    config = load_config(overrides=EXACT_PLANT_OVERRIDES, extra=HOLD.config_defaults)
    result = HOLD.run(RunRequest(config=config, seed=0, duration_s=5.0))
    assert result.metrics["flange_drift_max_mm"] < 1.0
    # computed torque + PD with omega_n = 2 pi 10 Hz, zeta = 1: -3 dB bandwidth 0.6436 omega_n
    expected = 0.6436 * 2 * np.pi * config.joint_control.bandwidth_hz
    assert abs(result.metrics["joint_tracking_bandwidth_rad_s"] - expected) < 0.1 * expected


def test_step_fit_recovers_known_second_order() -> None:
    t = np.linspace(0.001, 0.5, 500)
    y = second_order_step(t, 50.0, 0.7)
    bw, wn, zeta = fit_step_bandwidth(t, y)
    assert abs(wn - 50.0) < 0.5 and abs(zeta - 0.7) < 0.01
    # -3 dB bandwidth of omega_n = 50, zeta = 0.7: 50.6 rad/s (closed form)
    assert abs(bw - 50.0 * 1.0119) < 0.5


def test_released_rod_falls_at_the_unstable_pole() -> None:
    config = load_config(
        overrides=[
            *EXACT_PLANT_OVERRIDES,
            "pendulum.initial_alpha_deg=5.0",
            "pendulum.initial_beta_deg=0.0",
        ]
    )
    robot = SimulatedRobot(config, seed=0)
    q_home = robot.truth().q_rad
    alpha0 = robot.truth().tilt_rad[0]
    t, alpha = [], []
    while robot.data.time < 0.3:
        robot.write(JointCommand(q_home))
        robot.wait_for_next_cycle()
        truth = robot.truth()
        t.append(truth.t_s)
        alpha.append(truth.tilt_rad[0])
    # linear regime from rest: alpha(t) = alpha0 cosh(lambda t); fit lambda
    t_arr, ratio = np.array(t), np.array(alpha) / alpha0
    grid = np.linspace(4.0, 7.0, 3001)
    errors = [np.sum((np.cosh(lam * t_arr) - ratio) ** 2) for lam in grid]
    lam_fit = grid[int(np.argmin(errors))]
    lam_theory = tilt_growth_rate_1_s(0.5, 0.11, 9.81)
    assert abs(lam_theory - 5.4249) < 1e-3
    assert abs(lam_fit - lam_theory) < 0.05 * lam_theory


def test_same_seed_same_numbers() -> None:
    config = load_config(overrides=EXACT_PLANT_OVERRIDES)
    frames = []
    for _ in range(2):
        robot = SimulatedRobot(config, seed=42)
        q_home = robot.truth().q_rad
        seq = []
        for _ in range(20):
            f = robot.read()
            seq.append(np.concatenate([f.q_rad, f.tau_sensed_nm, f.tilt_rad]))
            robot.write(JointCommand(q_home))
            robot.wait_for_next_cycle()
        frames.append(np.array(seq))
    np.testing.assert_array_equal(frames[0], frames[1])
    other = SimulatedRobot(config, seed=43).read()
    assert not np.array_equal(other.tilt_rad, frames[0][0][-2:])


def test_tilt_sensor_offset_and_delay() -> None:
    config = load_config(
        overrides=[
            *EXACT_PLANT_OVERRIDES,
            "sensors.tilt_noise_deg=0.0",
            "sensors.tilt_offset_deg=0.5",
            "sensors.tilt_delay_s=0.012",
        ]
    )
    robot = SimulatedRobot(config, seed=0)
    q_home = robot.truth().q_rad
    history = []
    for _ in range(40):
        history.append(robot.truth().tilt_flange_rad.copy())
        frame = robot.read()
        robot.write(JointCommand(q_home))
        robot.wait_for_next_cycle()
    frame = robot.read()
    # 12 ms = two control periods of delay, plus the constant offset
    np.testing.assert_allclose(frame.tilt_rad, history[-1 - 1] + np.radians(0.5), atol=1e-12)
