"""`robot.name` selects a spec folder; anything else is refused naming the accepted robots."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from nullspace_balance.cli import app
from nullspace_balance.config import load_config
from nullspace_balance.errors import ConfigError
from nullspace_balance.model.spec import available_robots, load_robot_spec


def test_shipped_robots() -> None:
    assert available_robots() == ("iiwa14", "panda")
    for name in available_robots():
        spec = load_robot_spec(name)
        assert spec.n_joints == 7 and spec.name == name
        assert load_config(overrides=[f"robot.name={name}"]).robot.name == name


@pytest.mark.parametrize("name", ["ur5", "IIWA14", ""])
def test_unknown_robot_is_refused_with_the_accepted_names(name: str, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"^robot.name: unknown robot .*accepted: iiwa14, panda$"):
        load_config(overrides=[f'robot.name="{name}"'])
    out = tmp_path / "run"
    result = CliRunner().invoke(
        app, ["run", "stabilize", "--out", str(out), "--set", f'robot.name="{name}"']
    )
    assert result.exit_code == 2
    assert "accepted: iiwa14, panda" in result.output
    assert not out.exists()


def test_per_joint_lists_must_match_the_robot() -> None:
    with pytest.raises(ConfigError, match=r"nominal_model\.link_mass_kg: 7 entries required"):
        load_config(overrides=["nominal_model.link_mass_kg=[1.0, 2.0]"])
