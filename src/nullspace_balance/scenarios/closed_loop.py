"""The closed loop of a balancing scenario: robot <-> controller, scripted events, log and metrics.

The loop touches the simulator only through `RobotInterface` (read, write, wait_for_next_cycle); the
ground truth (`SimulatedRobot.truth`) goes to the log and the metrics, never to the controller.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nullspace_balance.controller.loop import ControlStep, NullspaceBalanceController
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.errors import SimulationError
from nullspace_balance.log import TimeSeries
from nullspace_balance.robot import RobotInterface, SensorFrame
from nullspace_balance.scenarios.base import RunRequest
from nullspace_balance.sim.plant import SimulatedRobot

SETTLE_THRESHOLD_DEG = 0.5
_MODE_CODE = {"hard": 0, "soft": 1, "hold": 2}

# Called once per control step before the sensors are read: scripted user, devices, disturbances.
EventHook = Callable[[float, SimulatedRobot, NullspaceBalanceController], None]
# Extra signals to log per step, from the plant's truth and what the controller saw and decided.
ExtraLog = Callable[
    [SimulatedRobot, NullspaceBalanceController, SensorFrame, ControlStep], dict[str, Any]
]
# The interactions of a run, given the plant (e.g. for a tracker of its mocap obstacles) and the
# frame the controller was reset with.
StackFactory = Callable[[SimulatedRobot, SensorFrame], StackRequest]


def base_stack(robot: SimulatedRobot, frame: SensorFrame) -> StackRequest:
    """The stack every scenario starts from: minimum norm, height hold, optional joint limits."""
    return StackRequest()


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """The run's time series and the controller's end state."""

    log: TimeSeries
    mode_counts: dict[str, int]
    stop_reason: str
    wall_time_s: float
    simulated_time_s: float
    simulation_error: str | None = None  # the run ended early: the physics diverged


def run_closed_loop(
    request: RunRequest,
    *,
    stack: StackFactory = base_stack,
    events: EventHook | None = None,
    extra_log: ExtraLog | None = None,
    robot_wrapper: Callable[[SimulatedRobot], RobotInterface] | None = None,
) -> ClosedLoopResult:
    """Run the balancing loop for `request.duration_s` and log truth and controller signals.

    `robot_wrapper` puts something between the plant and the controller (e.g. fault injection):
    the controller talks to what it returns, the log reads the plant's truth."""
    config = request.config
    robot = SimulatedRobot(config, seed=request.seed)
    io: RobotInterface = robot if robot_wrapper is None else robot_wrapper(robot)
    controller = NullspaceBalanceController(config, robot.description)
    frame = io.read()
    controller.reset(frame)
    controller.install(stack(robot, frame))
    p0 = robot.truth().p_world_flange_m
    R0 = robot.truth().R_world_flange
    log = request.new_log()  # streamed to the run folder when run from the CLI
    n_cycles = round(request.duration_s / config.control.sample_time_s)
    fall_rad = math.radians(config.control.fall_threshold_deg)
    stop_after_fall = round(1.0 / config.control.sample_time_s)
    fallen_at: int | None = None
    wall0 = time.perf_counter()
    simulation_error: str | None = None
    video = request.video  # None: no cost in the loop but this check
    if video is not None:
        video.begin(robot)
    T = config.control.sample_time_s
    try:
        for k in range(n_cycles):
            if events is not None:
                events(k * T, robot, controller)
            frame = io.read()
            step = controller.step(frame)
            io.write(step.command)
            try:
                io.wait_for_next_cycle()
            except SimulationError as exc:  # keep what was logged, say why it ended
                simulation_error = str(exc)
                break
            truth = robot.truth()
            rot_err = R0 @ truth.R_world_flange.T
            angle = math.acos(max(-1.0, min(1.0, (np.trace(rot_err) - 1.0) / 2.0)))
            signals = dict(
                t_s=truth.t_s,
                tilt_true_deg=np.degrees(truth.tilt_rad),
                tilt_measured_deg=np.degrees(frame.tilt_rad),
                tilt_estimated_deg=np.degrees(
                    [step.balance.state_alpha[0], step.balance.state_beta[0]]
                ),
                p_world_flange_m=truth.p_world_flange_m,
                x_d_xy_m=step.x_d_xy_m,
                x_d_uncompensated_xy_m=step.balance.x_d_xy_m,
                r0_xy_m=controller.balance.r0_xy_m,
                u_xy_m_s2=step.balance.u_xy_m_s2,
                orientation_error_deg=math.degrees(angle),
                height_change_m=truth.p_world_flange_m[2] - p0[2],
                q_rad=truth.q_rad,
                q_cmd_rad=step.command.q_target_rad,
                ik_mode=_MODE_CODE[step.ik.mode.name.lower()],
                step_time_us=step.step_time_us,
                p_world_elbow_m=truth.p_world_elbow_m,
                tau_ext_true_nm=truth.tau_ext_true_nm,
                stopped=float(step.stopped),
            )
            if extra_log is not None:
                signals.update(extra_log(robot, controller, frame, step))
            log.append(**signals)
            if video is not None:
                video.observe(robot, truth, T)
            if fallen_at is None and float(np.max(np.abs(truth.tilt_rad))) > fall_rad:
                fallen_at = k
            if fallen_at is not None and k - fallen_at > stop_after_fall:
                break
    finally:
        if video is not None:
            video.end(robot)
    wall = time.perf_counter() - wall0
    if simulation_error is not None and len(log) == 0:
        raise SimulationError(simulation_error)  # nothing was logged that could be kept
    return ClosedLoopResult(
        log=TimeSeries(log.arrays()),
        mode_counts=dict(controller.mode_counts),
        stop_reason=controller.supervisor.reason.value,
        wall_time_s=wall,
        simulated_time_s=float(log.arrays()["t_s"][-1]) if len(log) else 0.0,
        simulation_error=simulation_error,
    )


