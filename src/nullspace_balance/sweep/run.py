"""Run a sweep (resumable) and draw its figures (issue 12 items 1, 4, 5).

`DIR/sweep.json` holds the sweep's identity (`SweepSpec.identity`) and one entry per invocation;
a restart with the same arguments runs only the tasks without a row in the table (failed and
timed-out tasks have rows: they are recorded, not retried), on either backend. Restarting into a
directory that holds another sweep is refused.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.errors import ConfigError
from nullspace_balance.executor import Task, interrupted, run_tasks
from nullspace_balance.plots.sweep import region_of_attraction_figure, sweep_line_figure
from nullspace_balance.scenarios.base import RunRequest
from nullspace_balance.scenarios.catalogue import get_scenario
from nullspace_balance.sweep.spec import SweepSpec, build_sweep
from nullspace_balance.sweep.table import (
    RESULTS_FILE,
    ResultsWriter,
    finite_or_nan,
    flatten_metrics,
    read_results,
)

MANIFEST_FILE = "sweep.json"


def is_wall_clock(key: str) -> bool:
    """A wall-clock figure of a run (the run folder's rule): not a metric of the table, whose
    `wall_time_s` is the task's wall time."""
    return (
        key == "real_time_factor"
        or key.startswith("control_step_us")
        or "wall" in key
        or key.endswith("_us_median")
    )


def run_sweep_task(task: Task) -> dict[str, Any]:
    """The executor's runner: the task's scenario on its validated configuration and seed; the
    flattened scalar metrics, without wall-clock figures (deterministic)."""
    config = Config.model_validate(task.param("config"))
    scenario = get_scenario(task.scenario)
    duration_s = scenario.default_duration_s if task.duration_s is None else task.duration_s
    result = scenario.run(RunRequest(config=config, seed=task.seed, duration_s=duration_s))
    return {k: v for k, v in flatten_metrics(result.metrics).items() if not is_wall_clock(k)}


@dataclass(frozen=True)
class SweepPlan:
    """The sweep's tasks, those still to run, and which invocation this is."""

    spec: SweepSpec
    tasks: tuple[Task, ...]
    todo: tuple[Task, ...]
    attempt: int


@dataclass(frozen=True)
class SweepOutcome:
    """What one invocation did."""

    total: int
    already_done: int
    ran: int
    not_ok: int
    interrupted: bool
    wall_time_s: float
    table: Path


def _manifest(out_dir: Path) -> dict[str, Any] | None:
    path = Path(out_dir) / MANIFEST_FILE
    if not path.is_file():
        return None
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except json.JSONDecodeError:
        raise ConfigError(f"--out {out_dir}: {MANIFEST_FILE} is not valid JSON") from None
    return data


def plan_sweep(out_dir: Path, spec: SweepSpec) -> SweepPlan:
    """Validate every combination and find what is left to run in `out_dir` (ConfigError when
    `out_dir` holds another sweep)."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    tasks = build_sweep(spec)
    manifest = _manifest(out)
    attempt = 0
    if manifest is not None:
        identity = json.loads(json.dumps(spec.identity()))
        if manifest.get("spec") != identity:
            raise ConfigError(
                f"--out {out}: holds another sweep ({MANIFEST_FILE} differs in "
                f"{', '.join(sorted(k for k in identity if manifest['spec'].get(k) != identity[k]))}"
                "); resume with the same arguments or use a new directory"
            )
        attempt = len(manifest.get("attempts", []))
    table = read_results(out) if out.is_dir() else None
    done = set() if table is None else set(table.column("task_id").to_pylist())
    todo = tuple(t for t in tasks if t.param("task_id") not in done)
    return SweepPlan(spec, tuple(tasks), todo, attempt)


def run_sweep(
    out_dir: Path,
    plan: SweepPlan,
    *,
    backend: str = "local",
    scheduler: str | None = None,
    workers: int | None = None,
    timeout_s: float | None = None,
    progress: bool = True,
) -> SweepOutcome:
    """Run the plan's missing tasks, streaming rows into `out_dir`; then merge and draw."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    manifest = _manifest(out) or {"spec": plan.spec.identity(), "attempts": []}
    manifest["attempts"].append(
        {
            "attempt": plan.attempt,
            "backend": backend,
            "scheduler": scheduler,
            "workers": workers,
            "tasks_to_run": len(plan.todo),
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
    )
    (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
    writer = ResultsWriter(out, attempt=plan.attempt)
    t0 = time.perf_counter()
    try:
        results = run_tasks(
            plan.todo,
            run_sweep_task,
            workers=workers,
            progress=progress,
            timeout_s=timeout_s,
            backend=backend,
            scheduler=scheduler,
            description="sweep",
            on_result=writer.write,
        )
    finally:
        writer.close()
    wall_s = time.perf_counter() - t0
    ran = [r for r in results if r.status != "cancelled"]
    plot_sweep(out)
    return SweepOutcome(
        total=len(plan.tasks),
        already_done=len(plan.tasks) - len(plan.todo),
        ran=len(ran),
        not_ok=sum(not r.ok for r in ran),
        interrupted=interrupted(results),
        wall_time_s=wall_s,
        table=out / RESULTS_FILE,
    )


# --- figures --------------------------------------------------------------------------------------


def _cell_stats(
    table_rows: list[dict[str, Any]], keys: Sequence[str], cells: Sequence[tuple[Any, ...]]
) -> tuple[np.ndarray, np.ndarray]:
    """Success rate and median settling time (of the successful, settled runs) per cell."""
    by_cell: dict[tuple[Any, ...], list[dict[str, Any]]] = {c: [] for c in cells}
    for row in table_rows:
        cell = tuple(row.get(k) for k in keys)
        if cell in by_cell:
            by_cell[cell].append(row)
    rate = np.full(len(cells), math.nan)
    settle = np.full(len(cells), math.nan)
    for i, cell in enumerate(cells):
        rows = by_cell[cell]
        if not rows:
            continue
        rate[i] = float(np.mean([bool(r["success"]) for r in rows]))
        times = [finite_or_nan(r.get("settling_time_s")) for r in rows if r["success"]]
        times = [t for t in times if math.isfinite(t)]
        if times:
            settle[i] = float(np.median(times))
    return rate, settle


def plot_sweep(out_dir: Path) -> list[Path]:
    """Draw the sweep's figures from its table into `out_dir/figures/`: over two (the first two)
    swept parameters `region_of_attraction.png`, over one `sweep_line.png`; the paths written."""
    out = Path(out_dir)
    manifest = _manifest(out)
    if manifest is None:
        raise ConfigError(f"--plot {out}: no {MANIFEST_FILE} there (not a sweep directory)")
    table = read_results(out)
    if table is None:
        raise ConfigError(f"--plot {out}: the sweep has no finished task yet")
    axes: dict[str, list[Any]] = manifest["spec"]["axes"]
    keys = list(axes)
    rows = table.to_pylist()
    spec = manifest["spec"]
    n_seeds = spec["seeds"]
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    subtitle = f"{spec['scenario']}, {spec['duration_s']:g} s, {n_seeds} seed(s) per cell"
    if len(keys) >= 2:
        x_key, y_key = keys[0], keys[1]
        cells = [(x, y) for y in axes[y_key] for x in axes[x_key]]
        rate, settle = _cell_stats(rows, [x_key, y_key], cells)
        shape = (len(axes[y_key]), len(axes[x_key]))
        others = f"; pooled over {', '.join(keys[2:])}" if len(keys) > 2 else ""
        fig = region_of_attraction_figure(
            axes[x_key],
            axes[y_key],
            rate.reshape(shape),
            settle.reshape(shape),
            x_key,
            y_key,
            f"Region of attraction: {subtitle}{others}",
        )
        path = figures / "region_of_attraction.png"
    else:
        key = keys[0]
        rate, settle = _cell_stats(rows, [key], [(v,) for v in axes[key]])
        fig = sweep_line_figure(axes[key], rate, settle, key, f"Sweep of {key}: {subtitle}")
        path = figures / "sweep_line.png"
    fig.savefig(path, dpi=100)
    written.append(path)
    return written
