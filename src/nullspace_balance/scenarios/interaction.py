"""Interactive nullspace motion while balancing (paper sec. 3.2-3.4, figs. 7-9).

`command`: a teach device moves the elbow; `touch`: a person pushes the elbow link (a physical force
in the simulator, sensed only through the joint torque sensors); `avoid`: a tracked sphere moves into
the elbow's path; `interact`: all three at once. Each run is paired with a baseline of the same seed
without the interaction (for `avoid`: the obstacle moves but the subtask is off). The scripts are
written in the frame of the arm's plane at the start pose (`arm_plane.py`; world axes for the iiwa):
x in the plane, horizontal; y its normal; z in the plane, up.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.controller.loop import ControlStep, NullspaceBalanceController
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.devices.base import ScriptedDevice
from nullspace_balance.errors import ScenarioTooShortError
from nullspace_balance.ik.distance import MinimumGeomDistance
from nullspace_balance.kernels import use_numba
from nullspace_balance.log import LogRow
from nullspace_balance.plots.balancing import tilt_figure
from nullspace_balance.plots.interaction import (
    avoidance_figure,
    command_figure,
    touch_figure,
)
from nullspace_balance.robot import SensorFrame
from nullspace_balance.scenarios.arm_plane import ArmPlane, arm_plane
from nullspace_balance.scenarios.base import RunRequest, Scenario, ScenarioResult
from nullspace_balance.scenarios.closed_loop import (
    ClosedLoopResult,
    ExtraColumns,
    balancing_metrics,
    run_closed_loop,
    true_distance_query,
)
from nullspace_balance.sensing.external_torque import external_torque_estimator_from_config
from nullspace_balance.sim.plant import SimulatedRobot

INTERACTION_START_S = 2.0  # the rod has settled by then (stabilize: settling < 1 s)

# command: elbow out by 0.15 m along the plane normal (y of the plane frame), back, then -0.10 m and back
COMMAND_LEGS = ((2.0, 2.0, 0.15), (4.0, 2.0, -0.15), (6.0, 2.0, -0.10), (8.0, 2.0, 0.10))

# touch: 20 N along the plane normal at the robot spec's push point (the elbow link), for 2 s
PUSH_FORCE_N = np.array([0.0, 20.0, 0.0])  # in the plane frame
PUSH_START_S, PUSH_END_S = 2.5, 4.5
AFTER_PUSH_SETTLE_S = 0.2  # the estimate (1/K_O = 20 ms) and the yield's low-pass have settled

# avoid: a 5 cm sphere comes along the plane normal toward the elbow, stops where it would cut links
# 3-5 (and stays clear of the shoulder, which no self motion can move away), then leaves (plane frame)
OBSTACLE_START_OFFSET_M = np.array([0.05, 0.45, 0.05])
OBSTACLE_STOP_OFFSET_M = np.array([0.05, 0.06, 0.05])
OBSTACLE_APPROACH = (2.0, 7.0)  # start, end of the approach [s] (slow: the paper assumes it)
OBSTACLE_LEAVE = (9.0, 11.0)
TRACKER_PERIOD_S = 0.01  # the scripted tracker publishes every 10 ms
TEACH_PERIOD_S = 0.01  # and the teach device


def _smooth_leg_velocity(t_s: float, legs: tuple[tuple[float, float, float], ...]) -> float:
    """Velocity [m/s] of raised-cosine legs (start, duration, displacement)."""
    v = 0.0
    for start, duration, disp in legs:
        if start <= t_s < start + duration:
            v += disp / duration * (1.0 - math.cos(2.0 * math.pi * (t_s - start) / duration))
    return v


def _smooth_step(t_s: float, t0: float, t1: float) -> float:
    """0 before t0, 1 after t1, a cosine ramp between."""
    if t_s <= t0:
        return 0.0
    if t_s >= t1:
        return 1.0
    return 0.5 - 0.5 * math.cos(math.pi * (t_s - t0) / (t1 - t0))


def teach_twist(t_s: float, plane: ArmPlane) -> np.ndarray:
    """The scripted teach device: a world-frame twist [vx, vy, vz, wx, wy, wz] for the elbow."""
    twist = np.zeros(6)
    twist[:3] = plane.to_world(np.array([0.0, _smooth_leg_velocity(t_s, COMMAND_LEGS), 0.0]))
    return twist


def obstacle_position(t_s: float, plane: ArmPlane) -> np.ndarray:
    """The scripted tracker: the sphere's center [m] over time."""
    s_in = _smooth_step(t_s, *OBSTACLE_APPROACH)
    s_out = _smooth_step(t_s, *OBSTACLE_LEAVE)
    return _obstacle_at(s_in, s_out, plane)


