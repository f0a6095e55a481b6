"""`baseline`: the paper's constrained least squares against the classic eq. 11 at a joint limit.

The same closed loop (same seed, same plant, same stack) runs twice, once with `ik.method = "qp"`
(eq. 14-20: main task as an equality, joint-step bounds eq. 18) and once with
`ik.method = "pseudoinverse"` (eq. 11: damped J^+ of the main task + nullspace projection of the
subtasks' least-squares step, no bounds, clipped to eq. 18 after the fact). The rod starts at a
large tilt (`pendulum.initial_alpha_deg`, 12 deg here: the main task is fast for the first second)
and the arm starts with its elbow swivelled about 75 deg from `home` (joint 3 about 0.6 rad from its
limit). From `TURN_START_S` a teach device (eq. 23-24) keeps turning the elbow about the
shoulder-wrist axis in the same sense, at `TURN_SPEED_M_S`, which runs joint 3 into its limit while
the rod is still being caught. The QP stops the turn at the soft limit and keeps the main task.

What eq. 11 does here (measured, seed 0; README): its nullspace step is the projection of the
subtasks' combined least-squares step, which is computed without the main task, so it is not the
best nullspace step: at this pose it does not hold the free flange height against the elbow rows
(the height hold's request grows every step), the step runs into joint 3's velocity bound (about
0.43 s), is clipped, the main task is lost, joint 3 reaches its position limit (about 0.97 s) and
the rod falls (about 1.16 s). The control `pseudoinverse_without_turn` (the same start, the device
still) fails the same way: at this pose the turn is not needed to break eq. 11; from `home` (the
nominal `command`, `stabilize`) it balances.

Metrics per method (`qp`, `pseudoinverse`), up to a supervisor stop (after it the arm is brought
to rest and the main task is over): whether the rod fell, clipped steps (eq. 11 only; the
QP's steps satisfy the bounds by construction), steps with a joint beyond its soft or hard limit
(commanded / measured), the smallest distance to a hard limit, the main-task error (largest flange xy error
to the target, IK residual, orientation error over the whole run) and the elbow's turn.
`pseudoinverse_without_turn` is the control: eq. 11 from the same start and tilt, the device
still. The top-level `fell` is the QP's (the study's own criterion: the paper's method balances).
This start pose is the iiwa's (DESIGN.md section 5); another robot needs its own.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.controller.loop import ControlStep, NullspaceBalanceController
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.devices.base import ScriptedDevice
from nullspace_balance.ik.pseudoinverse import CLIPPED_STATUS
from nullspace_balance.log import LogRow
from nullspace_balance.model.build import build_model, robot_spec
from nullspace_balance.plots.balancing import tilt_figure
from nullspace_balance.robot import SensorFrame
from nullspace_balance.scenarios.base import RunRequest, Scenario, ScenarioResult
from nullspace_balance.scenarios.closed_loop import ClosedLoopResult, ExtraColumns, run_closed_loop
from nullspace_balance.sim.plant import SimulatedRobot

METHODS = ("qp", "pseudoinverse")
# home with the elbow turned about 75 deg about the shoulder-wrist axis (flange still upright at
# the home position): joint 3 at -2.35 rad, 0.62 rad from its limit (-2.967)
START_Q_RAD = (0.469, 1.001, -2.351, -0.903, 1.477, -0.648, 0.722)
START_TILT_DEG = 12.0
TURN_START_S = 0.2
TURN_END_S = 2.7
TURN_SPEED_M_S = 0.1  # elbow speed along the turn the device asks for
TURN_SENSE = -1.0  # the sense that continues the start pose's turn (joint 3 toward -2.967)


def _turn_axis(config: Config, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit axis, a point on it): the line from the shoulder (link 2's origin) to the wrist
    (link 6's origin) at q_rad."""
    model = build_model(config)
    data = mujoco.MjData(model)
    spec = robot_spec(config)
    ids = [model.joint(name).qposadr[0] for name in spec.joints]
    data.qpos[ids] = q_rad
    mujoco.mj_kinematics(model, data)
    shoulder = data.xpos[model.body(spec.links[1]).id].copy()
    wrist = data.xpos[model.body(spec.links[5]).id].copy()
    axis = (wrist - shoulder) / np.linalg.norm(wrist - shoulder)
    return axis, shoulder


