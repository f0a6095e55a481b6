"""Faults of DESIGN.md section 10 in the closed loop: the controller never sends NaN, never leaves
the joint limits, and says why it stopped."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from nullspace_balance.config import EXACT_PLANT_OVERRIDES, load_config
from nullspace_balance.controller.loop import NullspaceBalanceController
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.errors import SimulationError
from nullspace_balance.robot import JointCommand, SensorFrame
from nullspace_balance.safety.supervisor import StopReason, Supervisor, SupervisorSettings
from nullspace_balance.sim.plant import SimulatedRobot


def _loop(
    robot: SimulatedRobot, controller: NullspaceBalanceController, seconds: float, corrupt=None
):
    steps = []
    for k in range(round(seconds / robot.description.sample_time_s)):
        frame = robot.read()
        if corrupt is not None:
            frame = corrupt(k, frame)
        step = controller.step(frame)
        assert np.all(np.isfinite(step.command.q_target_rad))
        d = robot.description
        assert np.all(step.command.q_target_rad >= d.q_min_rad)
        assert np.all(step.command.q_target_rad <= d.q_max_rad)
        robot.write(step.command)
        robot.wait_for_next_cycle()
        steps.append(step)
    return steps


def _setup(overrides: list[str] | None = None) -> tuple[SimulatedRobot, NullspaceBalanceController]:
    config = load_config(overrides=[*EXACT_PLANT_OVERRIDES, *(overrides or [])])
    robot = SimulatedRobot(config, seed=0)
    controller = NullspaceBalanceController(config, robot.description)
    frame = robot.read()
    controller.reset(frame)
    controller.install(StackRequest())
    return robot, controller


def test_short_tilt_dropouts_are_bridged_by_the_observer() -> None:
    robot, controller = _setup()

    def drop_every_fourth(k: int, frame: SensorFrame) -> SensorFrame:
        if k % 4 == 3:
            return dataclasses.replace(frame, tilt_rad=np.full(2, np.nan), tilt_fresh=False)
        return frame

    steps = _loop(robot, controller, 4.0, drop_every_fourth)
    assert not steps[-1].stopped
    assert abs(robot.truth().tilt_rad).max() < np.radians(0.5)


def test_lost_tilt_sensor_stops_and_holds_the_arm() -> None:
    robot, controller = _setup()

    def lose_after_2s(k: int, frame: SensorFrame) -> SensorFrame:
        if frame.t_s >= 2.0:
            return dataclasses.replace(frame, tilt_rad=np.full(2, np.nan), tilt_fresh=False)
        return frame

    steps = _loop(robot, controller, 2.5, lose_after_2s)
    stopped = [s for s in steps if s.stopped]
    assert stopped and stopped[0].stop_reason is StopReason.TILT_SENSOR_STALE
    # it stopped within a few cycles of the loss and then held the same target
    first = next(i for i, s in enumerate(steps) if s.stopped)
    assert 2.0 <= first * 0.006 <= 2.0 + 7 * 0.006
    held = np.array([s.command.q_target_rad for s in stopped])
    assert np.ptp(held, axis=0).max() == 0.0


def test_fallen_rod_stops_balancing() -> None:
    # the joint loop is too slow to balance this rod: it falls, and the supervisor says so
    robot, controller = _setup(
        ["joint_control.bandwidth_hz=0.5", "joint_control.velocity_feedforward=false"]
    )
    steps = _loop(robot, controller, 3.0)
    assert steps[-1].stopped and steps[-1].stop_reason is StopReason.PENDULUM_FALLEN


def test_supervisor_never_passes_nan_or_limits() -> None:
    config = load_config(overrides=EXACT_PLANT_OVERRIDES)
    robot = SimulatedRobot(config, seed=0)
    d = robot.description
    sup = Supervisor(d, SupervisorSettings(fall_threshold_rad=0.26, max_non_finite_cycles=2))
    q0 = robot.truth().q_rad
    sup.reset(q0)
    out = sup.check(np.full(7, np.nan), np.zeros(2), 0)
    np.testing.assert_array_equal(out.command.q_target_rad, q0)  # the last good command
    far = d.q_max_rad + 1.0
    out = sup.check(far, np.zeros(2), 0)
    assert out.clipped and np.all(out.command.q_target_rad <= d.q_max_rad)
    for _ in range(3):
        out = sup.check(np.full(7, np.inf), np.zeros(2), 0)
    assert out.stopped and out.reason is StopReason.NON_FINITE_COMMAND
    assert np.all(np.isfinite(out.command.q_target_rad))


def test_compiled_check_decides_as_the_numpy_check(kernels: str) -> None:
    """The supervisor on the `kernels` path against the numpy one on the same proposals: inside
    and beyond the limits, NaN and inf entries, torques around the reflex limit (with and without
    a torque), a fallen tilt, stale cycles: the same verdicts and the same commands, bit for bit."""
    from nullspace_balance.robot import RobotDescription

    d = RobotDescription(
        name="arm", joint_names=tuple(f"j{i}" for i in range(7)),
        q_min_rad=np.full(7, -2.0), q_max_rad=np.full(7, 2.0), qd_max_rad_s=np.full(7, 2.0),
        tau_max_nm=np.full(7, 50.0), sample_time_s=0.006,
    )  # fmt: skip
    settings = SupervisorSettings(fall_threshold_rad=0.26, reflex_torque_nm=10.0)
    rng = np.random.default_rng(7)
    cases = []
    for k in range(300):
        q = rng.uniform(-2.5, 2.5, 7) if k % 3 else rng.uniform(-1.9, 1.9, 7)
        if k % 41 == 3:
            q[k % 7] = (np.nan, np.inf, -np.inf)[k % 3]
        tau = rng.uniform(-10.5, 10.5, 7) if k % 5 == 0 else rng.uniform(-9.0, 9.0, 7)
        if k % 53 == 7:
            tau[2] = np.nan
        tilt = np.array([0.3 if k % 97 == 50 else 0.01, 0.0])
        cases.append((q, tilt, 6 if k % 89 == 60 else 0, None if k % 7 == 1 else tau))
    ref = Supervisor(d, settings)
    sup = Supervisor(d, settings, kernels=kernels)
    by_step = Supervisor(d, settings, kernels=kernels)  # check_step: q_cmd + dq, plane states
    assert (sup._kernel is not None) == (kernels == "numba")  # the path asked for runs
    for s in (ref, sup, by_step):
        s.reset(np.zeros(7))
    reasons = set()
    for q, tilt, stale, tau in cases:
        if ref.stopped:
            for s in (ref, sup, by_step):
                s.reset(np.zeros(7))
        dq = rng.uniform(-0.05, 0.05, 7)
        q_cmd = q - dq
        q = q_cmd + dq  # what check_step proposes
        a, b = ref.check(q, tilt, stale, tau), sup.check(q, tilt, stale, tau)
        c = by_step.check_step(
            q_cmd, dq, np.array([tilt[0], 0.1, 0.0, 0.0]), np.array([tilt[1], -0.1, 0.0, 0.0]),
            stale, np.zeros(7) if tau is None else tau,
        )  # fmt: skip
        for other in (b, c):
            np.testing.assert_array_equal(other.command.q_target_rad, a.command.q_target_rad)
            assert (other.stopped, other.reason, other.clipped) == (a.stopped, a.reason, a.clipped)
        reasons.add(a.reason if a.stopped else ("clipped" if a.clipped else "passed"))
    assert {"clipped", "passed", StopReason.EXCESSIVE_FORCE, StopReason.PENDULUM_FALLEN,
            StopReason.TILT_SENSOR_STALE} <= reasons  # fmt: skip


def test_diverging_simulation_raises_a_clear_error() -> None:
    robot = SimulatedRobot(
        load_config(overrides=[*EXACT_PLANT_OVERRIDES, "pendulum.locked=true"]), seed=0
    )
    robot.data.qvel[0] = 1e12  # an absurd state, as after a numerical blow-up
    with pytest.raises(SimulationError, match="diverged"):
        for _ in range(5):
            robot.write(JointCommand(robot.truth().q_rad))
            robot.wait_for_next_cycle()
    assert mujoco.mjtWarning.mjWARN_BADQVEL is not None


@pytest.mark.acceptance
def test_a_diverging_run_keeps_its_log_and_exits_1(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import json

    from typer.testing import CliRunner

    from nullspace_balance.cli import app

    out = tmp_path / "div"
    sets = [*EXACT_PLANT_OVERRIDES, "sim.timestep_s=0.003", "joint_control.bandwidth_hz=100"]
    args = ["run", "stabilize", "--out", str(out), "--duration", "2"]
    result = CliRunner().invoke(app, args + [a for s in sets for a in ("--set", s)])
    assert result.exit_code == 1
    metrics = json.loads((out / "metrics.json").read_text())
    assert "diverged" in metrics["simulation_error"]
    assert 0.0 < metrics["simulated_time_s"] < 2.0
    assert len((out / "timeseries.csv").read_text().splitlines()) > 10  # the log up to then