def _obstacle_at(s_in: float, s_out: float, plane: ArmPlane) -> np.ndarray:
    """The sphere's center for the ramps' values: start + s_in (stop - start) + s_out (start -
    stop) in the plane, in world coordinates. The offset's entries on floats (numpy's element-wise
    operations, the same IEEE results), the rotation through `to_world`."""
    start, stop = OBSTACLE_START_OFFSET_M.tolist(), OBSTACLE_STOP_OFFSET_M.tolist()
    offset = [a + s_in * (b - a) for a, b in zip(start, stop, strict=True)]
    offset = [o + s_out * (a - b) for o, a, b in zip(offset, start, stop, strict=True)]
    return plane.p_world_elbow_m + plane.to_world(np.array(offset))


def _to_world_rows(plane: ArmPlane, vectors: np.ndarray, kernels: str) -> np.ndarray:
    """`plane.to_world` of every row of `vectors` (k, 3): in one numba call where the kernels are
    selected and numpy's 3 x 3 matvec rounds here as the kernel does
    (`sim.kernels.matvec3_matches_numpy`), else row by row; the same values."""
    out = np.empty_like(vectors)
    if use_numba(kernels):
        from nullspace_balance.sim.kernels import matvec3_matches_numpy

        if matvec3_matches_numpy():
            from nullspace_balance.scenarios.loop_kernels import rotate_rows

            rotate_rows(np.ascontiguousarray(plane.R_world_plane, dtype=float), vectors, out)
            return out
    for k in range(vectors.shape[0]):
        out[k] = plane.to_world(vectors[k])
    return out


def _obstacle_script(
    plane: ArmPlane, times_s: Iterable[float] = (), kernels: str = "python"
) -> Callable[[float], np.ndarray]:
    """`obstacle_position(t, plane)` (read-only), computed beforehand at `times_s` (the closed
    loop's event times and the tracker's sample times: a scripted trajectory is known before the
    run) for all of them at once, else when called. The same values either way: `_obstacle_at`'s
    operations, entry-wise on the ramps' values (one row per distinct pair: the sphere is constant
    before, between and after the ramps)."""
    times = list(times_s)
    ramps = [(_smooth_step(t, *OBSTACLE_APPROACH), _smooth_step(t, *OBSTACLE_LEAVE)) for t in times]
    distinct = list(dict.fromkeys(ramps))
    table: dict[float, np.ndarray] = {}
    if distinct:
        s = np.array(distinct)
        start, stop = OBSTACLE_START_OFFSET_M, OBSTACLE_STOP_OFFSET_M
        offset = start + s[:, :1] * (stop - start)  # = _obstacle_at's, entry by entry
        offset = offset + s[:, 1:] * (start - stop)
        positions = plane.p_world_elbow_m + _to_world_rows(plane, offset, kernels)
        positions.setflags(write=False)
        row = {pair: positions[i] for i, pair in enumerate(distinct)}
        table = {t: row[pair] for t, pair in zip(times, ramps, strict=True)}
    lookup = table.get

    def position(t_s: float) -> np.ndarray:
        value = lookup(t_s)
        if value is None:
            value = obstacle_position(t_s, plane)
            value.setflags(write=False)
        return value

    return position


