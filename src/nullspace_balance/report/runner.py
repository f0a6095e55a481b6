"""Running the report's experiments through the run executor and judging them (issue 14, item 1).

`plan_report` validates every experiment's configuration before anything runs (a ConfigError names
the experiment and the field). `run_report` puts every experiment, and every bandwidth point of the
compensation study, into one batch of `executor.run_tasks` (spawned workers, per-task timeout, a
failing task recorded while the rest go on, Ctrl-C keeps what finished). Each experiment writes its
own run folder `DIR/runs/<name>/` (run.json, config.toml, metrics.json, timing.json,
timeseries*.csv, figures/) in its worker; the study's rows are assembled here
(`scenarios.compensation.study_from_results`). Its figures are copied to `DIR/figures/` for the
report, and the verdicts are computed from the metrics by each experiment's checks.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import os
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import tomli_w

from nullspace_balance.config import Config, load_config
from nullspace_balance.controller.loop import check_design
from nullspace_balance.errors import ConfigError, NullspaceBalanceError, OutputError
from nullspace_balance.executor import Task, TaskResult, interrupted, run_tasks
from nullspace_balance.log import TimeSeries, clean_metrics
from nullspace_balance.report.experiments import (
    DERIVED,
    CheckOutcome,
    Experiment,
    Setting,
    Verdict,
    experiments,
    get_experiment,
    verdict_of,
)
from nullspace_balance.runs import (
    RunFolder,
    command_line,
    config_sha256,
    failed_criterion,
    package_version,
    split_timing,
)
from nullspace_balance.scenarios.base import RunRequest, ScenarioResult
from nullspace_balance.scenarios.catalogue import get_scenario
from nullspace_balance.scenarios.compensation import (
    bandwidth_tasks,
    run_bandwidth_task,
    study_from_results,
    study_result,
)

RUNS_DIR = "runs"
FIGURES_DIR = "figures"
Status = Literal["ok", "error", "not run"]


@dataclass(frozen=True, eq=False)
class PlannedExperiment:
    """One experiment as this report runs it: its setting, the validated configuration, the
    duration, every override applied (the experiment's, then the user's) and the config's sha256."""

    experiment: Experiment
    setting: Setting
    config: Config
    duration_s: float | None
    overrides: tuple[str, ...]
    config_sha256: str
    defaults: tuple[str, ...] = ()  # the scenario's own defaults, as `section.key=value`

    @property
    def name(self) -> str:
        return self.experiment.name

    def reproduce(self) -> str:
        """The command that reruns this experiment alone (the identification: `identify`, which
        also identifies the link dynamics)."""
        kind = self.experiment.kind
        if kind == "identification":
            head = "nullspace-balance identify --out DIR"
        else:
            head = f"nullspace-balance run {self.experiment.scenario} --out DIR"
        head += f" --seed {self.setting.seed}"
        if self.duration_s is not None:
            head += f" --duration {self.duration_s:g}"
        return head + "".join(f" --set '{o}'" for o in self.overrides)


@dataclass(frozen=True, eq=False)
class ReportPlan:
    """Every experiment of one report, checked (`plan_report`)."""

    out_dir: Path
    quick: bool
    planned: tuple[PlannedExperiment, ...]
    config_file: str | None
    user_overrides: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class ExperimentOutcome:
    """What one experiment gave: status, the verdict and its checks, the metrics, the figures
    (paths relative to the report folder), the error text, the wall time (summed over its tasks)."""

    planned: PlannedExperiment
    status: Status
    verdict: Verdict
    checks: tuple[CheckOutcome, ...]
    metrics: Mapping[str, Any]
    figures: tuple[str, ...]
    error: str
    wall_time_s: float
    tasks: int

    @property
    def experiment(self) -> Experiment:
        return self.planned.experiment

    @property
    def run_dir(self) -> str:
        return f"{RUNS_DIR}/{self.experiment.name}"


@dataclass(frozen=True, eq=False)
class ReportResult:
    """The whole report: one outcome per experiment (in the catalogue's order)."""

    plan: ReportPlan
    outcomes: tuple[ExperimentOutcome, ...]
    package_version: str
    started_utc: str
    wall_time_s: float
    interrupted: bool
    command_line: tuple[str, ...]


def _utc_now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def _config_toml(config: Config) -> str:
    return tomli_w.dumps(config.to_dict())


