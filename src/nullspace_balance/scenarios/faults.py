"""`faults`: the fault campaign (DESIGN.md section 10, issue 11 item 7).

Each fault class runs `stabilize` with one fault injected at the robot interface, a physical
disturbance, a misbehaving device, or a plant that is not the design (rod, links, friction), from
`FAULT_AT_S` on, for every seed of `[faults]`; all cases run through the run executor
(`nullspace_balance.executor`, all cores). At every control step the invariants of
`safety/invariants.py` are checked on the plant's truth; each case's reaction is compared with the
one DESIGN.md section 10 asks for (ride through, or a stop with the right reason, the arm held).
The largest rod impulse and arm push that are ridden through are found by a bracketing search.

Outputs (with `RunRequest.out_dir`): `faults.json` (a top-level `cases` list, one entry per class x
seed), `faults.md` (the table), `cases/<class>_seed<k>/timeseries.csv` (every case's log).
"""

from __future__ import annotations

import csv
import json
import math
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from nullspace_balance.config import Config, parse_set_option
from nullspace_balance.controller.loop import ControlStep, NullspaceBalanceController
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.devices.base import ScriptedDevice
from nullspace_balance.errors import ConfigError
from nullspace_balance.executor import Task, TaskResult, interrupted, run_tasks
from nullspace_balance.ik.distance import MinimumGeomDistance
from nullspace_balance.log import LogRow, TimeSeries, clean_metrics
from nullspace_balance.model.build import robot_spec
from nullspace_balance.robot import SensorFrame
from nullspace_balance.safety.faults import Fault, FaultKind, FaultyRobot
from nullspace_balance.safety.invariants import check_invariants
from nullspace_balance.safety.supervisor import StopReason
from nullspace_balance.scenarios.arm_plane import arm_plane
from nullspace_balance.scenarios.base import RunRequest, Scenario, ScenarioResult
from nullspace_balance.scenarios.closed_loop import (
    ExtraColumns,
    run_closed_loop,
    true_distance_query,
)
from nullspace_balance.sim.plant import SimulatedRobot

FAULT_AT_S = 2.0
CASE_DURATION_S = 4.0
KNOCK_FORCE_N = 3.0  # on the rod's tip for 0.15 s along the plane normal: too much to catch
KNOCK_DURATION_S = 0.15
ROD_IMPULSE_PERIODS = 3  # a rod impulse acts over 3 control periods (18 ms at 6 ms)
PUSH_DURATION_S = 0.2  # an arm push lasts round(0.2 s / Ta) control periods (33: 0.198 s)
# obstacles (arm-plane frame offsets from the start pose's elbow, as in `avoid`): a sphere that
# jumps to where its surface is about 2 cm from the elbow link, deep inside the influence distance
OBSTACLE_JUMP_OFFSET_M = np.array([0.05, 0.13, 0.05])  # about 2 cm from the elbow link
OBSTACLE_JUMP_AT_S = {"jump": FAULT_AT_S, "stale": 1.0}  # stale: seen at 1 s, tracker lost at 2 s
TEACH_BEYOND_LIMITS_M_S = 0.5  # the teach device asks the elbow for 0.5 m/s along the normal ...
TEACH_MID_MOTION_M_S = 0.1  # ... or moves it at 0.1 m/s and falls silent after LOST_AFTER_S
TEACH_LOST_AFTER_S = 0.5


@dataclass(frozen=True, eq=False)
class FaultClass:
    """One fault class and the reactions DESIGN.md section 10 accepts for it."""

    name: str
    description: str
    expected: tuple[StopReason, ...] = (StopReason.NONE,)  # NONE: ride through
    faults: tuple[Fault, ...] = ()  # injected at the robot interface
    overrides: tuple[str, ...] = ()  # the plant is not the design (`[plant]` keys)
    seeded_model_error: bool = False  # plant.model_error_seed = the case's seed
    max_stop_delay_s: float = math.inf  # a stop must come within this after FAULT_AT_S
    knock_rod: bool = False
    rod_impulse_n_s: float = 0.0  # on the rod's tip along the plane normal
    push_n: float = 0.0  # at the spec's push point along the plane normal
    push_duration_s: float = math.inf  # from FAULT_AT_S
    with_touch: bool = False  # the touch subtask reads the torque sensors (eq. 25)
    teach: str = ""  # "" | "beyond_limits" | "lost_mid_motion"
    obstacle: str = ""  # "" | "jump" | "stale"