def _with_method(config: Config, method: str) -> Config:
    ik = config.ik.model_copy(update={"method": method, "priorities": "weighted"})
    return config.model_copy(update={"ik": ik})


def run_method(
    request: RunRequest, method: str, turn_speed_m_s: float = TURN_SPEED_M_S
) -> ClosedLoopResult:
    """One closed loop with `ik.method = method` (the log has `ik_clipped` per step)."""
    config = _with_method(request.config, method)
    q0 = np.array(config.robot.initial_q_rad or robot_spec(config).home_q_rad, dtype=float)
    axis, on_axis = _turn_axis(config, q0)
    elbow = {"p": np.zeros(3)}

    def twist(t_s: float) -> np.ndarray:
        out = np.zeros(6)
        if TURN_START_S <= t_s < TURN_END_S:
            radial = elbow["p"] - on_axis
            tangent = np.cross(axis, radial)
            norm = float(np.linalg.norm(tangent))
            if norm > 1e-9:
                out[:3] = TURN_SENSE * turn_speed_m_s * tangent / norm
        return out

    model = build_model(config)
    ids = [model.joint(name).id for name in robot_spec(config).joints]
    soft_lo = model.jnt_range[ids, 0] + config.ik.position_margin_rad
    soft_hi = model.jnt_range[ids, 1] - config.ik.position_margin_rad
    teach = ScriptedDevice("teach_device", twist, period_s=0.01, start_s=0.0)

    def stack(robot: SimulatedRobot, frame: SensorFrame) -> StackRequest:
        return StackRequest(teach_device=teach)

    views: list[tuple[SimulatedRobot, np.ndarray]] = []  # the plant's elbow position (a view)

    def events(t_s: float, robot: SimulatedRobot, controller: NullspaceBalanceController) -> None:
        if not views or views[0][0] is not robot:
            views[:] = [(robot, robot.truth_views().p_world_elbow_m)]
        elbow["p"] = views[0][1].copy()  # = truth().p_world_elbow_m: the user sees the elbow

    # the extra signals, in place into the loop's row (`ExtraColumns`, no per-step dict)
    names = ("ik_clipped", "ik_clipped_at_limit", "ik_main_task_residual")

    def bind(row: LogRow) -> Callable[..., None]:
        values = row.values
        i_clipped, i_at_limit, i_residual = (row.offset(name) for name in names)

        def write(
            robot: SimulatedRobot,
            controller: NullspaceBalanceController,
            frame: SensorFrame,
            step: ControlStep,
        ) -> None:
            status = step.ik.solver_status
            clipped = status.startswith(CLIPPED_STATUS)
            at_limit = False
            if clipped:  # a clipped joint that ends on its soft limit: the position part of eq. 18
                joints = [int(j) - 1 for j in status[status.index("[") + 1 : -1].split(",")]
                q = step.command.q_target_rad
                at_limit = bool(
                    np.any(np.abs(q[joints] - soft_lo[joints]) < 1e-9)
                    or np.any(np.abs(q[joints] - soft_hi[joints]) < 1e-9)
                )
            values[i_clipped] = float(clipped)
            values[i_at_limit] = float(at_limit)
            values[i_residual] = float(step.ik.main_task_residual)

        return write

    extra = ExtraColumns(dict.fromkeys(names, 1), bind)

    return run_closed_loop(
        dataclasses.replace(request, config=config),  # with its recorder and video
        stack=stack, events=events, extra_log=extra,
    )  # fmt: skip


def _first_time_s(t_s: np.ndarray, mask: np.ndarray) -> float:
    hits = np.flatnonzero(mask)
    return float(t_s[hits[0]]) if hits.size else math.nan