def _teach_script(
    plane: ArmPlane, times_s: Iterable[float] = (), kernels: str = "python"
) -> Callable[[float], np.ndarray]:
    """`teach_twist(t, plane)`, computed beforehand at `times_s` (the device's sample times) for
    all of them at once (read-only), else when called: `teach_twist`'s operations, the same
    values."""
    times = list(times_s)
    table: dict[float, np.ndarray] = {}
    if times:
        legs = np.zeros((len(times), 3))
        legs[:, 1] = [_smooth_leg_velocity(t, COMMAND_LEGS) for t in times]
        twists = np.zeros((len(times), 6))
        twists[:, :3] = _to_world_rows(plane, legs, kernels)
        twists.setflags(write=False)
        table = {t: twists[i] for i, t in enumerate(times)}
    lookup = table.get

    def twist(t_s: float) -> np.ndarray:
        value = lookup(t_s)
        return teach_twist(t_s, plane) if value is None else value

    return twist


def _event_times_s(duration_s: float, sample_time_s: float) -> list[float]:
    """The times the closed loop calls its events at: k T for k below its cycle count."""
    return [k * sample_time_s for k in range(round(duration_s / sample_time_s))]


def _sample_times_s(duration_s: float, period_s: float) -> list[float]:
    """The sample times of a device publishing every `period_s` from 0 over the run
    (`ScriptedDevice.latest`'s 0 + k period)."""
    return [float(0.0 + k * period_s) for k in range(math.floor(duration_s / period_s) + 2)]


def _last_sample(signal: Callable[[float], np.ndarray]) -> Callable[[float], np.ndarray]:
    """`signal` remembering its last sample (read-only): a device publishing every 10 ms is read
    for the same sample time on consecutive 6 ms control steps."""
    last: list[tuple[float, np.ndarray]] = []

    def sample(t_s: float) -> np.ndarray:
        if last and last[0][0] == t_s:
            return last[0][1]
        value = np.array(signal(t_s), dtype=float)
        value.setflags(write=False)
        last[:] = [(t_s, value)]
        return value

    return sample


@dataclass(frozen=True)
class InteractionPlan:
    """Which interactions are on (the plant events and the subtasks)."""

    command: bool = False
    touch: bool = False
    push: bool = True  # with `touch`: the scripted push (False: the touch subtask, nobody pushing)
    avoid_obstacle_moves: bool = False
    avoid_subtask: bool = False


