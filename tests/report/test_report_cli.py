"""`report` refuses bad input before anything runs: one line naming it, exit 2, nothing written."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from nullspace_balance.cli import app
from nullspace_balance.report import plan_report
from nullspace_balance.report.experiments import EXPERIMENTS


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["--set", "pendulum.no_such_key=1"], "no_such_key"),
        (["--set", "pendulum.mass_kg=0.2", "--set", "pendulum.mass_kg=0.3"], "pendulum.mass_kg"),
        (["--workers", "-1"], "--workers"),
        (["--timeout", "0"], "--timeout"),
    ],
)
def test_bad_input_is_refused_before_anything_runs(
    tmp_path: Path, args: list[str], said: str
) -> None:
    out = tmp_path / "r"
    res = CliRunner().invoke(app, ["report", "--out", str(out), *args])
    assert res.exit_code == 2, res.output
    assert said in res.output and len(res.output.strip().splitlines()) == 1
    assert not out.exists()


def test_a_file_in_the_way_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "r"
    out.mkdir()
    (out / "runs").write_text("not a folder")
    res = CliRunner().invoke(app, ["report", "--out", str(out)])
    assert res.exit_code == 2 and "runs" in res.output
    assert sorted(p.name for p in out.iterdir()) == ["runs"]


def test_the_plan_layers_the_users_overrides_over_the_experiments(tmp_path: Path) -> None:
    plan = plan_report(tmp_path, quick=True, overrides=["sensors.tilt_offset_deg=0.2"])
    assert [p.name for p in plan.planned] == [e.name for e in EXPERIMENTS]
    by_name = {p.name: p for p in plan.planned}
    assert all(p.config.sensors.tilt_offset_deg == 0.2 for p in plan.planned)  # the user's wins
    assert by_name["fig6_sensor_offset"].overrides[-1] == "sensors.tilt_offset_deg=0.2"
    assert by_name["fig3_identification"].config.pendulum.locked  # the experiment's defaults
    assert by_name["baseline_eq11"].config.pendulum.initial_alpha_deg == 12.0  # the scenario's
    assert by_name["compensation_study"].config.compensation.study_bandwidths_hz == [8.0, 3.0]
    full = {p.name: p for p in plan_report(tmp_path).planned}
    assert full["fig6_sensor_offset"].duration_s == 20.0
    assert len(full["compensation_study"].config.compensation.study_bandwidths_hz) > 2


def test_an_experiment_that_fails_is_reported_as_an_error_not_a_crash(tmp_path: Path) -> None:
    """Through the real executor: a task over its timeout is ended; the report says "error" with
    the reason, its run folder says how it ended, the exit status is 1."""
    from nullspace_balance.report import exit_status, render_markdown, run_report

    plan = plan_report(tmp_path, quick=True, names=["fig5_stabilize"])
    result = run_report(plan, workers=1, timeout_s=0.05, progress=False, line=("test",))
    (outcome,) = result.outcomes
    assert outcome.status == "error" and outcome.verdict == "error"
    assert "timeout" in outcome.error
    assert exit_status(result)[0] == 1
    assert "Error: `timeout: ended after the timeout" in render_markdown(result)
    manifest = tmp_path / "runs" / "fig5_stabilize" / "run.json"
    if manifest.is_file():  # the worker had begun its folder before it was ended
        run = json.loads(manifest.read_text())
        assert run["status"] == "error" and "timeout" in run["message"]