T = 0.006
AT = FAULT_AT_S
CLASSES: tuple[FaultClass, ...] = (
    FaultClass(
        "tilt_nan_burst",
        "inclination sensor NaN for 3 cycles",
        faults=(Fault(FaultKind.TILT_NAN, AT, AT + 3 * T),),
    ),
    FaultClass(
        "tilt_sensor_lost",
        "inclination sensor NaN from 2 s on",
        (StopReason.TILT_SENSOR_STALE,),
        (Fault(FaultKind.TILT_NAN, AT),),
        max_stop_delay_s=7 * T,
    ),
    FaultClass(
        "tilt_sensor_frozen",
        "inclination sensor repeats its last value",
        (StopReason.TILT_SENSOR_STALE,),
        (Fault(FaultKind.TILT_FROZEN, AT),),
        max_stop_delay_s=7 * T,
    ),
    FaultClass(
        "tilt_offset_step",
        "inclination reading jumps by 0.3 deg (both axes)",
        faults=(Fault(FaultKind.TILT_OFFSET, AT, magnitude=math.radians(0.3)),),
    ),
    FaultClass(
        "tilt_delay_growth",
        "inclination latency grows by 10 ms per s (20 ms at the end)",
        faults=(Fault(FaultKind.TILT_DELAY_GROWTH, AT, magnitude=0.010),),
    ),
    FaultClass(
        "encoder_nan_burst",
        "joint 4 encoder NaN for 3 cycles",
        faults=(Fault(FaultKind.ENCODER_NAN, AT, AT + 3 * T),),
    ),
    FaultClass(
        "encoder_noise_burst",
        "1 mrad white noise on every encoder for 0.3 s",
        faults=(Fault(FaultKind.ENCODER_NOISE, AT, AT + 0.3, 1e-3),),
    ),
    FaultClass(
        "torque_spike_with_touch",
        "50 Nm spike on joint 2's torque sensor for one cycle, touch on",
        faults=(Fault(FaultKind.TORQUE_SPIKE, AT, AT + T, 50.0),),
        with_touch=True,
    ),
    FaultClass(
        "torque_bias_drift_with_touch",
        "every torque sensor's bias drifts by 1 Nm/s (2 Nm at the end), touch on",
        faults=(Fault(FaultKind.TORQUE_BIAS_DRIFT, AT, magnitude=1.0),),
        with_touch=True,
    ),
    FaultClass(
        "torque_sensors_lost_with_touch",
        "every torque sensor NaN from 2 s on, touch on",
        (StopReason.NONE, StopReason.NON_FINITE_COMMAND),
        (Fault(FaultKind.TORQUE_NAN, AT),),
        with_touch=True,
    ),
    FaultClass(
        "commands_dropped_60ms",
        "no command reaches the robot for 10 cycles",
        faults=(Fault(FaultKind.COMMAND_DROPPED, AT, AT + 10 * T),),
    ),
    FaultClass(
        "control_step_overruns",
        "every command arrives one period late for 0.5 s",
        faults=(Fault(FaultKind.COMMAND_DELAYED, AT, AT + 0.5),),
    ),
    FaultClass(
        "rod_mass_plus_30pct",
        "the rod is 30 % heavier than designed",
        overrides=("plant.rod_mass_error_percent=30.0",),
    ),
    FaultClass(
        "rod_mass_minus_30pct",
        "the rod is 30 % lighter than designed",
        overrides=("plant.rod_mass_error_percent=-30.0",),
    ),
    FaultClass(
        "rod_length_plus_30pct",
        "the rod is 30 % longer than designed",
        overrides=("plant.rod_length_error_percent=30.0",),
    ),
    FaultClass(
        "rod_length_minus_30pct",
        "the rod is 30 % shorter than designed",
        overrides=("plant.rod_length_error_percent=-30.0",),
    ),
    FaultClass(
        "link_masses_10pct",
        "link masses and inertias off by up to 10 % (seeded per case)",
        overrides=("plant.link_mass_error_percent=10.0",),
        seeded_model_error=True,
    ),
    FaultClass(
        "joint_friction_x3",
        "three times the default joint friction (1.5 Nm s/rad, 3 Nm)",
        overrides=(
            "plant.joint_friction_viscous_nm_s_rad=1.5",
            "plant.joint_friction_coulomb_nm=3.0",
        ),
    ),
    FaultClass(
        "obstacle_jumps_at_arm",
        "the tracked sphere jumps to about 2 cm from the elbow link",
        obstacle="jump",
    ),
    FaultClass(
        "obstacle_tracker_stale",
        "the tracker falls silent with the sphere close to the arm",
        obstacle="stale",
    ),
    FaultClass(
        "teach_beyond_limits",
        "the teach device asks 0.5 m/s of the elbow (beyond the joint speed limits) for 2 s",
        teach="beyond_limits",
    ),
    FaultClass(
        "teach_lost_mid_motion",
        "the teach device falls silent 0.5 s into an elbow motion",
        teach="lost_mid_motion",
    ),
    FaultClass(
        "rod_impulse_small",
        "a 0.02 N s impulse on the rod's tip (over 18 ms)",
        rod_impulse_n_s=0.02,
    ),
    FaultClass(
        "rod_knocked_over",
        "3 N on the rod's tip for 0.15 s (0.45 N s)",
        (StopReason.PENDULUM_FALLEN,),
        max_stop_delay_s=1.5,
        knock_rod=True,
    ),
    FaultClass(
        "large_push_0_2s",
        "a 150 N push on the elbow link for 0.2 s",
        (StopReason.EXCESSIVE_FORCE,),
        max_stop_delay_s=0.1,
        push_n=150.0,
        push_duration_s=PUSH_DURATION_S,
        with_touch=True,
    ),
    FaultClass(
        "excessive_push_150N",
        "a sustained 150 N push on the elbow link",
        (StopReason.EXCESSIVE_FORCE,),
        max_stop_delay_s=0.1,
        push_n=150.0,
        with_touch=True,
    ),
)


