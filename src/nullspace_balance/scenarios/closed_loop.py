"""The closed loop of a balancing scenario: robot <-> controller, scripted events, log and metrics.

The loop touches the simulator only through `RobotInterface` (read, write, wait_for_next_cycle); the
ground truth (`SimulatedRobot.truth`, per step its views `truth_views`) goes to the log and the
metrics, never to the controller. The per-step signals are written into one preallocated `LogRow`.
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
from nullspace_balance.log import LogRow, TimeSeries
from nullspace_balance.realtime import paused_gc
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


_DEG_PER_RAD = 180.0 / math.pi  # x * this == np.degrees(x), bit for bit


def _signal_layout(n_joints: int) -> dict[str, int]:
    """The signals every closed loop logs per step, and their widths."""
    n = n_joints
    return {
        "t_s": 1,
        "tilt_true_deg": 2,
        "tilt_measured_deg": 2,
        "tilt_estimated_deg": 2,
        "p_world_flange_m": 3,
        "x_d_xy_m": 2,
        "x_d_uncompensated_xy_m": 2,
        "r0_xy_m": 2,
        "u_xy_m_s2": 2,
        "orientation_error_deg": 1,
        "height_change_m": 1,
        "q_rad": n,
        "q_cmd_rad": n,
        "ik_mode": 1,
        "step_time_us": 1,
        "p_world_elbow_m": 3,
        "tau_ext_true_nm": n,
        "stopped": 1,
    }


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
    # the per-step signals: one preallocated row, filled in place (no per-step dict or truth copy)
    n = robot.description.n_joints
    row = LogRow(_signal_layout(n), capacity=n_cycles)
    values, slot = row.values, row.slot
    i_t, i_ori, i_height = slot("t_s"), slot("orientation_error_deg"), slot("height_change_m")
    i_mode, i_step_us, i_stopped = slot("ik_mode"), slot("step_time_us"), slot("stopped")
    i_tilt, i_meas, i_est = (
        row.offset("tilt_true_deg"), row.offset("tilt_measured_deg"), row.offset("tilt_estimated_deg")
    )  # fmt: skip
    v_flange, v_q, v_q_cmd = row.view("p_world_flange_m"), row.view("q_rad"), row.view("q_cmd_rad")
    v_x_d, v_x_d_unc = row.view("x_d_xy_m"), row.view("x_d_uncompensated_xy_m")
    v_r0, v_u = row.view("r0_xy_m"), row.view("u_xy_m_s2")
    v_elbow, v_tau_ext = row.view("p_world_elbow_m"), row.view("tau_ext_true_nm")
    views = robot.truth_views()
    rod_axis, R_world_flange = views.rod_axis_world, views.R_world_flange
    p_flange, q_true, p_elbow = views.p_world_flange_m, views.q_rad, views.p_world_elbow_m
    z0 = float(p0[2])
    # R0 @ R_world_flange.T through np.dot into a buffer: the same BLAS call as the matmul, and the
    # trace as np.trace adds the diagonal ((d0 + d1) + d2), without two temporaries per step
    R_flange_T, rot_err = R_world_flange.T, np.empty((3, 3))
    deg = _DEG_PER_RAD
    mode_codes: dict[object, int] = {}
    wall0 = time.perf_counter()
    simulation_error: str | None = None
    video = request.video  # None: no cost in the loop but this check
    if video is not None:
        video.begin(robot)
    T = config.control.sample_time_s
    with paused_gc(config.performance.pause_gc_in_loop):  # no collector pauses in the loop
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
                # = truth().tilt_rad (pendulum.tilt.tilt_from_axis on the rod's axis), on floats
                x, y, z = rod_axis.tolist()
                norm = math.sqrt(x * x + y * y + z * z)
                alpha, beta = math.atan2(-y, z), math.asin(max(-1.0, min(1.0, x / norm)))
                np.dot(R0, R_flange_T, out=rot_err)
                trace = rot_err[0, 0] + rot_err[1, 1] + rot_err[2, 2]
                angle = math.acos(max(-1.0, min(1.0, (trace - 1.0) / 2.0)))
                bal = step.balance
                tilt_measured = frame.tilt_rad
                values[i_t] = robot.time_s
                values[i_tilt] = alpha * deg  # = np.degrees
                values[i_tilt + 1] = beta * deg
                values[i_meas] = tilt_measured[0] * deg
                values[i_meas + 1] = tilt_measured[1] * deg
                values[i_est] = bal.state_alpha[0] * deg
                values[i_est + 1] = bal.state_beta[0] * deg
                v_flange[:] = p_flange
                v_x_d[:] = step.x_d_xy_m
                v_x_d_unc[:] = bal.x_d_xy_m
                v_r0[:] = controller.balance.r0_xy_m
                v_u[:] = bal.u_xy_m_s2
                values[i_ori] = math.degrees(angle)
                values[i_height] = p_flange[2] - z0
                v_q[:] = q_true
                v_q_cmd[:] = step.command.q_target_rad
                mode = step.ik.mode
                code = mode_codes.get(mode)
                if code is None:  # once per mode: Enum.name is slow
                    code = mode_codes[mode] = _MODE_CODE[mode.name.lower()]
                values[i_mode] = code
                values[i_step_us] = step.step_time_us
                v_elbow[:] = p_elbow
                robot.external_joint_torque_into(v_tau_ext)
                values[i_stopped] = float(step.stopped)
                log.append_row(
                    row, None if extra_log is None else extra_log(robot, controller, frame, step)
                )
                if video is not None:
                    video.observe(robot, robot.truth(), T)
                if fallen_at is None and (abs(alpha) > fall_rad or abs(beta) > fall_rad):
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
