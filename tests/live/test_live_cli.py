"""`live` from the command line: the desktop viewer under a real X server (Xvfb) exits cleanly,
and the teach-device options refuse what cannot work in one line (exit 2)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from nullspace_balance.cli import app

runner = CliRunner()
SRC = Path(__file__).resolve().parents[2] / "src"


@pytest.mark.acceptance
def test_the_desktop_viewer_exits_cleanly_under_xvfb() -> None:
    """Three sessions of 3 s in MuJoCo's viewer on Xvfb: each prints its summary and exits 0 (it
    used to die after the summary: segmentation fault, or GLXBadDrawable on X_GLXSwapBuffers)."""
    xvfb_run = shutil.which("xvfb-run")
    if xvfb_run is None:
        if os.environ.get("CI"):
            pytest.fail("CI must have xvfb (.ci/run installs it)")
        pytest.skip("Xvfb not installed (apt-get install xvfb)")
    env = dict(os.environ, PYTHONPATH=f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    env.pop("MUJOCO_GL", None)  # the viewer is GLFW on the X server
    command = [xvfb_run, "-a", sys.executable, "-m", "nullspace_balance.cli", "live"]
    for _ in range(3):
        proc = subprocess.run(
            [*command, "--duration", "3"], env=env, capture_output=True, text=True, timeout=180
        )
        assert proc.returncode == 0, (proc.returncode, proc.stdout[-800:], proc.stderr[-800:])
        assert "live session" in proc.stdout and "control_steps" in proc.stdout
        assert "GLXBadDrawable" not in proc.stderr


def _fails(args: list[str], needle: str, env: dict[str, str] | None = None) -> None:
    result = runner.invoke(app, args, env=env)
    text = result.output  # stdout and stderr
    assert result.exit_code == 2, text
    assert needle in text
    assert len([line for line in text.splitlines() if line.strip()]) == 1, text


def test_a_missing_pyspacemouse_says_how_to_install_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pyspacemouse", None)  # import fails as if not installed
    _fails(
        ["live", "--no-viewer", "--device", "spacemouse", "--duration", "1"],
        "pip install 'nullspace_balance[spacemouse]'",
    )


def test_teach_device_options_are_checked() -> None:
    _fails(["live", "--device", "joystick", "--duration", "1"], "accepted: keyboard")
    _fails(["live", "--panel", "--device", "keyboard", "--duration", "1"], "one teach device")
    _fails(["live", "--no-viewer", "--device", "keyboard", "--duration", "1"], "needs the viewer")