def settling_time_s(t_s: np.ndarray, tilt_norm_deg: np.ndarray, threshold_deg: float) -> float:
    """First time after which the tilt stays below `threshold_deg` (inf if it never does)."""
    above = np.nonzero(tilt_norm_deg >= threshold_deg)[0]
    if above.size == 0:
        return 0.0
    last = int(above[-1])
    if last == len(t_s) - 1:
        return math.inf
    return float(t_s[last + 1])


def balancing_metrics(result: ClosedLoopResult, fall_threshold_deg: float) -> dict[str, Any]:
    """The metrics every balancing scenario writes (issue "Balancing")."""
    log = result.log
    t = log["t_s"]
    tilt = log["tilt_true_deg"]
    tilt_norm = np.hypot(tilt[:, 0], tilt[:, 1])
    t_settle = settling_time_s(t, tilt_norm, SETTLE_THRESHOLD_DEG)
    after = t >= t_settle if math.isfinite(t_settle) else np.zeros_like(t, dtype=bool)
    last5 = t >= t[-1] - 5.0
    flange_xy = log["p_world_flange_m"][:, :2]
    excursion = np.linalg.norm(flange_xy - log["r0_xy_m"], axis=1)
    # the target x_d issued at step k is due at the end of that period: compare with the truth then
    pos_err = np.linalg.norm(flange_xy - log["x_d_xy_m"], axis=1)
    modes = log["ik_mode"]
    fell = bool(np.max(np.abs(tilt)) > fall_threshold_deg)

    def masked_max(values: np.ndarray, mask: np.ndarray) -> float:
        return float(np.max(values[mask])) if np.any(mask) else math.nan

    return {
        "settling_time_s": t_settle,
        "tilt_rms_deg_last_5s": float(np.sqrt(np.mean(tilt_norm[last5] ** 2))),
        "tilt_max_deg_after_settle": masked_max(tilt_norm, after),
        "tcp_max_excursion_m": float(np.max(excursion)),
        "main_task_position_error_max_mm": 1e3 * masked_max(pos_err, after),
        "main_task_orientation_error_max_deg": masked_max(log["orientation_error_deg"], after),
        "ee_height_drift_m": float(np.max(np.abs(log["height_change_m"]))),
        "fell": fell,
        "stop_reason": result.stop_reason,
        "ik_modes": {name: int(np.sum(modes == code)) for name, code in _MODE_CODE.items()},
        "control_step_us_median": float(np.median(log["step_time_us"])),
        "real_time_factor": result.simulated_time_s / result.wall_time_s,
        "simulated_time_s": result.simulated_time_s,
        **({"simulation_error": result.simulation_error} if result.simulation_error else {}),
    }
