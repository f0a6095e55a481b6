"""The fault campaign: a handful of classes through the run executor keep every invariant at every
step and react as DESIGN.md section 10 asks; a case is reproducible from its seed."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from nullspace_balance.config import load_config
from nullspace_balance.executor import Task, run_tasks
from nullspace_balance.scenarios.base import RunRequest
from nullspace_balance.scenarios.faults import (
    CLASSES,
    FAULTS,
    fault_classes,
    run_fault_case,
    run_fault_task,
)

pytestmark = pytest.mark.acceptance  # closed-loop runs in the simulator

HANDFUL = (
    "tilt_sensor_lost",  # a stop within 7 cycles
    "control_step_overruns",  # ridden through
    "obstacle_jumps_at_arm",  # the collision invariant is live
    "rod_length_plus_30pct",  # the plant's rod is not the design
)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    out = tmp_path_factory.mktemp("faults")
    config = load_config(
        overrides=(
            f"faults.classes={json.dumps(list(HANDFUL))}",
            "faults.seeds=1",
            "faults.bisection_rounds=0",
            "faults.workers=2",
        )
    )
    result = FAULTS.run(RunRequest(config, seed=3, duration_s=3.5, out_dir=out))
    return dict(result.metrics), out


def test_the_campaign_has_at_least_20_classes() -> None:
    assert len({c.name for c in CLASSES}) == len(CLASSES) >= 20


def test_a_handful_of_classes_keep_every_invariant(campaign: tuple[dict[str, Any], Path]) -> None:
    metrics, out = campaign
    document = json.loads((out / "faults.json").read_text())
    cases = document["cases"]
    assert [(c["class"], c["seed"]) for c in cases] == [(name, 3) for name in HANDFUL]
    assert all(c["status"] == "ok" for c in cases), [c.get("error") for c in cases]
    assert [c["violations"] for c in cases] == [0] * len(HANDFUL)
    assert metrics["invariant_violations"] == 0
    assert metrics["cases_passed"] == metrics["cases"] == len(HANDFUL)
    by_class = {c["class"]: c for c in cases}
    lost = by_class["tilt_sensor_lost"]
    assert lost["outcome"] == "safe_stop" and lost["stop_reason"] == "tilt_sensor_stale"
    assert 0.0 < lost["stop_delay_s"] <= 7 * 0.006 + 1e-9
    assert by_class["control_step_overruns"]["delayed_commands"] > 0  # the fault did happen
    jump = by_class["obstacle_jumps_at_arm"]
    assert jump["outcome"] == "survived" and 0.0 < jump["min_obstacle_distance_m"] < 0.05
    for c in cases:  # every case's log is kept, one sample per control period
        log = (out / c["log"]).read_text().splitlines()
        assert len(log) - 1 == c["samples"] == round(3.5 / 0.006)
    assert "| obstacle_jumps_at_arm |" in (out / "faults.md").read_text()


def test_a_case_is_reproducible_from_its_task() -> None:
    task = Task(
        "faults",
        seed=2,
        duration_s=3.5,
        params=(("class", "encoder_noise_burst"), ("config", load_config().to_dict())),
    )
    first, second = run_tasks([task, task], run_fault_task, workers=2, progress=False)
    assert first.ok and second.ok
    assert first.metrics == second.metrics  # in two processes: nothing but the task decides
    assert first.metrics["injected_frames"] > 0


def test_a_knocked_rod_on_the_panda_rests_on_its_stops_without_diverging() -> None:
    """Without the hinge stops the falling rod reached 90 deg about one hinge (gimbal lock, only
    the rod's axial inertia on the other): MuJoCo diverged 0.38 s after the fall, 105 samples lost."""
    config = load_config(overrides=("robot.name=panda",))
    metrics = run_fault_case(config, fault_classes()["rod_knocked_over"], 0, 4.0)
    assert metrics["simulation_error"] is None
    assert metrics["stop_reason"] == "pendulum_fallen" and metrics["arm_held_after_stop"]
    assert metrics["violations"] == 0, metrics["invariants"]
