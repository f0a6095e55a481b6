"""The controller behind the robot contract only: a stub `RobotInterface` without a physics engine.

The stub's joints reach every target exactly at the end of the period (an ideal position
interface); its rod is the linearised pendulum of eq. 1 driven by the flange's acceleration (from
the commanded configuration's forward kinematics); its torque sensors report the nominal model's
inverse dynamics, so nobody touches the arm. Nothing of sim/ is used.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.controller.loop import NullspaceBalanceController
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.devices.base import ScriptedDevice
from nullspace_balance.model.build import ModelIndex, build_nominal_model, robot_spec
from nullspace_balance.robot import JointCommand, RobotDescription, RobotInterface, SensorFrame
from nullspace_balance.safety.supervisor import StopReason


class StubRobot:
    """An ideal position-controlled arm carrying a linearised rod (eq. 1, MuJoCo signs)."""

    def __init__(self, tilt0_rad: tuple[float, float], tilt_lost_at_s: float = math.inf) -> None:
        self.config = load_config(overrides=["plant.profile=ideal", "compensation.enabled=false"])
        spec = robot_spec(self.config)
        self.model = build_nominal_model(self.config)
        self.data = mujoco.MjData(self.model)
        self.ix = ModelIndex.of(self.model)
        self.T = self.config.control.sample_time_s
        self._description = RobotDescription(
            spec.name, spec.joints, self.ix.q_min_rad, self.ix.q_max_rad,
            spec.qd_max_rad_s, spec.tau_max_nm, self.T,
        )  # fmt: skip
        self.q = spec.home_q_rad.copy()
        self.qd = np.zeros(spec.n_joints)
        self.t_s = 0.0
        rod = self.config.pendulum
        half, inertia = rod.length_m / 2.0, rod.mass_kg * rod.length_m**2 / 3.0
        self.a = self.config.sim.gravity_m_s2 * half * rod.mass_kg / inertia
        self.b = half * rod.mass_kg / inertia
        self.tilt = np.array(tilt0_rad, dtype=float)  # alpha (pairs with y), beta (pairs with x)
        self.tilt_rate = np.zeros(2)
        self.tilt_lost_at_s = tilt_lost_at_s
        self.commands: list[np.ndarray] = []
        self._p_hist = [self._flange(self.q)] * 3

    def _flange(self, q: np.ndarray) -> np.ndarray:
        self.data.qpos[self.ix.arm_qpos] = q
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self.ix.flange_site][:2].copy()

    @property
    def description(self) -> RobotDescription:
        return self._description

    def read(self) -> SensorFrame:
        self.data.qpos[self.ix.arm_qpos] = self.q
        self.data.qvel[self.ix.arm_dof] = self.qd
        self.data.qacc[:] = 0.0
        mujoco.mj_inverse(self.model, self.data)
        lost = self.t_s >= self.tilt_lost_at_s
        return SensorFrame(
            t_s=self.t_s,
            q_rad=self.q.copy(),
            qd_rad_s=self.qd.copy(),
            tau_sensed_nm=self.data.qfrc_inverse[self.ix.arm_dof].copy(),
            tilt_rad=np.full(2, np.nan) if lost else self.tilt.copy(),
            tilt_fresh=not lost,
        )

    def write(self, command: JointCommand) -> None:
        q = np.array(command.q_target_rad, dtype=float)
        self.commands.append(q)
        self.qd = (q - self.q) / self.T
        self.q = q

    def wait_for_next_cycle(self) -> None:
        self._p_hist = [*self._p_hist[1:], self._flange(self.q)]
        p0, p1, p2 = self._p_hist
        u_xy = (p2 - 2.0 * p1 + p0) / self.T**2  # flange acceleration over the last periods
        u = np.array([u_xy[1], u_xy[0]])  # alpha with y (s = +1), beta with x (s = -1)
        sign = np.array([1.0, -1.0])
        n = 6
        for _ in range(n):
            acc = self.a * self.tilt + sign * self.b * u
            self.tilt_rate += acc * self.T / n
            self.tilt += self.tilt_rate * self.T / n
        self.t_s += self.T


def _run(robot: StubRobot, steps: int, request: StackRequest | None = None) -> list:
    io: RobotInterface = robot
    controller = NullspaceBalanceController(robot.config, io.description)
    controller.reset(io.read())
    controller.install(request or StackRequest())
    out = []
    for _ in range(steps):
        step = controller.step(io.read())
        io.write(step.command)
        io.wait_for_next_cycle()
        out.append(step)
    return out


def test_balances_a_linear_rod_on_an_ideal_arm() -> None:
    robot = StubRobot((math.radians(4.0), math.radians(-2.0)))
    steps = _run(robot, 500)
    assert max(abs(x) for x in np.degrees(robot.tilt)) < 0.3
    assert all(s.stop_reason is StopReason.NONE for s in steps)
    commands = np.array(robot.commands)
    d = robot.description
    assert np.all(np.isfinite(commands))
    assert np.all((commands >= d.q_min_rad) & (commands <= d.q_max_rad))
    speed = np.abs(np.diff(commands, axis=0)) / robot.T
    assert np.all(speed <= d.qd_max_rad_s * robot.config.ik.velocity_scale + 1e-9)


def test_a_lost_tilt_sensor_stops_and_holds_the_arm() -> None:
    robot = StubRobot((math.radians(2.0), 0.0), tilt_lost_at_s=1.0)
    steps = _run(robot, 250)
    stops = [k for k, s in enumerate(steps) if s.stopped]
    first = stops[0]
    assert steps[first].stop_reason is StopReason.TILT_SENSOR_STALE
    assert 1.0 <= first * robot.T <= 1.0 + 7 * robot.T
    held = np.array(robot.commands[first:])
    assert np.all(held == held[0])


@pytest.mark.parametrize("offset_m", [0.12, 0.4])
def test_a_tracked_obstacle_reaches_the_subtasks_through_the_controller(offset_m: float) -> None:
    """The stack factory's avoidance gets its distances from the controller's tracker: a near
    obstacle pushes the elbow away, a far one leaves the arm where it is."""
    robot = StubRobot((0.0, 0.0))
    elbow_site = robot.ix.elbow_site
    robot._flange(robot.q)
    elbow0 = robot.data.site_xpos[elbow_site].copy()
    obstacle = elbow0 + np.array([0.0, offset_m, 0.0])
    tracker = ScriptedDevice("tracker", lambda t: obstacle, period_s=0.006)
    _run(robot, 100, StackRequest(tracker=tracker))
    robot._flange(robot.q)
    moved = float(np.linalg.norm(robot.data.site_xpos[elbow_site] - elbow0))
    if offset_m < robot.config.interaction.avoidance_influence_m:
        assert moved > 0.02
        assert np.linalg.norm(robot.data.site_xpos[elbow_site] - obstacle) > offset_m
    else:
        assert moved < 1e-3