def run_plan(request: RunRequest, plan: InteractionPlan) -> ClosedLoopResult:
    """One closed-loop run with the interactions of `plan`."""
    config = request.config
    c = config.interaction
    plane = arm_plane(config)
    push_force_n = plane.to_world(PUSH_FORCE_N)
    # the scripts are known before the run: computed beforehand at the times they are read
    duration = request.duration_s
    kernels = config.performance.kernels
    teach_times = _sample_times_s(duration, TEACH_PERIOD_S) if plan.command else []
    twist = _teach_script(plane, teach_times, kernels)
    teach = ScriptedDevice(
        "teach_device", _last_sample(twist), period_s=TEACH_PERIOD_S, start_s=0.0
    )
    if plan.command:  # its samples as a table (`ScriptedDevice.tabulated`: the same values)
        teach = teach.tabulated(duration)
    times = [
        *(
            _event_times_s(duration, config.control.sample_time_s)
            if plan.avoid_obstacle_moves
            else []
        ),
        *(_sample_times_s(duration, TRACKER_PERIOD_S) if plan.avoid_subtask else []),
    ]
    obstacle = _obstacle_script(plane, times, kernels)
    tracker = ScriptedDevice(
        "tracker", _last_sample(obstacle), period_s=TRACKER_PERIOD_S, start_s=0.0
    )
    if plan.avoid_subtask:
        tracker = tracker.tabulated(duration)
    # the controller estimates with `interaction.touch_estimator`; the other kind runs beside it on
    # the same frames, for the comparison of both with the truth
    other_kind = "inverse_dynamics" if c.touch_estimator == "momentum" else "momentum"
    shadow = external_torque_estimator_from_config(config, other_kind)
    # the plant's true arm-obstacle distance for the log (`true_obstacle_distance_m`: links 2..n,
    # obstacle 0, distmax 1 m), built at the first stack, when the plant exists
    true_distance: list[MinimumGeomDistance] = []

    def stack(robot: SimulatedRobot, frame: SensorFrame) -> StackRequest:
        shadow.reset(frame)
        true_distance[:] = [true_distance_query(robot, config.performance.kernels)]
        return StackRequest(
            teach_device=teach if plan.command else None,
            touch=plan.touch,
            tracker=tracker if plan.avoid_subtask else None,
        )

    pushing: list[tuple[SimulatedRobot, bool]] = []  # the push last applied (it persists)

    def events(t_s: float, robot: SimulatedRobot, controller: NullspaceBalanceController) -> None:
        if plan.touch and plan.push:
            on = PUSH_START_S <= t_s < PUSH_END_S
            if not pushing or pushing[0] != (robot, on):  # applied again only when it changes
                spec = robot.spec
                force = push_force_n if on else np.zeros(3)
                robot.apply_force("push", spec.push_body, force, spec.push_point_m)
                pushing[:] = [(robot, on)]
        if plan.avoid_obstacle_moves:
            robot.set_obstacle_position(obstacle(t_s))

    # the extra signals, written in place into the loop's row (`ExtraColumns`): the true
    # obstacle distance (= true_obstacle_distance_m(robot)), the controller's estimate, the other
    names = ("obstacle_distance_m", f"tau_ext_{c.touch_estimator}_nm", f"tau_ext_{other_kind}_nm")
    n = int(np.shape(shadow.estimate_nm)[0])

    def bind(row: LogRow) -> Callable[..., None]:
        v_estimate, v_shadow = row.view(names[1]), row.view(names[2])
        update = shadow.update

        def write(
            robot: SimulatedRobot,
            controller: NullspaceBalanceController,
            frame: SensorFrame,
            step: ControlStep,
        ) -> None:
            v_estimate[:] = step.tau_ext_nm
            v_shadow[:] = update(frame)

        return write

    # the distance column by the loop's row writer (in its compiled call with the truth signals)
    extra = ExtraColumns(
        {names[0]: 1, names[1]: n, names[2]: n}, bind, distance=(names[0], lambda: true_distance[0])
    )
    return run_closed_loop(request, stack=stack, events=events, extra_log=extra)


def interaction_metrics(
    run: ClosedLoopResult, baseline: ClosedLoopResult, config: Config
) -> dict[str, Any]:
    """Balancing metrics plus the nullspace-interaction metrics of issue 4."""
    metrics = balancing_metrics(run, config.control.fall_threshold_deg)
    log, base = run.log, baseline.log
    t = log["t_s"]
    window = t >= INTERACTION_START_S
    elbow = log["p_world_elbow_m"]
    q = log["q_rad"]

    def tilt_rms(series: np.ndarray, mask: np.ndarray) -> float:
        norm = np.hypot(series[mask, 0], series[mask, 1])
        return float(np.sqrt(np.mean(norm**2)))

    n = min(len(t), len(base["t_s"]))
    base_window = base["t_s"][:n] >= INTERACTION_START_S
    metrics.update(rest_metrics(baseline, config))
    metrics.update(
        {
            "elbow_displacement_max_m": float(np.max(np.linalg.norm(elbow - elbow[0], axis=1))),
            "nullspace_joint_motion_rad": float(np.max(np.linalg.norm(q - q[0], axis=1))),
            "tilt_rms_deg_during_interaction": tilt_rms(log["tilt_true_deg"], window),
            "tilt_rms_deg_baseline": tilt_rms(base["tilt_true_deg"][:n], base_window),
            "baseline_main_task_position_error_max_mm": balancing_metrics(
                baseline, config.control.fall_threshold_deg
            )["main_task_position_error_max_mm"],
            "baseline_main_task_orientation_error_max_deg": balancing_metrics(
                baseline, config.control.fall_threshold_deg
            )["main_task_orientation_error_max_deg"],
        }
    )
    return metrics


