"""Configuration: shipped defaults, overrides, and every refusal names the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from nullspace_balance.config import default_config_dict, load_config
from nullspace_balance.errors import ConfigError


def test_required_keys_and_defaults() -> None:
    c = load_config()
    assert c.pendulum.length_m == 0.5
    assert c.pendulum.mass_kg == 0.11
    assert c.pendulum.initial_alpha_deg == 5.0
    assert c.pendulum.initial_beta_deg == 0.0
    assert c.control.sample_time_s == 0.006
    assert c.sim.timestep_s == 0.001
    assert c.sensors.tilt_noise_deg >= 0.0
    assert c.sensors.tilt_offset_deg == 0.0
    assert c.physics_steps_per_control_step == 6
    assert set(default_config_dict()) == set(c.to_dict())


def test_layers_file_then_set(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[pendulum]\nlength_m = 0.8\nmass_kg = 0.2\n")
    c = load_config(f, ["pendulum.mass_kg=0.3", "ik.solver=quadprog"])
    assert (c.pendulum.length_m, c.pendulum.mass_kg, c.ik.solver) == (0.8, 0.3, "quadprog")


@pytest.mark.parametrize(
    ("override", "needle"),
    [
        (["pendulum.mass_kg=-1"], "pendulum.mass_kg"),
        (["pendulum.mass_kg=nan"], "pendulum.mass_kg"),
        (["pendulum.length_m=inf"], "pendulum.length_m"),
        (["pendulum.mass_kg=heavy"], "pendulum.mass_kg"),
        (["pendulum.colour=1"], "accepted: initial_alpha_deg"),
        (["nosuch.key=1"], "accepted: compensation, control"),
        (["pendulum.locked=maybe"], "pendulum.locked"),
        (["ik.solver=cvxpy"], "'daqp'"),
        (["control.sample_time_s=0.0065"], "whole multiple"),
        (["control.lqr_q_diag=[1.0, 2.0]"], "control.lqr_q_diag"),
        (["justtext"], "section.key=value"),
    ],
)
def test_refusals_name_the_field(override: list[str], needle: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(overrides=override)
    assert needle in str(info.value)
    assert "\n" not in str(info.value)


def test_refuses_unknown_key_in_file(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[sensors]\ntilt_noise = 0.1\n")
    with pytest.raises(ConfigError, match=r"sensors\.tilt_noise"):
        load_config(f)
    with pytest.raises(ConfigError, match="not a file"):
        load_config(tmp_path / "missing.toml")