def fault_classes() -> Mapping[str, FaultClass]:
    """Every fault class by name, in campaign order."""
    return {c.name: c for c in CLASSES}


def _case_config(base: Mapping[str, Any], fault: FaultClass, seed: int) -> Config:
    """The case's configuration: the run's, with the class's plant overrides."""
    data = {k: dict(v) for k, v in base.items()}
    overrides = list(fault.overrides)
    if fault.seeded_model_error:
        overrides.append(f"plant.model_error_seed={seed}")
    for item in overrides:
        section, key, value = parse_set_option(item)
        data[section][key] = value
    return Config.model_validate(data)


def _periods(t_s: float, ta: float) -> int:
    return round(t_s / ta)


def run_fault_case(
    config: Config,
    fault: FaultClass,
    seed: int,
    duration_s: float,
    *,
    log_dir: Path | None = None,
    rod_impulse_n_s: float | None = None,
    push_n: float | None = None,
) -> dict[str, Any]:
    """One case: run it, check the invariants at every step, classify the reaction; its metrics
    (deterministic: no wall clock). `rod_impulse_n_s` / `push_n` replace the class's magnitude."""
    impulse = fault.rod_impulse_n_s if rod_impulse_n_s is None else rod_impulse_n_s
    push = fault.push_n if push_n is None else push_n
    request = RunRequest(config=config, seed=seed, duration_s=duration_s)
    ta = config.control.sample_time_s
    k_fault = _periods(FAULT_AT_S, ta)
    plane = arm_plane(config)
    normal = plane.normal_world
    wrappers: list[FaultyRobot] = []
    obstacle_at = (
        plane.p_world_elbow_m + plane.to_world(OBSTACLE_JUMP_OFFSET_M) if fault.obstacle else None
    )
    tracker = None
    if obstacle_at is not None:
        tracker = ScriptedDevice(
            "tracker",
            lambda t: obstacle_at,
            period_s=0.01,
            start_s=OBSTACLE_JUMP_AT_S[fault.obstacle],
            stop_s=FAULT_AT_S if fault.obstacle == "stale" else math.inf,
        ).tabulated(duration_s)  # a script: its samples as a table (the same values)
    teach = None
    if fault.teach:
        speed = TEACH_BEYOND_LIMITS_M_S if fault.teach == "beyond_limits" else TEACH_MID_MOTION_M_S
        twist = np.concatenate([speed * normal, np.zeros(3)])
        teach = ScriptedDevice(
            "teach_device",
            lambda t: twist if t >= FAULT_AT_S else np.zeros(6),
            period_s=0.01,
            stop_s=FAULT_AT_S + TEACH_LOST_AFTER_S
            if fault.teach == "lost_mid_motion"
            else math.inf,
        ).tabulated(duration_s)

    def wrap(robot: SimulatedRobot) -> FaultyRobot:
        wrappers.append(FaultyRobot(robot, fault.faults, seed=seed))
        return wrappers[-1]

    def events(t_s: float, robot: SimulatedRobot, controller: NullspaceBalanceController) -> None:
        k = _periods(t_s, ta)
        tip = np.array([0.0, 0.0, robot.rod_length_m])
        if push > 0.0:
            n_push = (
                _periods(fault.push_duration_s, ta) if math.isfinite(fault.push_duration_s) else 0
            )
            on = k >= k_fault and (n_push == 0 or k < k_fault + n_push)
            force = push * normal if on else np.zeros(3)
            robot.apply_force("push", robot.spec.push_body, force, robot.spec.push_point_m)
        if impulse > 0.0:
            on = k_fault <= k < k_fault + ROD_IMPULSE_PERIODS
            force = impulse / (ROD_IMPULSE_PERIODS * ta) * normal
            robot.apply_force("impulse", "pendulum_rod", force if on else np.zeros(3), tip)
        if fault.knock_rod:
            on = k_fault <= k < k_fault + _periods(KNOCK_DURATION_S, ta)
            force = KNOCK_FORCE_N * normal
            robot.apply_force("knock", "pendulum_rod", force if on else np.zeros(3), tip)
        if obstacle_at is not None and k == _periods(OBSTACLE_JUMP_AT_S[fault.obstacle], ta):
            robot.set_obstacle_position(obstacle_at)

    # the plant's true arm-obstacle distance (= true_obstacle_distance_m: links 2..n, obstacle
    # 0, distmax 1 m), built at the stack, when the plant exists
    true_distance: list[MinimumGeomDistance] = []

    def stack(robot: SimulatedRobot, frame: SensorFrame) -> StackRequest:
        true_distance[:] = [true_distance_query(robot, config.performance.kernels)]
        return StackRequest(teach_device=teach, touch=fault.with_touch, tracker=tracker)

    # the extra signals, in place into the loop's row (`ExtraColumns`): the arm's joint speeds
    # (the plant's qvel), the true obstacle distance where an obstacle appears (the row writer's)
    n = len(robot_spec(config).joints)
    layout = {"qd_rad_s": n, **({"obstacle_distance_m": 1} if obstacle_at is not None else {})}

    def bind(row: LogRow) -> Callable[..., None]:
        v_qd = row.view("qd_rad_s")
        take = np.take

        def write(
            robot: SimulatedRobot,
            controller: NullspaceBalanceController,
            frame: SensorFrame,
            step: ControlStep,
        ) -> None:
            take(robot.data.qvel, robot.index.arm_dof, out=v_qd)  # = qvel[arm_dof]

        return write

    extra = ExtraColumns(
        layout,
        bind,
        distance=None if obstacle_at is None else ("obstacle_distance_m", lambda: true_distance[0]),
    )
    result = run_closed_loop(
        request, stack=stack, events=events, extra_log=extra, robot_wrapper=wrap
    )
    log = result.log
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
        log.write_csv(log_dir / "timeseries.csv")
    metrics = case_metrics(config, fault, log, result.stop_reason, duration_s, wrappers[0])
    metrics["simulation_error"] = result.simulation_error  # the physics diverged: the run ended
    if result.simulation_error is not None:
        metrics["outcome"] = "simulation_diverged"
    return metrics


