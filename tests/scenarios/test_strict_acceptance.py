"""`ik.priorities = "strict"` passes the weighted stack's acceptance (test_interaction_acceptance)
in `command`, `touch` and `avoid`, in shortened runs that still contain each scenario's event."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.scenarios.base import RunRequest, Scenario
from nullspace_balance.scenarios.interaction import (
    AVOID,
    COMMAND,
    TOUCH,
    InteractionPlan,
    run_plan,
)

pytestmark = pytest.mark.acceptance  # closed-loop runs in the simulator


def _run(scenario: Scenario, duration_s: float) -> dict[str, Any]:
    config = load_config(overrides=("ik.priorities=strict",))
    return dict(scenario.run(RunRequest(config=config, seed=0, duration_s=duration_s)).metrics)


def _common(m: dict[str, Any]) -> None:
    assert not m["fell"]
    assert m["ee_height_drift_m"] <= 0.02
    assert m["ik_modes"]["hold"] == 0


def test_strict_command_moves_the_elbow_without_disturbing_the_balance() -> None:
    m = _run(COMMAND, 4.5)  # the first leg: 0.15 m out from 2 s to 4 s
    _common(m)
    assert m["elbow_displacement_max_m"] >= 0.10
    # against the same-seed run without the device (the weighted test compares with stabilize,
    # which is that run)
    assert (
        m["main_task_position_error_max_mm"] <= m["baseline_main_task_position_error_max_mm"] + 1.0
    )
    assert (
        m["main_task_orientation_error_max_deg"]
        <= m["baseline_main_task_orientation_error_max_deg"] + 0.2
    )
    assert m["tilt_rms_deg_during_interaction"] <= 1.5 * m["tilt_rms_deg_baseline"] + 0.05


def test_strict_touch_yields_along_the_push() -> None:
    m = _run(TOUCH, 5.0)  # push from 2.5 s to 4.5 s
    _common(m)
    assert m["yield_direction_cos"] >= 0.7
    assert m["elbow_displacement_max_m"] >= 0.05
    assert m["tau_ext_error_rms_nm_momentum"] <= 0.5
    assert m["tau_ext_error_rms_nm_inverse_dynamics"] <= 0.5


def test_strict_avoidance_keeps_the_obstacle_out() -> None:
    m = _run(AVOID, 7.5)  # the sphere arrives at 7 s
    _common(m)
    assert m["min_obstacle_distance_without_subtask_m"] <= 0.0  # it would cut into the arm
    assert m["min_obstacle_distance_m"] >= 0.8 * m["influence_distance_m"]


def test_a_heavy_minimum_norm_row_degrades_the_avoidance_only_when_weighted() -> None:
    """interaction.minimum_norm_weight = 30 (default 0.1): in the weighted stack (eq. 20) the
    regularisation fights the avoidance and the sphere cuts into the arm; with strict levels the
    avoidance (level 1) keeps its optimum and the clearance of the default weight."""
    clearance = {}
    for priorities in ("weighted", "strict"):
        config = load_config(
            overrides=(f"ik.priorities={priorities}", "interaction.minimum_norm_weight=30.0")
        )
        request = RunRequest(config=config, seed=0, duration_s=7.5)
        run = run_plan(request, InteractionPlan(avoid_obstacle_moves=True, avoid_subtask=True))
        clearance[priorities] = float(np.min(run.log["obstacle_distance_m"]))
    d0 = load_config().interaction.avoidance_influence_m
    assert clearance["weighted"] <= 0.0  # measured -0.048 m: no better than without the subtask
    assert clearance["strict"] >= 0.8 * d0  # measured 0.137 m, as with the default weight
