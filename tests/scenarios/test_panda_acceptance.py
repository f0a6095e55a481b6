"""Issue 9 acceptance on the Franka Emika Panda: stabilize, command, touch and avoid meet the iiwa's
thresholds (tests/scenarios/test_*_acceptance.py), in runs shortened to what each metric needs."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.scenarios.arm_plane import arm_plane
from nullspace_balance.scenarios.base import RunRequest, Scenario
from nullspace_balance.scenarios.interaction import AVOID, COMMAND, TOUCH
from nullspace_balance.scenarios.stabilize import STABILIZE

PANDA = ["robot.name=panda"]


def _run(scenario: Scenario, duration_s: float, seed: int = 0) -> dict[str, Any]:
    config = load_config(overrides=PANDA)
    return dict(scenario.run(RunRequest(config=config, seed=seed, duration_s=duration_s)).metrics)


def _common(m: dict[str, Any]) -> None:
    assert not m["fell"]
    assert m["ee_height_drift_m"] <= 0.02
    assert m["ik_modes"]["hold"] == 0


def test_the_arm_plane_is_the_world_for_the_iiwa_and_tilted_for_the_panda() -> None:
    """The iiwa's scripts stay in world axes (exactly); the Panda's home tilts its arm's plane."""
    iiwa = arm_plane(load_config())
    np.testing.assert_array_equal(iiwa.R_world_plane, np.eye(3))
    panda = arm_plane(load_config(overrides=PANDA))
    R = panda.R_world_plane
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert abs(R[2, 0]) < 1e-12  # first axis horizontal
    assert panda.normal_world[2] > 0.5  # the Panda's plane leans: its normal points up


@pytest.mark.acceptance
def test_panda_stabilize() -> None:
    m = _run(STABILIZE, 7.0)  # the last 5 s start after the settling
    _common(m)
    # measured (seeds 0-5, 10 s): settling 0.91-0.94 s, tilt RMS 0.038-0.059 deg, TCP 0.073-0.075 m,
    # orientation error 0.178-0.185 deg (the iiwa: 0.177-0.181 deg)
    assert m["settling_time_s"] <= 2.5
    assert m["tilt_rms_deg_last_5s"] <= 0.15
    assert m["tcp_max_excursion_m"] <= 0.15
    assert m["main_task_orientation_error_max_deg"] <= 0.2


@pytest.mark.acceptance
def test_panda_command_moves_the_elbow() -> None:
    m = _run(COMMAND, 4.5)  # the first leg: 0.15 m out along the plane normal by 4 s
    _common(m)
    assert m["elbow_displacement_max_m"] >= 0.10  # measured 0.133 m (11 s run; the iiwa 0.116 m)
    assert (
        m["main_task_position_error_max_mm"] <= m["baseline_main_task_position_error_max_mm"] + 1.0
    )
    assert (
        m["main_task_orientation_error_max_deg"]
        <= m["baseline_main_task_orientation_error_max_deg"] + 0.2
    )
    assert m["tilt_rms_deg_during_interaction"] <= 1.5 * m["tilt_rms_deg_baseline"] + 0.05


@pytest.mark.acceptance
def test_panda_touch_yields_along_the_push() -> None:
    m = _run(TOUCH, TOUCH.min_duration_s)
    _common(m)
    assert m["yield_direction_cos"] >= 0.7  # measured 0.85 (the iiwa 0.96)
    assert m["elbow_displacement_max_m"] >= 0.05  # measured 0.23 m
    assert m["tau_ext_error_rms_nm_momentum"] <= 0.5  # measured 0.32 Nm, realistic plant
    assert m["tau_ext_error_rms_nm_inverse_dynamics"] <= 0.5


@pytest.mark.acceptance
def test_panda_avoidance_keeps_the_obstacle_out() -> None:
    m = _run(AVOID, AVOID.min_duration_s)  # the sphere has stopped at its closest
    _common(m)
    assert m["min_obstacle_distance_without_subtask_m"] <= 0.0  # measured -0.035 m
    assert m["min_obstacle_distance_m"] >= 0.8 * m["influence_distance_m"]  # measured 0.139 m