def rest_metrics(baseline: ClosedLoopResult, config: Config) -> dict[str, Any]:
    """What the arm does with nobody touching it (issue 8), from the same-seed baseline run after it
    settled (t >= INTERACTION_START_S, when the interactions of the paired run start):

    - `tau_ext_rest_max_nm`: the largest |tau_ext| of the controller's estimate over joints and time
      (model error and sensor offsets the estimator has not removed; compare the touch dead-band);
    - `elbow_creep_baseline_m`: the elbow's largest displacement from where it was at that instant.
    """
    log = baseline.log
    settled = log["t_s"] >= INTERACTION_START_S
    if not np.any(settled):
        raise ScenarioTooShortError(
            f"the baseline run ended at {log['t_s'][-1]:.2f} s, before it settled at "
            f"{INTERACTION_START_S} s"
        )
    estimate = log[f"tau_ext_{config.interaction.touch_estimator}_nm"][settled]
    elbow = log["p_world_elbow_m"][settled]
    return {
        "tau_ext_rest_max_nm": float(np.max(np.abs(estimate))),
        "elbow_creep_baseline_m": float(np.max(np.linalg.norm(elbow - elbow[0], axis=1))),
    }


def elbow_creep_after_push_m(run: ClosedLoopResult) -> float:
    """`touch` only (nothing else moves the elbow then): the elbow's largest displacement after the
    push from where it was once the push had ended; a phantom touch keeps the arm yielding."""
    log = run.log
    after = log["t_s"] >= PUSH_END_S + AFTER_PUSH_SETTLE_S
    elbow = log["p_world_elbow_m"][after]
    return float(np.max(np.linalg.norm(elbow - elbow[:1], axis=1), initial=0.0))


def touch_metrics(run: ClosedLoopResult, config: Config) -> dict[str, Any]:
    """Yield direction and the accuracy of both external-torque estimators during the push."""
    log = run.log
    t = log["t_s"]
    if t[-1] < PUSH_END_S:
        raise ScenarioTooShortError(
            f"the run ended at {t[-1]:.2f} s, before the push ends at {PUSH_END_S} s"
        )
    i0 = int(np.searchsorted(t, PUSH_START_S))
    i1 = int(np.searchsorted(t, PUSH_END_S)) - 1
    elbow = log["p_world_elbow_m"]
    disp = elbow[i1] - elbow[i0]
    push_force_n = arm_plane(config).to_world(PUSH_FORCE_N)
    push_dir = push_force_n / np.linalg.norm(push_force_n)
    cos = float(disp @ push_dir / max(np.linalg.norm(disp), 1e-12))
    steady = (t >= PUSH_START_S + 0.1) & (t < PUSH_END_S)
    truth = log["tau_ext_true_nm"]
    # after the push (truth 0 again, estimator settled): a model error the rest offset does not
    # remove reads as a phantom touch at the yielded pose
    after = t >= PUSH_END_S + AFTER_PUSH_SETTLE_S
    estimate = log[f"tau_ext_{config.interaction.touch_estimator}_nm"]
    out: dict[str, Any] = {
        "yield_direction_cos": cos,
        "push_force_n": float(np.linalg.norm(push_force_n)),
        "elbow_yield_during_push_m": float(np.linalg.norm(disp)),
        "tau_ext_after_push_max_nm": float(np.max(np.abs(estimate[after]), initial=0.0)),
    }
    for kind in ("momentum", "inverse_dynamics"):
        # the estimate is in the paper's sign, tau_sens - tau_nom = -J^T F
        err = log[f"tau_ext_{kind}_nm"][steady] + truth[steady]
        out[f"tau_ext_error_rms_nm_{kind}"] = float(np.sqrt(np.mean(err**2)))
    out["tau_ext_error_rms_nm"] = out[f"tau_ext_error_rms_nm_{config.interaction.touch_estimator}"]
    out["touch_estimator"] = config.interaction.touch_estimator
    return out


def _run_pair(
    request: RunRequest, plan: InteractionPlan, baseline_plan: InteractionPlan
) -> tuple[ClosedLoopResult, ClosedLoopResult]:
    return run_plan(request, plan), run_plan(request, baseline_plan)


