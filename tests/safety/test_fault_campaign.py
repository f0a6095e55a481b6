"""The fault campaign: every DESIGN.md section 10 case it covers gets its reaction."""

from __future__ import annotations

from typing import Any

import pytest

from nullspace_balance.config import load_config
from nullspace_balance.scenarios.base import RunRequest
from nullspace_balance.scenarios.faults import FAULTS

pytestmark = pytest.mark.acceptance  # closed-loop runs in the simulator


@pytest.fixture(scope="module")
def metrics() -> dict[str, Any]:
    return dict(FAULTS.run(RunRequest(load_config(), seed=4, duration_s=4.0)).metrics)


def test_every_case_passes(metrics: dict[str, Any]) -> None:
    failed = [k for k, v in metrics.items() if k.startswith("case_") and not v["passed"]]
    assert not failed, failed
    assert metrics["cases_passed"] == metrics["cases"] == 8


def test_short_faults_are_ridden_through(metrics: dict[str, Any]) -> None:
    for name in (
        "tilt_nan_burst",
        "encoder_nan_burst",
        "torque_spike_with_touch",
        "commands_dropped_60ms",
    ):
        case = metrics[f"case_{name}"]
        assert case["stop_reason"] == "none" and not case["fell"], name
        assert case["injected_frames"] + case["dropped_commands"] > 0, name  # it did happen


def test_lost_or_frozen_tilt_sensor_stops_within_seven_cycles(metrics: dict[str, Any]) -> None:
    for name in ("tilt_sensor_lost", "tilt_sensor_frozen"):
        case = metrics[f"case_{name}"]
        assert case["stop_reason"] == "tilt_sensor_stale"
        assert 0.0 < case["stop_delay_s"] <= 7 * 0.006 + 1e-9
        assert case["arm_held_after_stop"]


def test_a_knocked_rod_is_not_chased(metrics: dict[str, Any]) -> None:
    case = metrics["case_rod_knocked_over"]
    assert case["fell"] and case["stop_reason"] == "pendulum_fallen"
    assert case["arm_held_after_stop"]
    assert case["max_joint_step_fraction_of_velocity_limit"] <= 1.0


def test_a_hard_push_is_a_reflex_stop_a_light_one_a_touch(metrics: dict[str, Any]) -> None:
    case = metrics["case_excessive_push_150N"]
    assert case["stop_reason"] == "excessive_force"
    assert 0.0 <= case["stop_delay_s"] <= 0.1
    # the 20 N push of `touch` (about 5 Nm on the joints) stays a touch: see the interaction tests