def plan_report(
    out_dir: Path,
    *,
    quick: bool = False,
    config_file: Path | None = None,
    overrides: Sequence[str] = (),
    names: Sequence[str] | None = None,
) -> ReportPlan:
    """Validate every experiment's configuration (scenario defaults, `config_file`, the
    experiment's overrides, then the user's `overrides`; later wins); a ConfigError names the
    experiment. `names` selects experiments (default: all)."""
    chosen = (
        [get_experiment(n) for n in names] if names is not None else list(experiments().values())
    )
    planned: list[PlannedExperiment] = []
    for exp in chosen:
        setting = exp.setting(quick)
        all_overrides = (*setting.overrides, *overrides)
        scenario = get_scenario(exp.scenario) if exp.kind != "identification" else None
        extra: dict[str, dict[str, Any]] = {}
        for source in (scenario.config_defaults if scenario else {}, exp.extra_defaults):
            for section, values in source.items():
                extra.setdefault(section, {}).update(values)
        try:
            config = load_config(config_file, all_overrides, extra=extra)
            check_design(config)
            if scenario is not None:
                scenario.check(config)
        except NullspaceBalanceError as exc:
            raise ConfigError(f"experiment {exp.name}: {exc}") from None
        duration_s: float | None = None
        if scenario is not None:
            duration_s = (
                scenario.default_duration_s if setting.duration_s is None else setting.duration_s
            )
            if duration_s < scenario.min_duration_s:
                raise ConfigError(
                    f"experiment {exp.name}: duration {duration_s:g} s is shorter than "
                    f"{scenario.name}'s {scenario.min_duration_s:g} s"
                )
        planned.append(
            PlannedExperiment(
                exp,
                setting,
                config,
                duration_s,
                tuple(all_overrides),
                config_sha256(_config_toml(config)),
                tuple(
                    f"{section}.{key}={json.dumps(value)}"
                    for section, values in extra.items()
                    for key, value in values.items()
                ),
            )
        )
    return ReportPlan(
        Path(out_dir),
        quick,
        tuple(planned),
        None if config_file is None else str(config_file),
        tuple(overrides),
    )


# --- the tasks -----------------------------------------------------------------------------------


def _run_info(p: PlannedExperiment, line: Sequence[str]) -> dict[str, Any]:
    """The run.json fields of an experiment's run folder known before it runs."""
    return {
        "command": "report",
        "experiment": p.name,
        "scenario": p.experiment.scenario,
        "seed": p.setting.seed,
        "duration_s": p.duration_s,
        "overrides": list(p.overrides),
        "command_line": list(line),
        "config_sha256": p.config_sha256,
    }


def report_tasks(plan: ReportPlan, line: Sequence[str] = ()) -> list[Task]:
    """One task per experiment; the compensation study as one task per bandwidth (its points)."""
    tasks: list[Task] = []
    for p in plan.planned:
        if p.experiment.kind == "compensation":
            c = p.config.compensation
            tasks.extend(
                bandwidth_tasks(
                    p.config,
                    c.study_bandwidths_hz,
                    seed=p.setting.seed,
                    duration_s=p.duration_s or 10.0,
                    settling_limit_s=c.study_settling_limit_s,
                    prefix=p.name,
                )
            )
            continue
        tasks.append(
            Task(
                p.experiment.scenario,
                overrides=p.overrides,
                seed=p.setting.seed,
                duration_s=p.duration_s,
                params=(
                    ("experiment", p.name),
                    ("config", p.config.to_dict()),
                    ("run_dir", str(plan.out_dir / RUNS_DIR / p.name)),
                    ("info", _run_info(p, line)),
                ),
                name=p.name,
            )
        )
    return tasks


def _owner(task: Task) -> str:
    """The experiment a task belongs to (a bandwidth point's name is `<experiment>/bw_..`)."""
    return str(task.param("experiment") or task.name.split("/")[0])


def run_report_task(task: Task) -> dict[str, Any]:
    """The executor's runner: a bandwidth point of the compensation study, or one experiment
    (its run folder written here, in the worker); returns the deterministic metrics and the
    names of the figures written."""
    if task.param("bandwidth_hz") is not None:
        return run_bandwidth_task(task)
    exp = get_experiment(str(task.param("experiment")))
    config = Config.model_validate(task.param("config"))
    folder = RunFolder.prepare(Path(task.param("run_dir")), task.param("info"))
    folder.write_text("config.toml", _config_toml(config))
    try:
        if exp.kind == "identification":
            result = _identification(config, task.seed)
        else:
            request = RunRequest(
                config=config,
                seed=task.seed,
                duration_s=float(task.duration_s or 0.0),
                recorder=folder,
                out_dir=folder.path,
            )
            result = get_scenario(exp.scenario).run(request)
        return _write_run(folder, exp, result)
    except Exception as exc:
        folder.finish("error", 1, " ".join(f"{type(exc).__name__}: {exc}".split())[:300])
        raise


