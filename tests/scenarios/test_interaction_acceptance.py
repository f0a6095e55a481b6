"""Acceptance of issue "Interactive nullspace subtasks" in the real simulator (default config)."""

from __future__ import annotations

from typing import Any

import pytest

from nullspace_balance.config import load_config
from nullspace_balance.scenarios.base import RunRequest, Scenario
from nullspace_balance.scenarios.interaction import AVOID, COMMAND, INTERACT, TOUCH
from nullspace_balance.scenarios.stabilize import STABILIZE

pytestmark = pytest.mark.acceptance  # closed-loop runs in the simulator


def _run(scenario: Scenario, seed: int = 0) -> dict[str, Any]:
    request = RunRequest(config=load_config(), seed=seed, duration_s=scenario.default_duration_s)
    return dict(scenario.run(request).metrics)


@pytest.fixture(scope="module")
def stabilize_baseline() -> dict[str, Any]:
    return _run(STABILIZE)


def _common(m: dict[str, Any]) -> None:
    assert not m["fell"]
    assert m["ee_height_drift_m"] <= 0.02
    assert m["ik_modes"]["hold"] == 0


def test_command_moves_the_elbow_without_disturbing_the_balance(
    stabilize_baseline: dict[str, Any],
) -> None:
    m = _run(COMMAND)
    _common(m)
    assert m["elbow_displacement_max_m"] >= 0.10
    base = stabilize_baseline
    assert m["main_task_position_error_max_mm"] <= base["main_task_position_error_max_mm"] + 1.0
    assert (
        m["main_task_orientation_error_max_deg"]
        <= base["main_task_orientation_error_max_deg"] + 0.2
    )
    assert m["tilt_rms_deg_during_interaction"] <= 1.5 * m["tilt_rms_deg_baseline"] + 0.05


def test_touch_yields_along_the_push() -> None:
    m = _run(TOUCH)
    _common(m)
    assert m["yield_direction_cos"] >= 0.7
    assert m["elbow_displacement_max_m"] >= 0.05
    assert m["tau_ext_error_rms_nm_momentum"] <= 0.5
    assert m["tau_ext_error_rms_nm_inverse_dynamics"] <= 0.5


def test_avoidance_keeps_the_obstacle_out() -> None:
    m = _run(AVOID)
    _common(m)
    assert m["min_obstacle_distance_without_subtask_m"] <= 0.0  # it would cut into the arm
    assert m["min_obstacle_distance_m"] >= 0.8 * m["influence_distance_m"]


def test_all_at_once_stays_up() -> None:
    m = _run(INTERACT)
    _common(m)
    # avoidance has priority: command and push fade out inside d0 (measured 0.76 d0)
    assert m["min_obstacle_distance_m"] >= 0.6 * m["influence_distance_m"]
    assert m["yield_direction_cos"] >= 0.5
