"""`run faults` refuses an unknown fault class before anything runs."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from nullspace_balance.cli import app


def test_an_unknown_fault_class_is_refused_before_the_run(tmp_path: Path) -> None:
    out = tmp_path / "f"
    result = CliRunner().invoke(
        app, ["run", "faults", "--out", str(out), "--set", 'faults.classes=["nosuch"]']
    )
    assert result.exit_code == 2
    assert "faults.classes: unknown class 'nosuch'" in result.output
    assert "tilt_sensor_lost" in result.output  # the accepted names
    assert not out.exists()