def _identification(config: Config, seed: int) -> ScenarioResult:
    """Fig. 3: the Cartesian identification of `identify` (circles, rod locked; eq. 5 fit and the
    eq. 7 check on the plant), with its metrics and figure; the log is its gain/phase table, one
    row per circle."""
    from nullspace_balance.identify.experiment import identification_metrics, identify_cartesian
    from nullspace_balance.plots.identification import identification_figure
    from nullspace_balance.sim.plant import SimulatedRobot

    robot = SimulatedRobot(config, seed=seed)
    ident = identify_cartesian(robot, config, truth=lambda: robot.truth().p_world_flange_m[:2])
    metrics = identification_metrics(ident)
    rows = list(metrics["phase_gain_table"].values())
    columns = ("frequency_hz", "amplitude_m", "compensated", "gain_ratio", "phase_deg")
    log = TimeSeries({c: np.array([float(r[c]) for r in rows]) for c in columns})
    return ScenarioResult(metrics=metrics, log=log, figures={"fig3": identification_figure(ident)})


def _write_run(folder: RunFolder, exp: Experiment, result: ScenarioResult) -> dict[str, Any]:
    """The run folder's outputs; what the report needs back."""
    metrics = dict(result.metrics)
    has_log = len(result.log.signals) > 0
    if exp.derived is not None and has_log:
        metrics.update(DERIVED[exp.derived](result.log))
    with folder.writing():
        folder.write_metrics(metrics)
        if has_log:
            folder.write_log(result.log)
        folder.write_figures(result.figures)
        why = failed_criterion(metrics) if exp.kind == "scenario" else None
        folder.finish("failed_criterion" if why else "succeeded", 3 if why else 0, why)
    kept, _ = split_timing(metrics)
    return {"metrics": clean_metrics(kept), "figures": sorted(result.figures)}


# --- the report ----------------------------------------------------------------------------------


def _outcome(
    p: PlannedExperiment,
    status: Status,
    metrics: Mapping[str, Any],
    figures: Sequence[str],
    error: str,
    wall_time_s: float,
    tasks: int,
) -> ExperimentOutcome:
    if status == "ok":
        checks = tuple(c.evaluate(metrics) for c in p.experiment.checks)
        verdict: Verdict = verdict_of(checks)
    else:
        checks, verdict = (), ("error" if status == "error" else "not run")
    return ExperimentOutcome(
        p, status, verdict, checks, metrics, tuple(figures), error, wall_time_s, tasks
    )


def _compensation_outcome(
    plan: ReportPlan, p: PlannedExperiment, results: Sequence[TaskResult], line: Sequence[str]
) -> tuple[Status, dict[str, Any], list[str], str]:
    """Assemble the study from its points and write its run folder here."""
    if any(r.status == "cancelled" for r in results):
        return "not run", {}, [], "interrupted before every bandwidth ran"
    try:
        study = study_from_results(
            results, p.config.compensation.study_settling_limit_s, stop_when_both_fail=True
        )
    except NullspaceBalanceError as exc:
        return "error", {}, [], str(exc)
    result = study_result(study, p.duration_s or 10.0)
    folder = RunFolder.prepare(plan.out_dir / RUNS_DIR / p.name, _run_info(p, line))
    folder.write_text("config.toml", _config_toml(p.config))
    back = _write_run(folder, p.experiment, result)
    return "ok", back["metrics"], back["figures"], ""


def check_report_dir(out_dir: Path) -> None:
    """Refuse (OutputError) a report folder whose `runs`, `figures` or report files are in the
    way (what `runs.check_output_dir` does not know of); nothing is created here."""
    out = Path(out_dir)
    for name in (RUNS_DIR, FIGURES_DIR):
        if (out / name).exists() and not (out / name).is_dir():
            raise OutputError(f"--out {out}: a file is in the way: {out / name} is not a directory")
    for name in ("report.html", "report.md"):
        if (out / name).is_dir():
            raise OutputError(f"--out {out}: {out / name} is a directory, an output file's name")