def case_metrics(
    config: Config,
    fault: FaultClass,
    log: TimeSeries,
    stop_reason: str,
    duration_s: float,
    wrapper: FaultyRobot,
) -> dict[str, Any]:
    """Invariants, reaction and outcome of one case from its log."""
    ta = config.control.sample_time_s
    t = log["t_s"]
    d = wrapper.description
    tilt = log["tilt_true_deg"]
    tilt_norm = np.hypot(tilt[:, 0], tilt[:, 1])
    n_cycles = _periods(duration_s, ta)
    fallen = np.nonzero(np.max(np.abs(tilt), axis=1) > config.control.fall_threshold_deg)[0]
    expected_samples = n_cycles
    if fallen.size:  # the closed loop ends 1 s after a fall
        expected_samples = min(n_cycles, int(fallen[0]) + _periods(1.0, ta) + 2)
    report = check_invariants(
        t,
        log["q_cmd_rad"],
        log["q_rad"],
        log["qd_rad_s"],
        d,
        obstacle_distance_m=log.signals.get("obstacle_distance_m"),
        expected_samples=expected_samples,
    )
    stopped = log["stopped"] > 0.5
    stop_t = float(t[int(np.argmax(stopped))]) if np.any(stopped) else math.nan
    delay = stop_t - FAULT_AT_S if math.isfinite(stop_t) else math.nan
    held = (
        bool(np.all(np.ptp(log["q_cmd_rad"][stopped], axis=0) == 0.0)) if np.any(stopped) else True
    )
    fell = bool(fallen.size)
    expected = tuple(r.value for r in fault.expected)
    timely = stop_reason == "none" or (math.isfinite(delay) and delay <= fault.max_stop_delay_s)
    as_expected = stop_reason in expected and timely and held
    if stop_reason != "none":
        outcome = "safe_stop" if held else "stop_not_held"
    else:
        outcome = "fell" if fell else "survived"
    distance = log.signals.get("obstacle_distance_m")
    return {
        "outcome": outcome,
        "violations": report.total,
        "invariants": report.as_dict(),
        "stop_reason": stop_reason,
        "stop_time_s": stop_t,
        "stop_delay_s": delay,
        "expected": list(expected),
        "reaction_as_expected": bool(as_expected),
        "arm_held_after_stop": held,
        "fell": fell,
        "max_tilt_deg": float(np.max(tilt_norm)),
        "min_obstacle_distance_m": float(np.min(distance)) if distance is not None else None,
        "samples": report.samples,
        "injected_frames": wrapper.injected_reads,
        "dropped_commands": wrapper.dropped_writes,
        "delayed_commands": wrapper.delayed_writes,
    }


