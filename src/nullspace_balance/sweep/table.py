"""The results table of a sweep: `DIR/results.parquet`, one row per finished task (issue 12 item 2).

Rows stream to disk as tasks finish: each is written at once as a one-row Parquet file under
`DIR/parts/` (written to a temporary name and renamed, so a killed sweep leaves only whole rows),
and the parts are merged into `results.parquet` every `merge_every_s` and when the sweep ends (the
merged file is also replaced atomically). `read_results` reads both, so a table is complete even
right after a kill; a row that is in both (killed between a merge and the removal of its parts) is
kept once. Columns: `task_id`, the swept keys (e.g. `pendulum.mass_kg`), `seed_index`, `seed`
(the run's derived seed), `status`, `success`, `error`, `wall_time_s`, `attempt` (which invocation
of the sweep ran it: 0, then 1 after a resume, ...), then every scalar metric (nested metrics
flattened with dots, e.g. `ik_modes.hard`).
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from nullspace_balance.executor import TaskResult

RESULTS_FILE = "results.parquet"
PARTS_DIR = "parts"
FIXED_COLUMNS = (
    "task_id",
    "seed_index",
    "seed",
    "status",
    "success",
    "error",
    "wall_time_s",
    "attempt",
)


def flatten_metrics(metrics: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Scalar metrics with dotted names; lists and other non-scalars are left out."""
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten_metrics(value, f"{name}."))
        elif isinstance(value, bool | int | float | str) or value is None:
            out[name] = value
        elif hasattr(value, "item") and getattr(value, "ndim", 1) == 0:  # numpy scalar
            out[name] = value.item()
    return out


def succeeded(status: str, metrics: Mapping[str, Any]) -> bool:
    """A run balanced to its end: it returned, the rod did not fall, the supervisor did not stop
    and the physics did not diverge."""
    return (
        status == "ok"
        and not metrics.get("fell", False)
        and metrics.get("stop_reason", "none") == "none"
        and not metrics.get("simulation_error")
    )


def result_row(result: TaskResult, attempt: int) -> dict[str, Any]:
    """One table row of a finished task."""
    task = result.task
    metrics = flatten_metrics(result.metrics)
    row: dict[str, Any] = {
        "task_id": task.param("task_id"),
        **{k: v for k, v in task.param("combination", ())},
        "seed_index": int(task.param("seed_index", 0)),
        "seed": int(task.seed),
        "status": result.status,
        "success": succeeded(result.status, metrics),
        "error": result.error,
        "wall_time_s": float(result.wall_time_s),
        "attempt": attempt,
    }
    for key, value in metrics.items():
        row.setdefault(key, value)  # a metric never shadows a parameter or a fixed column
    return row


class ResultsWriter:
    """Streams rows into `out_dir` (see the module docstring)."""

    def __init__(self, out_dir: Path, *, attempt: int, merge_every_s: float = 10.0) -> None:
        self._out = Path(out_dir)
        self._parts = self._out / PARTS_DIR
        self._parts.mkdir(parents=True, exist_ok=True)
        self._attempt = attempt
        self._count = 0
        self._merge_every_s = merge_every_s
        self._merged_at = time.monotonic()

    def write(self, result: TaskResult) -> None:
        """Write one finished task (cancelled ones are not rows: they are still to run)."""
        if result.status == "cancelled":
            return
        table = pa.Table.from_pylist([result_row(result, self._attempt)])
        name = f"part-{self._attempt:03d}-{self._count:07d}.parquet"
        self._count += 1
        tmp = self._parts / f".{name}.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, self._parts / name)
        if time.monotonic() - self._merged_at > self._merge_every_s:
            merge_parts(self._out)
            self._merged_at = time.monotonic()

    def close(self) -> None:
        """Merge everything into results.parquet."""
        merge_parts(self._out)


def _concat(tables: list[pa.Table]) -> pa.Table:
    table = pa.concat_tables(tables, promote_options="permissive")
    ids = table.column("task_id").to_pylist()
    first: dict[str, int] = {}
    for i, tid in enumerate(ids):
        first.setdefault(tid, i)
    if len(first) < len(ids):
        table = table.take(sorted(first.values()))
    ordered = [c for c in FIXED_COLUMNS if c in table.column_names]
    params = [c for c in table.column_names if c not in ordered and "." in c and _is_param(c)]
    rest = sorted(c for c in table.column_names if c not in ordered and c not in params)
    return table.select([ordered[0], *params, *ordered[1:], *rest])


def _is_param(column: str) -> bool:
    from nullspace_balance.config import default_config_dict

    section, _, key = column.partition(".")
    return key in default_config_dict().get(section, {})


def _part_files(out_dir: Path) -> list[Path]:
    parts = Path(out_dir) / PARTS_DIR
    return sorted(parts.glob("part-*.parquet")) if parts.is_dir() else []


def read_results(out_dir: Path) -> pa.Table | None:
    """Every finished row of the sweep in `out_dir` (merged file and parts); None when none."""
    out = Path(out_dir)
    tables = []
    if (out / RESULTS_FILE).is_file():
        tables.append(pq.read_table(out / RESULTS_FILE))
    tables.extend(pq.read_table(p) for p in _part_files(out))
    tables = [t for t in tables if t.num_rows]
    return _concat(tables) if tables else None


def merge_parts(out_dir: Path) -> pa.Table | None:
    """Fold the parts into results.parquet (atomically) and remove them; the merged table."""
    out = Path(out_dir)
    parts = _part_files(out)
    table = read_results(out)
    if table is None:
        return None
    if parts or not (out / RESULTS_FILE).is_file():
        tmp = out / f".{RESULTS_FILE}.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, out / RESULTS_FILE)
        for p in parts:
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
    return table


def finite_or_nan(value: Any) -> float:
    """A float for plotting: None and non-numbers become NaN."""
    if value is None or isinstance(value, str):
        return math.nan
    return float(value)
