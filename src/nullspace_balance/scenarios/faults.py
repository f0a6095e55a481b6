"""`faults`: a fault-injection campaign (DESIGN.md section 10). Each case runs `stabilize` with one
fault injected at the robot interface (or a physical disturbance) from 2 s on, and checks the
reaction: ride through it, or stop with the right reason and hold the arm; never a NaN or
out-of-range command, in every case.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from nullspace_balance.controller.loop import NullspaceBalanceController
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.log import TimeSeries
from nullspace_balance.robot import SensorFrame
from nullspace_balance.safety.faults import Fault, FaultKind, FaultyRobot
from nullspace_balance.safety.supervisor import StopReason
from nullspace_balance.scenarios.arm_plane import arm_plane
from nullspace_balance.scenarios.base import RunRequest, Scenario, ScenarioResult
from nullspace_balance.scenarios.closed_loop import run_closed_loop
from nullspace_balance.sim.plant import SimulatedRobot

FAULT_AT_S = 2.0
CASE_DURATION_S = 4.0
KNOCK_FORCE_N = np.array([0.0, 3.0, 0.0])  # on the rod's tip for 0.15 s: too much to catch
KNOCK_DURATION_S = 0.15


@dataclass(frozen=True, eq=False)
class FaultCase:
    """One fault and the reaction DESIGN.md section 10 asks for."""

    name: str
    faults: tuple[Fault, ...]
    expected_stop: StopReason  # NONE: ride through
    max_stop_delay_s: float = math.inf  # a stop must come within this after the fault
    knock_rod: bool = False
    push_n: float = 0.0  # a push on the spec's push point along the arm plane's normal [N]
    with_touch: bool = False  # the touch subtask reads the torque sensors (eq. 25)


T = 0.006
CASES: tuple[FaultCase, ...] = (
    FaultCase(
        "tilt_nan_burst",
        (Fault(FaultKind.TILT_NAN, FAULT_AT_S, FAULT_AT_S + 3 * T),),
        StopReason.NONE,
    ),
    FaultCase(
        "tilt_sensor_lost",
        (Fault(FaultKind.TILT_NAN, FAULT_AT_S),),
        StopReason.TILT_SENSOR_STALE,
        max_stop_delay_s=7 * T,
    ),
    FaultCase(
        "tilt_sensor_frozen",
        (Fault(FaultKind.TILT_FROZEN, FAULT_AT_S),),
        StopReason.TILT_SENSOR_STALE,
        max_stop_delay_s=7 * T,
    ),
    FaultCase(
        "encoder_nan_burst",
        (Fault(FaultKind.ENCODER_NAN, FAULT_AT_S, FAULT_AT_S + 3 * T),),
        StopReason.NONE,
    ),
    FaultCase(
        "torque_spike_with_touch",
        (Fault(FaultKind.TORQUE_SPIKE, FAULT_AT_S, FAULT_AT_S + T, 50.0),),
        StopReason.NONE,
        with_touch=True,
    ),
    FaultCase(
        "commands_dropped_60ms",
        (Fault(FaultKind.COMMAND_DROPPED, FAULT_AT_S, FAULT_AT_S + 10 * T),),
        StopReason.NONE,
    ),
    FaultCase(
        "excessive_push_150N",
        (),
        StopReason.EXCESSIVE_FORCE,
        max_stop_delay_s=0.1,
        push_n=150.0,
        with_touch=True,
    ),
    FaultCase(
        "rod_knocked_over", (), StopReason.PENDULUM_FALLEN, max_stop_delay_s=1.5, knock_rod=True
    ),
)


def run_case(request: RunRequest, case: FaultCase) -> tuple[dict[str, Any], TimeSeries]:
    """One case: its metrics and its log."""
    wrappers: list[FaultyRobot] = []

    def wrap(robot: SimulatedRobot) -> FaultyRobot:
        wrappers.append(FaultyRobot(robot, case.faults))
        return wrappers[-1]

    # the push acts along the normal of the arm's plane at the start pose (world +y for the iiwa)
    push_n = (
        arm_plane(request.config).to_world(np.array([0.0, case.push_n, 0.0]))
        if case.push_n > 0.0
        else np.zeros(3)
    )

    def events(t_s: float, robot: SimulatedRobot, controller: NullspaceBalanceController) -> None:
        if case.push_n > 0.0:
            force = push_n if t_s >= FAULT_AT_S else np.zeros(3)
            robot.apply_force("push", robot.spec.push_body, force, robot.spec.push_point_m)
        if case.knock_rod:
            on = FAULT_AT_S <= t_s < FAULT_AT_S + KNOCK_DURATION_S
            tip = np.array([0.0, 0.0, robot.config.pendulum.length_m])
            robot.apply_force("knock", "pendulum_rod", KNOCK_FORCE_N if on else np.zeros(3), tip)

    def stack(robot: SimulatedRobot, frame: SensorFrame) -> StackRequest:
        return StackRequest(touch=case.with_touch)

    result = run_closed_loop(request, stack=stack, events=events, robot_wrapper=wrap)
    log = result.log
    t, q_cmd = log["t_s"], log["q_cmd_rad"]
    d = SimulatedRobot(request.config).description
    stopped = log["stopped"] > 0.5
    first_stop = float(t[int(np.argmax(stopped))]) if np.any(stopped) else math.nan
    delay = first_stop - FAULT_AT_S if math.isfinite(first_stop) else math.nan
    held = bool(np.all(np.ptp(q_cmd[stopped], axis=0) == 0.0)) if np.any(stopped) else True
    finite = bool(np.all(np.isfinite(q_cmd)))
    within = bool(np.all(q_cmd >= d.q_min_rad) and np.all(q_cmd <= d.q_max_rad))
    step_rad = np.abs(np.diff(q_cmd, axis=0))
    max_step = float(np.max(step_rad / (d.qd_max_rad_s * T)))  # fraction of the velocity limit
    fell = bool(np.max(np.abs(log["tilt_true_deg"])) > request.config.control.fall_threshold_deg)
    reason = result.stop_reason
    reaction_ok = reason == case.expected_stop.value and (
        case.expected_stop is StopReason.NONE
        or (math.isfinite(delay) and delay <= case.max_stop_delay_s)
    )
    metrics = {
        "expected_stop": case.expected_stop.value,
        "stop_reason": reason,
        "stop_delay_s": delay,
        "arm_held_after_stop": held,
        "commands_finite": finite,
        "commands_within_joint_limits": within,
        "max_joint_step_fraction_of_velocity_limit": max_step,
        "fell": fell,
        "injected_frames": wrappers[0].injected_reads if wrappers else 0,
        "dropped_commands": wrappers[0].dropped_writes if wrappers else 0,
        "passed": bool(reaction_ok and held and finite and within and max_step <= 1.0 + 1e-9),
    }
    return metrics, log


def faults_figure(logs: dict[str, TimeSeries]) -> Figure:
    """Tilt of every case, the fault time marked."""
    fig = Figure(figsize=(10, 2.0 * len(logs)), constrained_layout=True)
    axes = fig.subplots(len(logs), 1, sharex=True)
    for ax, (name, log) in zip(np.atleast_1d(axes), logs.items(), strict=True):
        tilt = log["tilt_true_deg"]
        ax.plot(log["t_s"], np.hypot(tilt[:, 0], tilt[:, 1]), lw=1.0, label="|tilt| true")
        ax.fill_between(
            log["t_s"],
            0,
            1,
            where=log["stopped"] > 0.5,
            alpha=0.2,
            color="red",
            transform=ax.get_xaxis_transform(),
            label="stopped, arm held",
        )
        ax.axvline(FAULT_AT_S, color="k", lw=0.6, ls=":")
        ax.set_ylabel("deg")
        ax.set_title(name, fontsize=9)
        ax.set_ylim(0, 10)
        ax.grid(True, alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=7, loc="upper right")
    np.atleast_1d(axes)[-1].set_xlabel("time [s]")
    return fig


def run_faults(request: RunRequest) -> ScenarioResult:
    """Every case of `CASES`; metrics per case and the number passed."""
    per_case: dict[str, dict[str, Any]] = {}
    logs: dict[str, TimeSeries] = {}
    for case in CASES:
        per_case[case.name], logs[case.name] = run_case(request, case)
    metrics: dict[str, Any] = {
        "cases": len(CASES),
        "cases_passed": sum(m["passed"] for m in per_case.values()),
        **{f"case_{name}": m for name, m in per_case.items()},
    }
    first = next(iter(logs.values()))
    return ScenarioResult(metrics=metrics, log=first, figures={"faults": faults_figure(logs)})


FAULTS = Scenario(
    name="faults",
    description="Fault campaign: tilt NaN/loss/freeze, encoder NaN, torque spike, dropped commands, hard push, knocked rod.",
    default_duration_s=CASE_DURATION_S,
    run=run_faults,
    min_duration_s=FAULT_AT_S + 1.5,
)