def run_report(
    plan: ReportPlan,
    *,
    workers: int | None = None,
    timeout_s: float | None = None,
    progress: bool = True,
    line: Sequence[str] | None = None,
    assembling: Callable[[], contextlib.AbstractContextManager[Any]] = contextlib.nullcontext,
) -> ReportResult:
    """Run every task of `plan` in one batch of the run executor and judge each experiment. A
    Ctrl-C (KeyboardInterrupt, e.g. `RunInterrupted`) during the batch keeps what finished: the
    rest is "not run". The run folders go to `plan.out_dir / runs`, the figures are copied to
    `plan.out_dir / figures` as `<experiment>-<figure>.png`; `assembling` guards that part (e.g.
    `SignalGuard.deferred`: a signal then waits for its end)."""
    line = tuple(command_line(sys.argv) if line is None else line)
    started = _utc_now()
    t0 = time.perf_counter()
    tasks = report_tasks(plan, line)
    # the longest first (the study's points, the identification), so the pool ends together
    order = sorted(
        range(len(tasks)),
        key=lambda i: (
            tasks[i].param("bandwidth_hz") is None,
            _owner(tasks[i]) != "fig3_identification",
        ),
    )
    ordered = [tasks[i] for i in order]
    results = run_tasks(
        ordered,
        run_report_task,
        workers=workers,
        progress=progress,
        timeout_s=timeout_s,
        description="paper report",
    )
    with assembling():
        outcomes = _assemble(plan, results, line)
    return ReportResult(
        plan=plan,
        outcomes=tuple(outcomes),
        package_version=package_version(),
        started_utc=started,
        wall_time_s=time.perf_counter() - t0,
        interrupted=interrupted(results),
        command_line=line,
    )


def _close_orphan(run_dir: Path, status: str, message: str) -> None:
    """A run folder whose worker was ended (timeout, Ctrl-C) still says "running": say how it
    ended (its log, streamed up to then, is kept)."""
    path = run_dir / "run.json"
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError):
        return
    if info.get("status") != "running":
        return
    info.update(status=status, exit_code=1 if status == "error" else 130, message=message[:300])
    info["ended_utc"] = _utc_now()
    tmp = path.with_name(".run.json.tmp")
    tmp.write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def _assemble(
    plan: ReportPlan, results: Sequence[TaskResult], line: Sequence[str]
) -> list[ExperimentOutcome]:
    """The outcome of every planned experiment from the batch's results."""
    by_owner: dict[str, list[TaskResult]] = {}
    for r in results:
        by_owner.setdefault(_owner(r.task), []).append(r)
    outcomes: list[ExperimentOutcome] = []
    figures_dir = plan.out_dir / FIGURES_DIR
    for p in plan.planned:
        mine = by_owner.get(p.name, [])
        wall_s = sum(r.wall_time_s for r in mine)
        if p.experiment.kind == "compensation":
            status, metrics, figures, error = _compensation_outcome(plan, p, mine, line)
        elif not mine:
            status, metrics, figures, error = "not run", {}, [], "no task ran"
        else:
            r = mine[0]
            if r.ok:
                status, metrics = "ok", dict(r.metrics["metrics"])
                figures, error = list(r.metrics["figures"]), ""
            else:
                status = "not run" if r.status == "cancelled" else "error"
                metrics, figures, error = {}, [], f"{r.status}: {r.error}"
                _close_orphan(
                    plan.out_dir / RUNS_DIR / p.name,
                    "interrupted" if status == "not run" else "error",
                    error,
                )
        copied: list[str] = []
        for fig in figures:
            src = plan.out_dir / RUNS_DIR / p.name / FIGURES_DIR / f"{fig}.png"
            if src.is_file():
                figures_dir.mkdir(parents=True, exist_ok=True)
                rel = f"{FIGURES_DIR}/{p.name}-{fig}.png"
                shutil.copyfile(src, plan.out_dir / rel)
                copied.append(rel)
        outcomes.append(_outcome(p, status, metrics, copied, error, wall_s, len(mine)))
    return outcomes


def exit_status(result: ReportResult) -> tuple[int, str, str | None]:
    """(exit code, run.json status, message): 1 when an experiment ended in an error, 3 when a
    verdict is not "holds" (naming them), else 0; an interruption is the caller's to report."""
    errors = [o.experiment.name for o in result.outcomes if o.status == "error"]
    if errors:
        return 1, "failed", f"{len(errors)} experiment(s) ended in an error: {', '.join(errors)}"
    failing = [
        f"{o.experiment.name} ({o.verdict})"
        for o in result.outcomes
        if o.status == "ok" and o.verdict != "holds"
    ]
    if failing:
        return 3, "failed_criterion", f"claims that do not fully hold: {', '.join(failing)}"
    return 0, "succeeded", None


def summary_metrics(result: ReportResult) -> dict[str, Any]:
    """The report's metrics.json: per experiment its verdict, checks and headline metrics (the
    wall times go to timing.json)."""
    out: dict[str, Any] = {"quick": result.plan.quick, "interrupted": result.interrupted}
    for o in result.outcomes:
        out[o.experiment.name] = {
            "verdict": o.verdict,
            "status": o.status,
            "error": o.error,
            "checks": {
                c.check.describe(): {"value": c.value, "bound": c.bound, "passed": c.passed}
                for c in o.checks
            },
            "wall_time_s": o.wall_time_s,
        }
    out["wall_time_s"] = result.wall_time_s
    return out
