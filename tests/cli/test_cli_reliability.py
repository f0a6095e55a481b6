"""Issue 11: every output location checked first, one line and a documented exit code for every
input that once gave a traceback, failed runs exit 3, run folders say what made them."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from nullspace_balance.cli import app
from nullspace_balance.errors import NullspaceBalanceError

runner = CliRunner()


def _text(result: object) -> str:
    return str(getattr(result, "output", ""))  # stdout and stderr, as a terminal shows them


def _one_line_refusal(result: object, code: int, needle: str) -> str:
    text = _text(result)
    assert getattr(result, "exit_code", None) == code, text
    assert "Traceback" not in text
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1, text
    assert needle in lines[0], lines[0]
    return lines[0]


def test_a_file_in_the_way_is_refused_before_the_run(tmp_path: Path) -> None:
    in_the_way = tmp_path / "existing_file"
    in_the_way.write_text("x")
    # once: 52 s of simulation, then a NotADirectoryError traceback
    result = runner.invoke(app, ["run", "compensation", "--out", str(in_the_way / "sub")])
    line = _one_line_refusal(result, 2, str(in_the_way))
    assert "not a directory" in line
    result = runner.invoke(app, ["run", "hold", "--out", str(in_the_way)])
    assert "exists and is not a directory" in _one_line_refusal(result, 2, str(in_the_way))
    (tmp_path / "d" / "figures").parent.mkdir()
    (tmp_path / "d" / "figures").write_text("a file named like the figures folder")
    result = runner.invoke(app, ["run", "hold", "--out", str(tmp_path / "d")])
    _one_line_refusal(result, 2, "figures")


def test_an_out_that_cannot_be_created_is_refused_before_the_run() -> None:
    # sysfs refuses new directories even to root
    result = runner.invoke(app, ["run", "hold", "--out", "/sys/nullspace_balance_out/x"])
    _one_line_refusal(result, 2, "/sys/nullspace_balance_out/x")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only directory")
def test_a_read_only_out_is_refused_before_the_run(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        result = runner.invoke(app, ["run", "hold", "--out", str(ro / "x")])
        _one_line_refusal(result, 2, "not writable")
        result = runner.invoke(app, ["run", "hold", "--out", str(ro)])
        _one_line_refusal(result, 2, "not writable")
    finally:
        ro.chmod(0o700)


def test_binary_and_unreadable_config_files_are_refused(tmp_path: Path) -> None:
    binary = tmp_path / "c.toml"
    binary.write_bytes(bytes(range(256)) * 4)  # once: UnicodeDecodeError
    result = runner.invoke(app, ["run", "hold", "--config", str(binary), "--out", str(tmp_path)])
    _one_line_refusal(result, 2, "not a text file")
    result = runner.invoke(app, ["run", "hold", "--config", str(tmp_path), "--out", str(tmp_path)])
    _one_line_refusal(result, 2, "not a file")


@pytest.mark.parametrize(
    ("setting", "needle"),
    [
        ("pendulum.length_m=true", "a number accepted, got a boolean true"),  # once a 1 m rod
        ("pendulum.locked=1", "true or false accepted, got an integer 1"),
        ("joint_control.velocity_feedforward=yes", "true or false accepted, got a string"),
        ('pendulum.mass_kg="0.2"', "a number accepted, got a string '0.2'"),
        ("identify.cycles=2.0", "a whole number accepted, got a float 2.0"),
        ("control.lqr_q_diag=[100, 1, false, 1]", "control.lqr_q_diag.2"),
    ],
)
def test_loose_types_are_refused(tmp_path: Path, setting: str, needle: str) -> None:
    result = runner.invoke(app, ["run", "hold", "--set", setting, "--out", str(tmp_path / "o")])
    _one_line_refusal(result, 2, needle)
    assert not (tmp_path / "o").exists()


def test_a_repeated_set_is_refused(tmp_path: Path) -> None:
    args = ["--set", "pendulum.mass_kg=0.2", "--set", "pendulum.mass_kg=0.3"]
    result = runner.invoke(app, ["run", "hold", *args, "--out", str(tmp_path)])
    _one_line_refusal(result, 2, "already set by --set pendulum.mass_kg=0.2")


@pytest.mark.parametrize("name", ["run[/x]", "[seed1]", "[bold]b[/bold]"])
def test_brackets_in_out_are_printed_as_given(tmp_path: Path, name: str) -> None:
    out = tmp_path / "a" / name
    result = runner.invoke(app, ["run", "stabilize", "--duration", "0.3", "--out", str(out)])
    assert result.exit_code == 0, _text(result)
    assert f"metrics: {out / 'metrics.json'}" in result.output  # once: MarkupError, or eaten
    assert (out / "metrics.json").is_file()


def test_units_in_help_and_table_headers_survive() -> None:
    assert "simulated time [s]" in runner.invoke(app, ["run", "--help"]).output
    assert "default duration [s]" in runner.invoke(app, ["list"]).output


def test_an_unexpected_exception_is_one_line_exit_1_with_the_traceback_in_the_run_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from nullspace_balance.scenarios import catalogue
    from nullspace_balance.scenarios.base import Scenario

    def broken(request: object) -> object:
        raise ZeroDivisionError("a bug deep inside")

    fake = Scenario("broken", "raises", 1.0, broken)
    monkeypatch.setattr(catalogue, "get_scenario", lambda name: fake)
    out = tmp_path / "o"
    result = runner.invoke(app, ["run", "broken", "--out", str(out)])
    line = _one_line_refusal(result, 1, "internal error: ZeroDivisionError: a bug deep inside")
    assert str(out / "traceback.txt") in line
    assert "Traceback" in (out / "traceback.txt").read_text()
    run = json.loads((out / "run.json").read_text())
    assert (run["status"], run["exit_code"]) == ("error", 1)

    def refused(request: object) -> object:
        raise NullspaceBalanceError("the physics diverged and nothing was logged")

    monkeypatch.setattr(catalogue, "get_scenario", lambda name: Scenario("r", "r", 1.0, refused))
    result = runner.invoke(app, ["run", "r", "--out", str(out)])
    _one_line_refusal(result, 1, "run failed: the physics diverged")


def test_an_exception_outside_a_run_folder_goes_to_a_temporary_file(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from nullspace_balance.scenarios import catalogue

    def boom() -> object:
        raise KeyError("catalogue")

    monkeypatch.setattr(catalogue, "scenarios", boom)
    result = runner.invoke(app, ["list"])
    line = _one_line_refusal(result, 1, "internal error: KeyError")
    path = Path(line.rsplit("traceback: ", 1)[1].rstrip(")"))
    try:
        assert "KeyError" in path.read_text()
    finally:
        path.unlink()


def test_outputs_of_an_earlier_run_are_replaced_never_mixed(tmp_path: Path) -> None:
    out = tmp_path / "o"
    (out / "figures").mkdir(parents=True)
    (out / "figures" / "fig9_avoid.png").write_bytes(b"stale figure of another scenario")
    (out / "timeseries.2.csv").write_text("stale baseline log")
    (out / "notes.txt").write_text("the user's own file")
    (out / "old_extra.dat").write_text("listed by the earlier run")
    (out / "run.json").write_text(json.dumps({"files": ["old_extra.dat", "../escape.txt"]}))
    (tmp_path / "escape.txt").write_text("outside the folder: never touched")
    result = runner.invoke(
        app, ["run", "stabilize", "--duration", "0.3", "--seed", "4", "--out", str(out)]
    )
    assert result.exit_code == 0, _text(result)
    names = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert names == [
        "config.toml",
        "figures/fig5_tilt.png",
        "figures/fig6_tcp.png",
        "metrics.json",
        "notes.txt",
        "run.json",
        "timeseries.csv",
        "timing.json",
    ]
    assert (tmp_path / "escape.txt").exists()
    run = json.loads((out / "run.json").read_text())
    assert run["scenario"] == "stabilize" and run["seed"] == 4 and run["duration_s"] == 0.3
    assert run["status"] == "succeeded" and run["exit_code"] == 0
    assert all(isinstance(a, str) for a in run["command_line"])  # as typed: test_cli_signals
    assert len(run["config_sha256"]) == 64 and run["package_version"]
    assert run["started_utc"] <= run["ended_utc"]
    assert "notes.txt" not in run["files"] and "figures/fig5_tilt.png" in run["files"]
    import hashlib

    assert hashlib.sha256((out / "config.toml").read_bytes()).hexdigest() == run["config_sha256"]
    timing = json.loads((out / "timing.json").read_text())
    assert "real_time_factor" in timing and "wall_time_s" in timing
    assert "real_time_factor" not in json.loads((out / "metrics.json").read_text())


@pytest.mark.acceptance
def test_metrics_are_byte_identical_for_identical_seeded_runs(tmp_path: Path) -> None:
    outs = [tmp_path / "a", tmp_path / "b"]
    for out in outs:
        args = ["run", "stabilize", "--duration", "1.5", "--seed", "7", "--out", str(out)]
        result = runner.invoke(app, args)
        assert result.exit_code == 0, _text(result)
    a, b = ((o / "metrics.json").read_bytes() for o in outs)
    assert a == b
    assert b"settling_time_s" in a and b"control_step_us" not in a
    t_a, t_b = (json.loads((o / "timing.json").read_text()) for o in outs)
    assert t_a.keys() == t_b.keys() >= {"real_time_factor", "control_step_us_median"}


@pytest.mark.acceptance
@pytest.mark.parametrize(
    ("setting", "why"),
    [
        ("pendulum.initial_alpha_deg=30", "the rod fell"),  # once exit 0
        # once exit 0 (with an 84 m main-task error over 10 s)
        ("pendulum.locked=true", ""),
    ],
)
def test_a_run_that_fails_its_own_criterion_exits_3(tmp_path: Path, setting: str, why: str) -> None:
    out = tmp_path / "o"
    args = ["run", "stabilize", "--duration", "2", "--set", setting, "--out", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 3, _text(result)
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "failed_criterion" and run["exit_code"] == 3
    reasons = ("the rod fell", "supervisor stop: ", "main task lost: ")
    assert any(run["message"].startswith(r) for r in reasons) and why in run["message"]
    assert run["message"] in _text(result)
    assert (out / "metrics.json").is_file() and (out / "timeseries.csv").is_file()


@pytest.mark.parametrize(
    ("metrics", "verdict"),
    [
        ({"fell": False, "stop_reason": "none", "main_task_position_error_max_mm": 0.1}, None),
        ({"fell": True, "stop_reason": "pendulum_fallen"}, "the rod fell"),
        ({"fell": False, "stop_reason": "tilt_sensor_stale"}, "supervisor stop: tilt_sensor_stale"),
        ({"stop_reason": "none", "main_task_position_error_max_mm": 84e3}, "main task lost"),
        ({"stop_reason": "none", "main_task_position_error_max_mm": 9.9}, None),
        ({"stop_reason": "none", "main_task_orientation_error_max_deg": 2.0}, "main task lost"),
        ({"stop_reason": "none", "main_task_position_error_max_mm": float("nan")}, None),
        ({"cases": 8, "cases_passed": 8, "fell": True}, None),  # faults: each case's own check
        ({"cases": 8, "cases_passed": 7}, "1 of 8 fault cases"),
        ({"flange_drift_max_mm": 0.01}, None),  # hold: a measurement, no criterion
    ],
)
def test_the_criterion_of_exit_3(metrics: dict[str, object], verdict: str | None) -> None:
    from nullspace_balance.runs import failed_criterion

    why = failed_criterion(metrics)
    assert (why is None) == (verdict is None)
    assert verdict is None or verdict in str(why)


def test_the_runs_own_config_is_kept_even_inside_the_replaced_folder(tmp_path: Path) -> None:
    out = tmp_path / "o"
    out.mkdir()
    (out / "compensation.toml").write_text("[pendulum]\nmass_kg = 0.12\n")  # from `identify`
    (out / "config.toml").write_text("[pendulum]\nmass_kg = 0.13\n")  # an earlier run's
    args = ["run", "stabilize", "--duration", "0.3", "--config", str(out / "compensation.toml")]
    result = runner.invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 0, _text(result)
    assert (out / "compensation.toml").read_text() == "[pendulum]\nmass_kg = 0.12\n"
    assert "mass_kg = 0.12" in (out / "config.toml").read_text()  # this run's effective config


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "hold", "--duration", "abc", "--out", "x"], "Invalid value for '--duration'"),
        (["run", "hold", "--seed", "1.5", "--out", "x"], "Invalid value for '--seed'"),
        (["run"], "Missing argument"),
        (["frob"], "No such command 'frob'"),
        (["list", "--bogus"], "No such option: --bogus"),
        (["live", "--port", "http"], "Invalid value for '--port'"),
    ],
)
def test_usage_errors_are_one_line_and_exit_2(
    args: list[str], needle: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    from nullspace_balance.cli import main

    with pytest.raises(SystemExit) as caught:
        main([a.replace("x", str(tmp_path / "o")) if a == "x" else a for a in args])
    captured = capsys.readouterr()
    assert caught.value.code == 2
    lines = [ln for ln in (captured.out + captured.err).splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and lines[0].startswith("error: "), lines
    assert not (tmp_path / "o").exists()