def method_metrics(result: ClosedLoopResult, config: Config) -> dict[str, Any]:
    """What the study reports for one method (see the module text)."""
    full = result.log
    stopped = np.flatnonzero(full["stopped"] > 0.0)
    end = int(stopped[0]) if stopped.size else len(full)  # the main task ends with a stop
    log = {key: value[:end] for key, value in full.signals.items()} if end > 0 else full.signals
    q = log["q_rad"]
    q_cmd = log["q_cmd_rad"]
    spec = robot_spec(config)
    model = build_model(config)
    ids = [model.joint(name).id for name in spec.joints]
    q_min = model.jnt_range[ids, 0]
    q_max = model.jnt_range[ids, 1]
    margin = config.ik.position_margin_rad
    beyond_soft = (q_cmd < q_min + margin - 1e-9) | (q_cmd > q_max - margin + 1e-9)
    at_soft = (np.abs(q_cmd - (q_min + margin)) < 1e-6) | (np.abs(q_cmd - (q_max - margin)) < 1e-6)
    beyond_hard = (q < q_min) | (q > q_max)
    tilt = full["tilt_true_deg"]
    pos_err = np.linalg.norm(log["p_world_flange_m"][:, :2] - log["x_d_xy_m"], axis=1)
    elbow = log["p_world_elbow_m"]
    residual = log["ik_main_task_residual"]
    finite = np.isfinite(residual)
    modes = log["ik_mode"]
    return {
        "fell": bool(np.max(np.abs(tilt)) > config.control.fall_threshold_deg),
        "fell_at_s": _first_time_s(
            full["t_s"], np.max(np.abs(tilt), axis=1) > config.control.fall_threshold_deg
        ),
        "tilt_max_deg": float(np.max(np.hypot(tilt[:, 0], tilt[:, 1]))),
        "clipped_steps": int(np.sum(log["ik_clipped"])),
        "first_clip_s": _first_time_s(log["t_s"], log["ik_clipped"] > 0.0),
        "clipped_steps_at_joint_limit": int(np.sum(log["ik_clipped_at_limit"])),
        "first_clip_at_joint_limit_s": _first_time_s(log["t_s"], log["ik_clipped_at_limit"] > 0.0),
        "steps_before_stop": len(q),
        "commanded_steps_beyond_soft_limit": int(np.sum(beyond_soft.any(axis=1))),
        "commanded_steps_at_soft_limit": int(np.sum(at_soft.any(axis=1))),
        "steps_beyond_hard_limit": int(np.sum(beyond_hard.any(axis=1))),
        "hard_limit_margin_min_rad": float(np.min(np.minimum(q - q_min, q_max - q))),
        "flange_height_drift_max_m": float(np.max(np.abs(log["height_change_m"]))),
        "main_task_position_error_max_mm": 1e3 * float(np.max(pos_err)),
        "main_task_position_error_rms_mm": 1e3 * float(np.sqrt(np.mean(pos_err**2))),
        "main_task_orientation_error_max_deg": float(np.max(log["orientation_error_deg"])),
        "ik_main_task_residual_max": float(np.max(residual[finite])) if finite.any() else math.inf,
        "elbow_turn_m": float(np.max(np.linalg.norm(elbow - elbow[0], axis=1))),
        "ik_modes": {
            name: int(np.sum(modes == code)) for code, name in enumerate(("hard", "soft", "hold"))
        },
        "stop_reason": result.stop_reason,
        "simulated_time_s": result.simulated_time_s,
    }


def run_baseline(request: RunRequest) -> ScenarioResult:
    """Both methods, same seed; metrics nested per method, the QP's `fell` at the top."""
    metrics: dict[str, Any] = {}
    figures = {}
    logs = {}
    for method in METHODS:
        result = run_method(request, method)
        metrics[method] = method_metrics(result, request.config)
        logs[method] = result.log
        figures[f"tilt_{method}"] = tilt_figure(result.log, f"Tilt, ik.method = {method}")
    # the control: eq. 11 from the same start without the turn (the large tilt alone)
    control = run_method(request, "pseudoinverse", turn_speed_m_s=0.0)
    metrics["pseudoinverse_without_turn"] = method_metrics(control, request.config)
    metrics["fell"] = metrics["qp"]["fell"]
    metrics["start_tilt_deg"] = request.config.pendulum.initial_alpha_deg
    return ScenarioResult(metrics=metrics, log=logs["pseudoinverse"], figures=figures)


BASELINE = Scenario(
    name="baseline",
    description=(
        "QP (eq. 14-20) vs pseudo-inverse + nullspace projection (eq. 11): 12 deg start, "
        "the teach device turns the elbow into joint 3's limit."
    ),
    default_duration_s=5.0,
    run=run_baseline,
    config_defaults={
        "pendulum": {"initial_alpha_deg": START_TILT_DEG},
        "robot": {"initial_q_rad": list(START_Q_RAD)},
    },
    min_duration_s=TURN_END_S,
)
