"""`compensation`: how far the robot's bandwidth may drop with and without eq. 7 (paper sec. 2.3).

The robot is studied as the paper's was: a joint loop that tracks *position* setpoints with a lag
(``joint_control.velocity_feedforward = false``; with velocity feed-forward and an exact nominal
model the Cartesian lag is a few tenths of a degree and there is nothing to compensate) and a
damping ratio of 0.7 (with 1.0 the loop is a double real pole, on the boundary of what eq. 5's
squared second order can represent, and the fit degenerates to xi_r -> infinity).

For each joint bandwidth of `compensation.study_bandwidths_hz` (descending): identify omega_r, xi_r
on the plant (circles, rod locked, `identify.*`), measure the phase lag at 1 and 2 Hz with eq. 7 on,
then run `stabilize` for the requested duration without and with the identified compensator. Each
bandwidth is an independent task of the run executor (`bandwidth_tasks`, `run_bandwidth_task`,
`study_from_results`: the `report` command puts them into its own batch).
A run *settles* if the rod never falls and settling_time_s <= `compensation.study_settling_limit_s`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from nullspace_balance.config import Config
from nullspace_balance.errors import SimulationError
from nullspace_balance.executor import Task, TaskResult, run_tasks
from nullspace_balance.identify.experiment import (
    REPORT_FREQUENCIES_HZ,
    CartesianIdentification,
    config_with,
    identify_cartesian,
    phase_lag_metrics,
)
from nullspace_balance.log import TimeSeries, TimeSeriesLog
from nullspace_balance.scenarios.base import RunRequest, Scenario, ScenarioResult
from nullspace_balance.scenarios.closed_loop import balancing_metrics, run_closed_loop
from nullspace_balance.sim.plant import SimulatedRobot

STUDY_JOINT_CONTROL = {"velocity_feedforward": False, "damping_ratio": 0.7}
"""The joint loop of the study (see module docstring)."""


@dataclass(frozen=True)
class StabilizeOutcome:
    """One `stabilize` run of the study."""

    fell: bool
    settling_time_s: float
    tilt_rms_deg_last_5s: float
    tcp_max_excursion_m: float
    settled: bool


@dataclass(frozen=True)
class BandwidthRow:
    """One joint bandwidth of the study: identification, phase lags and both stabilize runs."""

    bandwidth_hz: float
    identification: CartesianIdentification
    without: StabilizeOutcome
    with_compensation: StabilizeOutcome | None  # None: eq. 7 could not be built from the fit

    def phase_lag_deg(self, frequency_hz: float, compensated: bool) -> float:
        """Lag measured on the plant at `frequency_hz` [deg] (NaN if not measured)."""
        return self.identification.phase_lag_deg(frequency_hz, compensated)


@dataclass(frozen=True)
class CompensationStudy:
    """All rows, descending bandwidth, and the settling limit used."""

    rows: tuple[BandwidthRow, ...]
    settling_limit_s: float

    def lowest_settling_bandwidth_hz(self, compensated: bool) -> float:
        """Lowest bandwidth down to which every bandwidth of the grid settles (NaN if none)."""
        lowest = math.nan
        for row in self.rows:
            run = row.with_compensation if compensated else row.without
            if run is None or not run.settled:
                break
            lowest = row.bandwidth_hz
        return lowest


def _stabilize(config: Config, seed: int, duration_s: float, limit_s: float) -> StabilizeOutcome:
    result = run_closed_loop(RunRequest(config=config, seed=seed, duration_s=duration_s))
    m = balancing_metrics(result, config.control.fall_threshold_deg)
    t_settle = float(m["settling_time_s"])
    fell = bool(m["fell"])
    return StabilizeOutcome(
        fell=fell,
        settling_time_s=t_settle,
        tilt_rms_deg_last_5s=float(m["tilt_rms_deg_last_5s"]),
        tcp_max_excursion_m=float(m["tcp_max_excursion_m"]),
        settled=(not fell) and math.isfinite(t_settle) and t_settle <= limit_s,
    )


def _flange_xy_m(robot: SimulatedRobot) -> np.ndarray:
    """The simulator's true horizontal flange position (the circles' cross-check)."""
    return np.asarray(robot.truth().p_world_flange_m[:2])


def run_bandwidth_point(
    config: Config, bandwidth_hz: float, *, seed: int, duration_s: float, settling_limit_s: float
) -> BandwidthRow:
    """One point of the study: identify eq. 5 on the plant at `bandwidth_hz` (rod locked), then
    `stabilize` without and, if eq. 7 is buildable from the fit, with the identified compensator."""
    cfg = config_with(config, joint_control={"bandwidth_hz": bandwidth_hz})
    locked = config_with(cfg, pendulum={"locked": True})
    robot = SimulatedRobot(locked, seed=seed)
    ident = identify_cartesian(
        robot,
        locked,
        check_frequencies_hz=REPORT_FREQUENCIES_HZ,
        check_even_if_unacceptable=True,
        truth=functools.partial(_flange_xy_m, robot),
    )
    plain = config_with(cfg, compensation={"enabled": False}, pendulum={"locked": False})
    without = _stabilize(plain, seed, duration_s, settling_limit_s)
    with_comp: StabilizeOutcome | None = None
    if ident.compensated:  # eq. 7 was buildable from the fit and checked on the plant
        p = ident.pooled
        comp = config_with(
            plain,
            compensation={"enabled": True, "omega_r_rad_s": p.omega_r_rad_s, "xi_r": p.xi_r},
        )
        with_comp = _stabilize(comp, seed, duration_s, settling_limit_s)
    return BandwidthRow(bandwidth_hz, ident, without, with_comp)


def bandwidth_tasks(
    config: Config,
    bandwidths_hz: Sequence[float],
    *,
    seed: int = 0,
    duration_s: float = 10.0,
    settling_limit_s: float = 5.0,
    prefix: str = "compensation",
) -> list[Task]:
    """One executor task per bandwidth (descending, duplicates dropped); run by
    `run_bandwidth_task`, assembled by `study_from_results`."""
    base = config.to_dict()
    return [
        Task(
            "compensation",
            seed=seed,
            duration_s=duration_s,
            params=(
                ("config", base),
                ("bandwidth_hz", float(bw)),
                ("settling_limit_s", float(settling_limit_s)),
            ),
            name=f"{prefix}/bw_{bw:g}_hz",
        )
        for bw in sorted(set(bandwidths_hz), reverse=True)
    ]


def run_bandwidth_task(task: Task) -> dict[str, Any]:
    """The executor's runner: one bandwidth point of the task's validated configuration; the
    `BandwidthRow` under "row" (assembled in the caller's process)."""
    row = run_bandwidth_point(
        Config.model_validate(task.param("config")),
        float(task.param("bandwidth_hz")),
        seed=task.seed,
        duration_s=10.0 if task.duration_s is None else float(task.duration_s),
        settling_limit_s=float(task.param("settling_limit_s")),
    )
    return {"row": row}


def study_from_results(
    results: Sequence[TaskResult], settling_limit_s: float, *, stop_when_both_fail: bool = True
) -> CompensationStudy:
    """The study from the bandwidth tasks' results. A point that did not run raises a
    SimulationError naming it. With `stop_when_both_fail` the rows end at the first bandwidth
    (descending) where neither variant settles, as the study did when it ran them in sequence."""
    bad = [r for r in results if not r.ok]
    if bad:
        r = bad[0]
        raise SimulationError(
            f"compensation study: bandwidth {r.task.param('bandwidth_hz'):g} Hz {r.status}: "
            f"{r.error}" + (f" (and {len(bad) - 1} more)" if len(bad) > 1 else "")
        )
    rows = sorted((r.metrics["row"] for r in results), key=lambda row: -row.bandwidth_hz)
    kept: list[BandwidthRow] = []
    for row in rows:
        kept.append(row)
        wc = row.with_compensation
        if stop_when_both_fail and not row.without.settled and not (wc and wc.settled):
            break
    return CompensationStudy(tuple(kept), settling_limit_s)


def run_study(
    config: Config,
    bandwidths_hz: tuple[float, ...],
    *,
    seed: int = 0,
    duration_s: float = 10.0,
    settling_limit_s: float = 5.0,
    stop_when_both_fail: bool = True,
    workers: int | None = None,
    progress: bool = False,
) -> CompensationStudy:
    """The study of the module docstring on `config` (its joint loop is used as given, except the
    bandwidth): every bandwidth an independent task of the run executor (`workers` processes, None:
    one per core), then the rows in descending bandwidth, ending once neither variant settles."""
    tasks = bandwidth_tasks(
        config, bandwidths_hz, seed=seed, duration_s=duration_s, settling_limit_s=settling_limit_s
    )
    results = run_tasks(
        tasks,
        run_bandwidth_task,
        workers=workers,
        progress=progress,
        description="compensation study",
        reraise_interrupt=True,
    )
    return study_from_results(results, settling_limit_s, stop_when_both_fail=stop_when_both_fail)


def study_metrics(study: CompensationStudy) -> dict[str, Any]:
    """Headline figures and the per-bandwidth table (plain numbers, units in the names)."""
    low_without = study.lowest_settling_bandwidth_hz(compensated=False)
    low_with = study.lowest_settling_bandwidth_hz(compensated=True)
    metrics: dict[str, Any] = {
        "settling_limit_s": study.settling_limit_s,
        "lowest_settling_bandwidth_hz_without_compensation": low_without,
        "lowest_settling_bandwidth_hz_with_compensation": low_with,
        "bandwidth_reduction_fraction": 1.0 - low_with / low_without,
    }
    # phase lags at the lowest bandwidth that still balances without compensation
    ref = next((r for r in study.rows if r.bandwidth_hz == low_without), study.rows[-1])
    metrics["phase_lag_reference_bandwidth_hz"] = ref.bandwidth_hz
    metrics.update(phase_lag_metrics(ref.identification))
    table: dict[str, dict[str, Any]] = {}
    for r in study.rows:
        p = r.identification.pooled
        wc = r.with_compensation
        table[f"bw_{r.bandwidth_hz:g}_hz"] = {
            "bandwidth_hz": r.bandwidth_hz,
            "omega_r_rad_s": p.omega_r_rad_s,
            "xi_r": p.xi_r,
            "rms_residual": p.rms_residual,
            "fit_acceptable": r.identification.acceptable,
            "phase_lag_deg_1hz_without": r.phase_lag_deg(1.0, False),
            "phase_lag_deg_1hz_with": r.phase_lag_deg(1.0, True),
            "phase_lag_deg_2hz_without": r.phase_lag_deg(2.0, False),
            "phase_lag_deg_2hz_with": r.phase_lag_deg(2.0, True),
            "settled_without": r.without.settled,
            "fell_without": r.without.fell,
            "settling_time_s_without": r.without.settling_time_s,
            "settled_with": bool(wc and wc.settled),
            "fell_with": bool(wc and wc.fell),
            "settling_time_s_with": wc.settling_time_s if wc else math.nan,
        }
    metrics["per_bandwidth"] = table
    return metrics


def _study_log(study: CompensationStudy) -> TimeSeries:
    log = TimeSeriesLog()
    for r in study.rows:
        wc = r.with_compensation
        log.append(
            bandwidth_hz=r.bandwidth_hz,
            omega_r_rad_s=r.identification.pooled.omega_r_rad_s,
            xi_r=r.identification.pooled.xi_r,
            phase_lag_deg_1hz_without=r.phase_lag_deg(1.0, False),
            phase_lag_deg_1hz_with=r.phase_lag_deg(1.0, True),
            phase_lag_deg_2hz_without=r.phase_lag_deg(2.0, False),
            phase_lag_deg_2hz_with=r.phase_lag_deg(2.0, True),
            settling_time_s_without=r.without.settling_time_s,
            settling_time_s_with=wc.settling_time_s if wc else math.nan,
            settled_without=float(r.without.settled),
            settled_with=float(bool(wc and wc.settled)),
        )
    return TimeSeries({k: np.asarray(v) for k, v in log.arrays().items()})


def study_result(study: CompensationStudy, duration_s: float) -> ScenarioResult:
    """The scenario's result of a finished study: metrics, the per-bandwidth log, the figure."""
    metrics = study_metrics(study)
    metrics["stabilize_duration_s"] = duration_s
    return ScenarioResult(
        metrics=metrics,
        log=_study_log(study),
        figures={"compensation_study": compensation_study_figure(study)},
    )


def run_compensation(request: RunRequest) -> ScenarioResult:
    """The scenario: `--duration` is the duration of every `stabilize` run of the study; the
    bandwidths run in parallel (`compensation.study_workers`)."""
    c = request.config.compensation
    study = run_study(
        request.config,
        tuple(c.study_bandwidths_hz),
        seed=request.seed,
        duration_s=request.duration_s,
        settling_limit_s=c.study_settling_limit_s,
        workers=c.study_workers or None,
        progress=request.progress,
    )
    return study_result(study, request.duration_s)


COMPENSATION = Scenario(
    name="compensation",
    description=(
        "Lower the joint bandwidth (position-tracking joint loop): lowest that still balances, "
        "with and without the eq. 7 compensator; phase lag at 1-2 Hz."
    ),
    default_duration_s=10.0,
    run=run_compensation,
    config_defaults={
        "joint_control": STUDY_JOINT_CONTROL,
        "identify": {
            "frequencies_hz": [0.3, 0.6, 1.0, 1.5, 2.0, 3.0],
            "amplitudes_m": [0.01],
            "cycles": 2,
        },
    },
)


def compensation_study_figure(study: CompensationStudy) -> Figure:
    """Left: settling time vs joint bandwidth without / with eq. 7 (a cross at the limit: not
    settled); right: measured phase lag at 1 and 2 Hz without / with eq. 7."""
    fig = Figure(figsize=(11, 4.5), constrained_layout=True)
    ax_s, ax_p = fig.subplots(1, 2)
    bw = np.array([r.bandwidth_hz for r in study.rows])
    limit = study.settling_limit_s
    for compensated, color, label in ((False, "C0", "without"), (True, "C3", "with eq. 7")):
        t = []
        ok = []
        for r in study.rows:
            run = r.with_compensation if compensated else r.without
            settled = run is not None and run.settled
            ok.append(settled)
            t.append(run.settling_time_s if settled and run is not None else math.nan)
        t_arr = np.array(t)
        ok_arr = np.array(ok)
        ax_s.plot(bw, t_arr, "o-", color=color, label=f"settled, {label}")
        ax_s.plot(
            bw[~ok_arr],
            np.full(int(np.sum(~ok_arr)), limit),
            "x",
            color=color,
            ms=10,
            label=f"not settled, {label}",
        )
        low = study.lowest_settling_bandwidth_hz(compensated)
        if math.isfinite(low):
            ax_s.axvline(low, color=color, ls=":", lw=1.0)
    ax_s.axhline(limit, color="k", lw=0.5, ls="--")
    ax_s.set_xscale("log")
    ax_s.set_xlabel("joint controller bandwidth [Hz]")
    ax_s.set_ylabel("stabilize settling time [s]")
    ax_s.set_title(f"stabilize (settled: no fall, settling <= {limit:g} s)", fontsize=10)
    for f, marker in ((1.0, "o"), (2.0, "s")):
        for compensated, color, label in ((False, "C0", "without"), (True, "C3", "with eq. 7")):
            lag = [r.phase_lag_deg(f, compensated) for r in study.rows]
            ax_p.plot(bw, lag, marker + "-", color=color, mfc="none", label=f"{f:g} Hz, {label}")
    ax_p.set_xscale("log")
    ax_p.set_xlabel("joint controller bandwidth [Hz]")
    ax_p.set_ylabel("measured phase lag [deg]")
    ax_p.set_title("phase lag commanded -> measured position (circles)", fontsize=10)
    for ax in (ax_s, ax_p):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    return fig
