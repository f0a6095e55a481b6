"""Parameter sweeps (issue 12): both backends give the same metrics, a killed sweep resumes with
no task lost and none run twice, seeds derive from the task, bad input is refused before running."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from nullspace_balance.cli import app

pytest.importorskip("pyarrow")  # the optional extra [sweep] (in the test extra too)

from nullspace_balance.sweep.run import plan_sweep, run_sweep
from nullspace_balance.sweep.spec import SweepSpec, build_sweep, parse_param
from nullspace_balance.sweep.table import read_results

SRC = Path(__file__).resolve().parents[2] / "src"
TIMING = {"wall_time_s", "attempt"}


def _spec(**changes: Any) -> SweepSpec:
    base: dict[str, Any] = dict(
        scenario="stabilize",
        axes=(
            parse_param("pendulum.initial_alpha_deg=4:22:2"),
            parse_param("pendulum.mass_kg=0.11,0.3"),
        ),
        seeds=1,
        sweep_seed=0,
        duration_s=1.0,
    )
    base.update(changes)
    return SweepSpec(**base)


def _rows(out: Path) -> dict[str, dict[str, Any]]:
    table = read_results(out)
    assert table is not None
    return {r["task_id"]: r for r in table.to_pylist()}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def test_the_run_seed_derives_from_the_combination_and_the_sweep_seed() -> None:
    tasks = build_sweep(_spec(seeds=2))
    again = build_sweep(_spec(seeds=2))
    other = build_sweep(_spec(seeds=2, sweep_seed=1))
    assert [t.seed for t in tasks] == [t.seed for t in again]
    assert len({t.seed for t in tasks}) == len(tasks) == 8  # 2 x 2 combinations x 2 seeds
    assert all(a.seed != b.seed for a, b in zip(tasks, other, strict=True))
    # a task keeps its seed when the grid around it changes (it depends on its own values only)
    wider = build_sweep(
        _spec(
            axes=(
                parse_param("pendulum.initial_alpha_deg=4,13,22"),
                parse_param("pendulum.mass_kg=0.11,0.3"),
            )
        )
    )
    by_values = {t.param("combination"): t.seed for t in wider}
    assert all(
        by_values[t.param("combination")] == t.seed for t in tasks if t.param("seed_index") == 0
    )


@pytest.mark.acceptance
def test_local_pool_and_dask_cluster_give_identical_metrics(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    spec = _spec()
    local = run_sweep(
        tmp_path / "local", plan_sweep(tmp_path / "local", spec), workers=2, progress=False
    )
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        dask = run_sweep(
            tmp_path / "dask",
            plan_sweep(tmp_path / "dask", spec),
            backend="dask",
            scheduler=cluster.scheduler_address,
            progress=False,
        )
    assert local.ran == dask.ran == 4 and local.not_ok == dask.not_ok == 0
    a, b = _rows(tmp_path / "local"), _rows(tmp_path / "dask")
    assert a.keys() == b.keys()
    for tid, row in a.items():
        different = [k for k in row if k not in TIMING and not _same(row[k], b[tid].get(k))]
        assert different == [], (tid, different)
    # the sweep measures something: the small tilt balances and settles, the 22 deg one falls
    by_alpha = {(r["pendulum.initial_alpha_deg"], r["pendulum.mass_kg"]): r for r in a.values()}
    assert by_alpha[(4.0, 0.11)]["success"] and by_alpha[(4.0, 0.11)]["settling_time_s"] < 1.0
    assert not by_alpha[(22.0, 0.11)]["success"] and by_alpha[(22.0, 0.11)]["fell"]
    assert (tmp_path / "local" / "figures" / "region_of_attraction.png").stat().st_size > 10_000


def _sweep_cmd(out: Path) -> list[str]:
    return [
        sys.executable, "-m", "nullspace_balance.cli", "sweep", "--out", str(out),
        "--param", "pendulum.initial_alpha_deg=2:10:2", "--param", "pendulum.mass_kg=0.11,0.2",
        "--duration", "1", "--workers", "1",
    ]  # fmt: skip


@pytest.mark.acceptance
def test_a_killed_sweep_resumes_with_no_task_lost_and_none_run_twice(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.Popen(
        _sweep_cmd(out), env=env, start_new_session=True,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline and len(list((out / "parts").glob("part-*"))) < 1:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its workers, mid-run, no cleanup
    proc.wait()
    before = _rows(out)
    assert 1 <= len(before) < 4, len(before)
    resumed = subprocess.run(_sweep_cmd(out), env=env, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"{len(before)} already done, {4 - len(before)} to run" in resumed.stdout
    after = _rows(out)
    assert len(after) == 4 and set(after) == {
        t.param("task_id")
        for t in build_sweep(
            SweepSpec(
                "stabilize",
                (
                    parse_param("pendulum.initial_alpha_deg=2:10:2"),
                    parse_param("pendulum.mass_kg=0.11,0.2"),
                ),
                1,
                0,
                1.0,
            )
        )
    }
    # the rows written before the kill are untouched, the resumed invocation ran only the rest
    assert all(after[tid] == row for tid, row in before.items())
    assert sum(r["attempt"] == 1 for r in after.values()) == 4 - len(before)
    assert all(r["status"] == "ok" for r in after.values())
    assert not list((out / "parts").glob("part-*"))  # merged into results.parquet


runner = CliRunner()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--param", "pendulum.nosuch=0:1:3"], "unknown key 'pendulum.nosuch'"),
        (["--param", "nosuch.mass_kg=0:1:3"], "unknown section 'nosuch'"),
        (["--param", "pendulum.mass_kg=0.5:0.1:3"], "reversed range"),
        (["--param", "pendulum.mass_kg=0.1:0.1:3"], "empty range"),
        (["--param", "pendulum.mass_kg=0.1:0.5:0"], "N = 0"),
        (["--param", "pendulum.mass_kg="], "no values"),
        (["--param", "pendulum.initial_alpha_deg=0:40:5"], "pendulum.initial_alpha_deg"),
        (["--param", "pendulum.mass_kg=0.1:0.5:3", "--seeds", "0"], "--seeds 0"),
        (["--param", "pendulum.mass_kg=0.1:0.5:3", "--workers", "-1"], "--workers -1"),
        (["--param", "pendulum.mass_kg=0.1:0.5:3", "--timeout", "0"], "--timeout"),
        (["--param", "pendulum.mass_kg=0.1:0.5:3", "--backend", "spark"], "--backend spark"),
        (["--param", "pendulum.mass_kg=0.1:0.5:3", "--scheduler", "tcp://x:1"], "--scheduler"),
        (
            [
                "--param",
                "pendulum.mass_kg=0.1",
                "--backend",
                "dask",
                "--scheduler",
                "tcp://127.0.0.1:9",
            ],
            "no Dask scheduler reachable",
        ),
        ([], "--param: give at least one"),
    ],
)
def test_bad_sweep_input_exits_2_with_one_line_before_anything_runs(
    tmp_path: Path, args: list[str], needle: str
) -> None:
    out = tmp_path / "sweep"
    result = runner.invoke(app, ["sweep", "--out", str(out), "--duration", "1", *args])
    assert result.exit_code == 2, result.output
    assert needle in result.output
    assert len(result.output.strip().splitlines()) == 1, result.output
    assert not out.exists()  # nothing ran, nothing was written


def test_a_directory_of_another_sweep_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    out.mkdir()
    (out / "sweep.json").write_text(
        '{"spec": {"scenario": "stabilize", "seeds": 3}, "attempts": []}'
    )
    result = runner.invoke(
        app, ["sweep", "--out", str(out), "--param", "pendulum.mass_kg=0.1,0.2", "--duration", "1"]
    )
    assert result.exit_code == 2 and "holds another sweep" in result.output, result.output
