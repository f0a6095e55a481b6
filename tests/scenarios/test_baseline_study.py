"""The eq. 11 baseline in the closed loop: it balances in the nominal case; at the joint limit with
a fast main task it clips and loses the main task, where the QP keeps it (scenario `baseline`)."""

from __future__ import annotations

from typing import Any

import pytest

from nullspace_balance.config import load_config
from nullspace_balance.scenarios.base import RunRequest
from nullspace_balance.scenarios.baseline import BASELINE
from nullspace_balance.scenarios.stabilize import STABILIZE

pytestmark = pytest.mark.acceptance  # closed-loop runs in the simulator


def test_pseudoinverse_balances_in_the_nominal_case() -> None:
    """`stabilize` (5 deg from home, no bound active): eq. 11 balances like the QP."""
    runs = {}
    for method in ("qp", "pseudoinverse"):
        config = load_config(overrides=(f"ik.method={method}",))
        runs[method] = STABILIZE.run(RunRequest(config=config, seed=0, duration_s=3.0)).metrics
    qp, pinv = runs["qp"], runs["pseudoinverse"]
    assert not pinv["fell"]
    assert pinv["ik_modes"] == {"hard": pinv["ik_modes"]["hard"], "soft": 0, "hold": 0}  # no clip
    assert pinv["settling_time_s"] <= qp["settling_time_s"] + 0.2
    assert pinv["main_task_position_error_max_mm"] <= qp["main_task_position_error_max_mm"] + 0.5
    assert (
        pinv["main_task_orientation_error_max_deg"]
        <= qp["main_task_orientation_error_max_deg"] + 0.1
    )


@pytest.fixture(scope="module")
def study() -> dict[str, Any]:
    config = load_config(extra=BASELINE.config_defaults)
    return dict(BASELINE.run(RunRequest(config=config, seed=0, duration_s=3.0)).metrics)


def test_the_qp_keeps_the_main_task_at_the_joint_limit(study: dict[str, Any]) -> None:
    qp = study["qp"]
    assert not qp["fell"] and not study["fell"]
    assert qp["commanded_steps_at_soft_limit"] >= 50  # it reached the limit and stayed there
    assert qp["clipped_steps"] == 0
    assert qp["steps_beyond_hard_limit"] == 0
    assert qp["ik_modes"]["hold"] == 0
    assert qp["ik_main_task_residual_max"] <= 1e-9  # the equality held in every HARD step


def test_the_pseudoinverse_clips_and_loses_the_main_task(study: dict[str, Any]) -> None:
    qp, pinv = study["qp"], study["pseudoinverse"]
    assert pinv["clipped_steps"] >= 20
    assert pinv["clipped_steps_at_joint_limit"] >= 1
    assert pinv["ik_main_task_residual_max"] >= 1e-3  # [m or rad] per step, after the clip
    assert pinv["main_task_position_error_max_mm"] >= 2.0 * qp["main_task_position_error_max_mm"]
    assert pinv["steps_beyond_hard_limit"] == 0  # the clip keeps the command inside the limits


def test_the_qp_holds_what_the_pseudoinverse_loses(study: dict[str, Any]) -> None:
    """The free flange height: the QP's nullspace step is optimal for the height hold, eq. 11's
    projected step is not (the mechanism of its failure here, also without the turn)."""
    qp, pinv = study["qp"], study["pseudoinverse"]
    control = study["pseudoinverse_without_turn"]
    assert qp["flange_height_drift_max_m"] <= 0.01
    assert pinv["flange_height_drift_max_m"] >= 3.0 * qp["flange_height_drift_max_m"]
    assert control["clipped_steps"] >= 20  # the device still: eq. 11 clips all the same