def run_command(request: RunRequest) -> ScenarioResult:
    """The teach device moves the elbow while balancing (fig. 7)."""
    run, base = _run_pair(request, InteractionPlan(command=True), InteractionPlan())
    metrics = interaction_metrics(run, base, request.config)
    figures = {
        "fig7_command": command_figure(run.log),
        "fig5_tilt": tilt_figure(run.log, "command"),
    }
    return ScenarioResult(metrics=metrics, log=run.log, figures=figures)


def run_touch(request: RunRequest) -> ScenarioResult:
    """A 20 N push on link 4 makes the arm yield through its nullspace (fig. 8). The baseline has
    the touch subtask on and nobody pushing: what a model error alone makes the arm do."""
    run, base = _run_pair(
        request, InteractionPlan(touch=True), InteractionPlan(touch=True, push=False)
    )
    metrics = interaction_metrics(run, base, request.config)
    metrics.update(touch_metrics(run, request.config))
    metrics["elbow_creep_after_push_m"] = elbow_creep_after_push_m(run)
    figures = {"fig8_touch": touch_figure(run.log, PUSH_START_S, PUSH_END_S)}
    return ScenarioResult(metrics=metrics, log=run.log, figures=figures)


def run_avoid(request: RunRequest) -> ScenarioResult:
    """A tracked sphere moves into the elbow's path; the arm avoids it (fig. 9)."""
    run, base = _run_pair(
        request,
        InteractionPlan(avoid_obstacle_moves=True, avoid_subtask=True),
        InteractionPlan(avoid_obstacle_moves=True, avoid_subtask=False),
    )
    metrics = interaction_metrics(run, base, request.config)
    metrics.update(
        {
            "min_obstacle_distance_m": float(np.min(run.log["obstacle_distance_m"])),
            "min_obstacle_distance_without_subtask_m": float(
                np.min(base.log["obstacle_distance_m"])
            ),
            "influence_distance_m": request.config.interaction.avoidance_influence_m,
        }
    )
    figures = {
        "fig9_avoid": avoidance_figure(
            run.log, base.log, request.config.interaction.avoidance_influence_m
        )
    }
    return ScenarioResult(metrics=metrics, log=run.log, figures=figures)


def run_interact(request: RunRequest) -> ScenarioResult:
    """Command, touch and avoidance at once."""
    run, base = _run_pair(
        request,
        InteractionPlan(command=True, touch=True, avoid_obstacle_moves=True, avoid_subtask=True),
        InteractionPlan(avoid_obstacle_moves=True),
    )
    metrics = interaction_metrics(run, base, request.config)
    metrics.update(touch_metrics(run, request.config))
    metrics["min_obstacle_distance_m"] = float(np.min(run.log["obstacle_distance_m"]))
    metrics["influence_distance_m"] = request.config.interaction.avoidance_influence_m
    figures = {
        "fig7_command": command_figure(run.log),
        "fig8_touch": touch_figure(run.log, PUSH_START_S, PUSH_END_S),
        "fig9_avoid": avoidance_figure(
            run.log, base.log, request.config.interaction.avoidance_influence_m
        ),
    }
    return ScenarioResult(metrics=metrics, log=run.log, figures=figures)


COMMAND = Scenario(
    name="command",
    description="Teach device moves the elbow 0.15 m out and back while balancing (fig. 7).",
    default_duration_s=11.0,
    run=run_command,
)
TOUCH = Scenario(
    name="touch",
    description="20 N push on link 4 for 2 s, sensed by the torque sensors: the arm yields (fig. 8).",
    default_duration_s=7.0,
    run=run_touch,
    min_duration_s=PUSH_END_S + 0.1,
)
AVOID = Scenario(
    name="avoid",
    description="A tracked 5 cm sphere moves into the elbow's path; nullspace avoidance (fig. 9).",
    default_duration_s=12.0,
    run=run_avoid,
    min_duration_s=OBSTACLE_APPROACH[1],
)
INTERACT = Scenario(
    name="interact",
    description="Teach device, touch and obstacle avoidance at once while balancing.",
    default_duration_s=11.0,
    run=run_interact,
    min_duration_s=max(PUSH_END_S + 0.1, OBSTACLE_APPROACH[1]),
)
