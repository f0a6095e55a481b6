"""The CLI contract of DESIGN.md section 4: list, run, outputs, exit code 2 on bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from nullspace_balance.cli import app

runner = CliRunner()


def test_help_and_list() -> None:
    assert runner.invoke(app, ["--help"]).exit_code == 0
    result = runner.invoke(app, ["list"])
    assert result.exit_code == 0
    assert "hold" in result.output


@pytest.mark.acceptance
def test_run_hold_writes_outputs(tmp_path: Path) -> None:
    out = tmp_path / "hold"
    result = runner.invoke(
        app, ["run", "hold", "--out", str(out), "--duration", "1", "--seed", "3"]
    )
    assert result.exit_code == 0, result.output
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["flange_drift_max_mm"] < 1.0
    assert metrics["joint_tracking_bandwidth_rad_s"] > 0
    assert (out / "figures" / "hold.png").stat().st_size > 1000
    assert (out / "timeseries.csv").read_text().startswith("t_s,")
    assert "pendulum" in (out / "config.toml").read_text()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "nosuch"], "unknown scenario 'nosuch'"),
        (["run", "hold", "--set", "pendulum.nosuch=1"], "pendulum.nosuch"),
        (["run", "hold", "--set", "pendulum.mass_kg=abc"], "pendulum.mass_kg"),
        (["run", "hold", "--set", "pendulum.mass_kg=nan"], "pendulum.mass_kg"),
        (["run", "hold", "--set", "pendulum.mass_kg=-0.1"], "pendulum.mass_kg"),
        (["run", "hold", "--duration", "-1"], "--duration"),
        (["run", "touch", "--duration", "2"], "touch needs at least 4.6 s"),
        # designs that cannot work are refused before the run, naming the fields
        (["run", "stabilize", "--set", "control.lqr_q_diag=[0, 0, 0, 0]"], "control.lqr_q_diag"),
        (["run", "stabilize", "--set", "ik.solver=osqp"], "ik.solver"),
        (
            [
                "run",
                "stabilize",
                "--set",
                "compensation.enabled=true",
                "--set",
                "compensation.omega_r_rad_s=5000",
            ],
            "compensation",
        ),
    ],
)
def test_bad_input_exits_2_and_touches_nothing(
    tmp_path: Path, args: list[str], needle: str
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    keep = out / "metrics.json"
    keep.write_text('{"earlier": 1}')
    result = runner.invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 2
    text = result.output + (result.stderr if result.stderr_bytes is not None else "")
    assert needle in text
    assert "Traceback" not in text
    assert keep.read_text() == '{"earlier": 1}'
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json"]


@pytest.mark.acceptance
def test_identify_writes_a_config_that_run_accepts(tmp_path: Path) -> None:
    out = tmp_path / "ident"
    sets = [
        "joint_control.velocity_feedforward=false",
        "joint_control.damping_ratio=0.7",
        "identify.frequencies_hz=[0.5, 1.0, 2.0, 3.0]",
        "identify.amplitudes_m=[0.01]",
        "identify.cycles=1",
        "identify.dynamics_base_frequency_hz=0.5",
        "identify.dynamics_candidates=2",
    ]
    result = runner.invoke(
        app, ["identify", "--out", str(out), *[a for s in sets for a in ("--set", s)]]
    )
    assert result.exit_code == 0, result.output
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["omega_r_rad_s"] > 0
    from nullspace_balance.config import load_config

    cfg = load_config(out / "identified.toml")
    assert cfg.compensation.enabled
    assert abs(cfg.compensation.omega_r_rad_s - metrics["omega_r_rad_s"]) < 1e-9
    assert not cfg.joint_control.velocity_feedforward  # identified on this joint loop


def test_identify_refuses_bad_input(tmp_path: Path) -> None:
    out = tmp_path / "ident"
    result = runner.invoke(app, ["identify", "--out", str(out), "--set", "identify.cycles=0"])
    assert result.exit_code == 2
    assert "identify.cycles" in result.output + (result.stderr or "")
    assert not out.exists()


def test_live_without_a_display_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    result = runner.invoke(app, ["live", "--duration", "1"])
    assert result.exit_code == 2
    assert "display" in result.output + (result.stderr or "")


def test_live_without_viewer_needs_the_panel() -> None:
    result = runner.invoke(app, ["live", "--no-viewer", "--duration", "1"])
    assert result.exit_code == 2
    assert "--panel" in result.output + (result.stderr or "")