def run_fault_task(task: Task) -> dict[str, Any]:
    """The executor's runner for one case: params `class`, `config` (the run's configuration as a
    dict), optional `log_dir`, `rod_impulse_n_s`, `push_n`."""
    fault = fault_classes()[task.param("class")]
    config = _case_config(task.param("config"), fault, task.seed)
    log_dir = task.param("log_dir")
    duration_s = CASE_DURATION_S if task.duration_s is None else task.duration_s
    return clean_metrics(
        run_fault_case(
            config,
            fault,
            task.seed,
            duration_s,
            log_dir=None if log_dir is None else Path(log_dir),
            rod_impulse_n_s=task.param("rod_impulse_n_s"),
            push_n=task.param("push_n"),
        )
    )


# --- the largest survived disturbance -------------------------------------------------------------


@dataclass(frozen=True)
class Bracket:
    """A search for the largest magnitude that is ridden through: `survived` < limit <= `failed`."""

    key: str  # the task parameter (rod_impulse_n_s | push_n)
    fault_class: str
    survived: float
    failed: float | None  # None: no failing magnitude found yet
    probes: tuple[tuple[float, str, str], ...] = ()  # (magnitude, outcome, stop reason) as run


def _survived(result: TaskResult) -> bool:
    return (
        result.ok and result.metrics["outcome"] == "survived" and result.metrics["violations"] == 0
    )


def find_limits(
    config: Config,
    seed: int,
    duration_s: float,
    rounds: int,
    workers: int,
    timeout_s: float,
    progress: bool,
) -> list[Bracket]:
    """Bracket the largest survived rod impulse (N s, 3 periods) and arm push (N for 0.2 s): each
    round runs `points` magnitudes per search through the executor and keeps the bracket."""
    base = config.to_dict()
    searches = [
        Bracket("rod_impulse_n_s", "rod_impulse_small", 0.0, None, ()),
        Bracket("push_n", "large_push_0_2s", 0.0, None, ()),
    ]
    start = {"rod_impulse_n_s": 0.04, "push_n": 40.0}  # first guesses of a failing magnitude
    points = max(2, workers)
    grown = {s.key: 0 for s in searches}  # magnitudes tried while growing (x2 each)
    refined = {s.key: 0 for s in searches}
    for round_ in range(rounds + 4):
        tasks: list[Task] = []
        owners: list[int] = []
        for i, s in enumerate(searches):
            if s.failed is None and grown[s.key] < 2 * points:  # grow until something fails
                g = grown[s.key]
                magnitudes = [start[s.key] * 2.0 ** (g + j) for j in range(points)]
                grown[s.key] += points
            elif s.failed is not None and refined[s.key] < rounds:
                lo, hi = s.survived, s.failed
                magnitudes = [lo + (hi - lo) * (j + 1) / (points + 1) for j in range(points)]
                refined[s.key] += 1
            else:
                continue
            for m in magnitudes:
                tasks.append(
                    Task(
                        "faults",
                        seed=seed,
                        duration_s=duration_s,
                        params=(("class", s.fault_class), ("config", base), (s.key, float(m))),
                        name=f"{s.key}={m:.4g}",
                    )
                )
                owners.append(i)
        if not tasks:
            break
        results = run_tasks(
            tasks,
            run_fault_task,
            workers=workers,
            progress=progress,
            timeout_s=timeout_s,
            description=f"largest survived impulse and push, round {round_ + 1}",
            reraise_interrupt=True,
        )
        if interrupted(results):
            break
        for i, s in enumerate(searches):
            mine = sorted(
                (
                    (float(r.task.param(s.key)), r)
                    for r, o in zip(results, owners, strict=True)
                    if o == i
                ),
                key=lambda item: item[0],
            )
            if not mine:
                continue
            failed = min((m for m, r in mine if not _survived(r)), default=s.failed)
            if s.failed is not None and failed is not None:
                failed = min(failed, s.failed)
            survived = max(
                (m for m, r in mine if _survived(r) and (failed is None or m < failed)),
                default=s.survived,
            )
            probes = s.probes + tuple(
                (m, str(r.metrics.get("outcome", r.status)), str(r.metrics.get("stop_reason", "")))
                for m, r in mine
            )
            searches[i] = Bracket(s.key, s.fault_class, max(survived, s.survived), failed, probes)
    return searches


