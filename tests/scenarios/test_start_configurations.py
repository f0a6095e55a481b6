"""Any mount, any start (issue Realism item 4): the flange's yaw is whatever the start gives."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from typer.testing import CliRunner

from nullspace_balance.cli import app
from nullspace_balance.config import load_config
from nullspace_balance.errors import ConfigError
from nullspace_balance.model.build import (
    START_LIMIT_MARGIN_RAD,
    ModelIndex,
    build_model,
    check_start_configuration,
)
from nullspace_balance.scenarios.base import RunRequest
from nullspace_balance.scenarios.stabilize import STABILIZE


def _random_upright_starts(count: int, seed: int) -> list[list[float]]:
    """Joint 1 and joint 7 anywhere (inside the margin), the others near home, kept when the
    flange is within 10 deg of upright (rejection sampling)."""
    config = load_config()
    model = build_model(config)
    ix = ModelIndex.of(model)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    home = np.array([0.0, 0.3, 0.0, -0.9, 0.0, -1.2, 0.0])
    lo, hi = ix.q_min_rad + START_LIMIT_MARGIN_RAD, ix.q_max_rad - START_LIMIT_MARGIN_RAD
    starts: list[list[float]] = []
    while len(starts) < count:
        q = home + rng.uniform(-0.15, 0.15, 7)
        q[0] = rng.uniform(lo[0], hi[0])
        q[6] = rng.uniform(lo[6], hi[6])
        data.qpos[ix.arm_qpos] = q
        mujoco.mj_kinematics(model, data)
        if data.site_xmat[ix.flange_site].reshape(3, 3)[2, 2] >= np.cos(np.radians(10.0)):
            starts.append([float(v) for v in q])
    return starts


@pytest.mark.acceptance
@pytest.mark.parametrize("q", _random_upright_starts(20, seed=3))
def test_random_start_configurations_balance(q: list[float]) -> None:
    config = load_config(overrides=[f"robot.initial_q_rad={q}"])
    metrics = STABILIZE.run(RunRequest(config=config, seed=0, duration_s=3.0)).metrics
    assert not metrics["fell"]
    assert metrics["settling_time_s"] <= 2.0
    assert metrics["main_task_position_error_max_mm"] <= 3.0
    assert metrics["stop_reason"] == "none"


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("[0.0, 0.3, 0.0]", "7 entries required"),
        ("[0.0, 1.2, 0.0, -0.9, 0.0, -1.2, 0.0]", "away from upright"),
        ("[0.0, 0.3, 0.0, -0.9, 0.0, -1.2, 3.0]", "inside their limits"),
        ("[0.0, 0.3, 0.0, -0.9, 0.0, -1.2, nan]", "robot.initial_q_rad"),
    ],
)
def test_invalid_start_is_refused_with_exit_2(value: str, message: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "run"
    result = CliRunner().invoke(
        app, ["run", "stabilize", "--out", str(out), "--set", f"robot.initial_q_rad={value}"]
    )
    assert result.exit_code == 2, result.output
    assert message in result.output.replace("\n", " ")
    assert not out.exists()


def test_home_is_an_accepted_start() -> None:
    check_start_configuration(
        load_config(overrides=["robot.initial_q_rad=[0, 0.3, 0, -0.9, 0, -1.2, 0]"])
    )
    with pytest.raises(ConfigError, match="upright"):
        check_start_configuration(
            load_config(overrides=["robot.initial_q_rad=[0, 0.3, 0, -0.9, 0, 0.3, 0]"])
        )