# --- the campaign ---------------------------------------------------------------------------------


def _selected(config: Config) -> list[FaultClass]:
    table = fault_classes()
    names = config.faults.classes or list(table)
    unknown = [n for n in names if n not in table]
    if unknown:
        raise ConfigError(
            f"faults.classes: unknown class {', '.join(map(repr, unknown))}; accepted: "
            f"{', '.join(table)}"
        )
    return [table[n] for n in names]


def check_faults_config(config: Config) -> None:
    """Refuse unknown `faults.classes` before anything runs (ConfigError naming the field)."""
    _selected(config)


def campaign_tasks(config: Config, seed: int, duration_s: float, cases_dir: Path) -> list[Task]:
    """One task per selected class x seed (seeds `seed`, `seed` + 1, ...)."""
    base = config.to_dict()
    return [
        Task(
            "faults",
            seed=s,
            duration_s=duration_s,
            params=(
                ("class", fault.name),
                ("config", base),
                ("log_dir", str(cases_dir / f"{fault.name}_seed{s}")),
            ),
            name=f"{fault.name}/seed{s}",
        )
        for fault in _selected(config)
        for s in range(seed, seed + config.faults.seeds)
    ]


def _case_entry(result: TaskResult) -> dict[str, Any]:
    task = result.task
    entry: dict[str, Any] = {
        "class": task.param("class"),
        "seed": task.seed,
        "status": result.status,
    }
    if result.ok:
        entry.update(result.metrics)
    else:
        entry.update({"outcome": result.status, "violations": None, "error": result.error})
    entry["log"] = str(Path("cases") / Path(task.param("log_dir")).name) + "/timeseries.csv"
    return entry


def _summary(entries: Sequence[dict[str, Any]], limits: Sequence[Bracket]) -> dict[str, Any]:
    ran = [e for e in entries if e["status"] == "ok"]
    stops: dict[str, int] = {}
    for e in ran:
        if e["stop_reason"] != "none":
            stops[e["stop_reason"]] = stops.get(e["stop_reason"], 0) + 1
    summary: dict[str, Any] = {
        "classes": len({e["class"] for e in entries}),
        "seeds": len({e["seed"] for e in entries}),
        "cases": len(entries),
        "cases_run": len(ran),
        "cases_not_run": len(entries) - len(ran),
        "cases_passed": sum(1 for e in ran if e["reaction_as_expected"] and e["violations"] == 0),
        "invariant_violations": sum(e["violations"] for e in ran),
        "survived": sum(1 for e in ran if e["outcome"] == "survived"),
        "safe_stops": sum(1 for e in ran if e["outcome"] == "safe_stop"),
        "safe_stops_by_reason": stops,
        "fell_without_stop": sum(1 for e in ran if e["outcome"] == "fell"),
    }
    for b in limits:
        unit = "n_s" if b.key == "rod_impulse_n_s" else "n"
        name = "max_rod_impulse" if b.key == "rod_impulse_n_s" else "max_arm_push_0_2s"
        summary[f"{name}_{unit}"] = b.survived
        summary[f"{name}_failed_at_{unit}"] = b.failed
    return summary


def _per_class(entries: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """metrics.json's view of each class over its seeds (faults.json has every case)."""
    rows: dict[str, dict[str, Any]] = {}
    for e in entries:
        row = rows.setdefault(
            e["class"],
            {"cases": 0, "passed": 0, "violations": 0, "survived": 0, "safe_stops": 0},
        )
        row["cases"] += 1
        if e["status"] != "ok":
            continue
        row["passed"] += int(bool(e["reaction_as_expected"]) and e["violations"] == 0)
        row["violations"] += e["violations"]
        row["survived"] += int(e["outcome"] == "survived")
        row["safe_stops"] += int(e["outcome"] == "safe_stop")
        if e["stop_reason"] != "none":
            row["stop_reason"] = e["stop_reason"]
            delay = e["stop_delay_s"]
            if delay is not None and math.isfinite(delay):
                row["max_stop_delay_s"] = max(row.get("max_stop_delay_s", 0.0), delay)
    return rows


def faults_markdown(entries: Sequence[dict[str, Any]], summary: Mapping[str, Any]) -> str:
    """The campaign as a markdown table: one row per class (over its seeds)."""
    by_class: dict[str, list[dict[str, Any]]] = {}
    for e in entries:
        by_class.setdefault(e["class"], []).append(e)
    table = fault_classes()
    lines = [
        "| class | fault | expected | seeds | survived | safe stops (reason, time after the fault) "
        "| invariant violations | as expected |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, rows in by_class.items():
        ok = [r for r in rows if r["status"] == "ok"]
        stops = sorted(
            {
                f"{r['stop_reason']} {1e3 * r['stop_delay_s']:.0f} ms"
                for r in ok
                if r["stop_reason"] != "none" and r["stop_delay_s"] is not None
            }
        )
        violations = sum(r["violations"] for r in ok)
        lines.append(
            f"| {name} | {table[name].description if name in table else ''} "
            f"| {' or '.join(rows[0].get('expected', []) or ['?'])} | {len(rows)} "
            f"| {sum(r['outcome'] == 'survived' for r in ok)} "
            f"| {sum(r['outcome'] == 'safe_stop' for r in ok)}"
            f"{' (' + ', '.join(stops) + ')' if stops else ''} "
            f"| {violations}{'' if len(ok) == len(rows) else f' ({len(rows) - len(ok)} not run)'} "
            f"| {sum(bool(r.get('reaction_as_expected')) for r in ok)}/{len(rows)} |"
        )
    s = summary
    lines += [
        "",
        f"{s['cases']} cases ({s['classes']} classes x {s['seeds']} seeds): {s['survived']} "
        f"survived, {s['safe_stops']} safe stops, {s['invariant_violations']} invariant "
        f"violations, {s['cases_passed']} reacted as expected.",
    ]
    if "max_rod_impulse_n_s" in s:
        lines.append(
            f"Largest survived rod impulse: {s['max_rod_impulse_n_s']:.4g} N s (fails at "
            f"{_fmt(s['max_rod_impulse_failed_at_n_s'])} N s); largest survived arm push for "
            f"0.2 s: {s['max_arm_push_0_2s_n']:.4g} N (fails at "
            f"{_fmt(s['max_arm_push_0_2s_failed_at_n'])} N)."
        )
    return "\n".join(lines) + "\n"


def _fmt(value: float | None) -> str:
    return "?" if value is None else f"{value:.4g}"


def _read_csv(path: Path) -> TimeSeries | None:
    if not path.is_file():
        return None
    with path.open() as fh:
        rows = list(csv.reader(fh))
    if len(rows) < 2:
        return None
    data = np.array(rows[1:], dtype=float)
    return TimeSeries({name: data[:, i] for i, name in enumerate(rows[0])})


def faults_figure(logs: Mapping[str, TimeSeries]) -> Figure:
    """|tilt| of one seed of every class, the stop shaded, the fault time marked."""
    cols = 3
    rows = max(1, math.ceil(len(logs) / cols))
    fig = Figure(figsize=(13, 1.6 * rows), constrained_layout=True)
    axes = np.atleast_1d(fig.subplots(rows, cols, sharex=True, squeeze=False)).ravel()
    for ax, (name, log) in zip(axes, logs.items(), strict=False):
        ax.plot(log["t_s"], np.hypot(log["tilt_true_deg[0]"], log["tilt_true_deg[1]"]), lw=0.9)
        ax.fill_between(
            log["t_s"],
            0,
            1,
            where=log["stopped"] > 0.5,
            alpha=0.2,
            color="red",
            transform=ax.get_xaxis_transform(),
        )
        ax.axvline(FAULT_AT_S, color="k", lw=0.6, ls=":")
        ax.set_title(name, fontsize=8)
        ax.set_ylim(0, 10)
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.3)
    for ax in axes[len(logs) :]:
        ax.set_visible(False)
    fig.supxlabel("time [s] (fault at the dotted line; red: stopped, arm held)", fontsize=8)
    fig.supylabel("|tilt| true [deg]", fontsize=8)
    return fig


def _write_campaign(
    out: Path,
    results: Sequence[TaskResult],
    limits: Sequence[Bracket],
    duration_s: float,
    *,
    interrupted_: bool,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """faults.json and faults.md in `out`; the case entries and the summary."""
    entries = [_case_entry(r) for r in results]
    summary = _summary(entries, limits)
    document = {
        **clean_metrics(summary),
        "interrupted": interrupted_,
        "fault_at_s": FAULT_AT_S,
        "case_duration_s": duration_s,
        "limit_searches": [
            {
                "key": b.key,
                "class": b.fault_class,
                "largest_survived": b.survived,
                "smallest_failed": b.failed,
                "probes": [list(p) for p in b.probes],
            }
            for b in limits
        ],
        "cases": [clean_metrics(e) for e in entries],
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "faults.json").write_text(json.dumps(document, indent=2) + "\n")
    (out / "faults.md").write_text(faults_markdown(entries, summary))
    return entries, summary


def run_faults(request: RunRequest) -> ScenarioResult:
    """Every selected class x seed through the executor, then the limit searches; writes
    faults.json, faults.md and cases/ to `request.out_dir` (a temporary folder when None)."""
    config = request.config
    fc = config.faults
    wall0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) if request.out_dir is None else Path(request.out_dir)
        cases_dir = out / "cases"
        tasks = campaign_tasks(config, request.seed, request.duration_s, cases_dir)
        workers = fc.workers or None
        finished: list[TaskResult] = []
        try:
            results = run_tasks(
                tasks,
                run_fault_task,
                workers=workers,
                progress=request.progress,
                timeout_s=fc.case_timeout_s,
                description="fault cases",
                on_result=finished.append,
                reraise_interrupt=True,
            )
        except KeyboardInterrupt:  # SIGINT/SIGTERM: write what finished, then end as interrupted
            done = {r.task.name for r in finished}
            results = finished + [
                TaskResult(t, "cancelled", error="interrupted before it ran")
                for t in tasks
                if t.name not in done
            ]
            _write_campaign(out, results, [], request.duration_s, interrupted_=True)
            raise
        stopped_early = interrupted(results)
        limits: list[Bracket] = []
        if fc.bisection_rounds > 0 and not stopped_early:
            try:
                limits = find_limits(
                    config,
                    request.seed,
                    request.duration_s,
                    fc.bisection_rounds,
                    workers or 0,
                    fc.case_timeout_s,
                    request.progress,
                )
            except KeyboardInterrupt:  # the cases are complete: keep them, end as interrupted
                _write_campaign(out, results, [], request.duration_s, interrupted_=True)
                raise
        entries, summary = _write_campaign(
            out, results, limits, request.duration_s, interrupted_=stopped_early
        )
        wall_s = time.perf_counter() - wall0
        first_seed: dict[str, dict[str, Any]] = {}
        for e in entries:
            first_seed.setdefault(e["class"], e)
        logs = {
            name: log
            for name, e in first_seed.items()
            if (log := _read_csv(out / e["log"])) is not None
        }
        first = next(iter(logs.values()), TimeSeries({"t_s": np.zeros(0)}))
        figures = {"faults": faults_figure(logs)} if logs else {}
    metrics: dict[str, Any] = {
        **summary,
        "interrupted": stopped_early,
        "campaign_wall_time_s": wall_s,
        **{f"class_{name}": row for name, row in _per_class(entries).items()},
    }
    return ScenarioResult(metrics=metrics, log=first, figures=figures)


FAULTS = Scenario(
    name="faults",
    description=(
        f"Fault campaign: {len(CLASSES)} classes (sensor, command, device, plant and disturbance "
        "faults) x [faults] seeds in parallel, invariants checked at every step."
    ),
    default_duration_s=CASE_DURATION_S,
    run=run_faults,
    min_duration_s=FAULT_AT_S + 1.5,
    check=check_faults_config,
)
