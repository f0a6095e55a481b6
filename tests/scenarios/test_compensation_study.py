"""Issue 5, the `compensation` study on the plant: eq. 7 lets the rod balance on a slower robot."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from nullspace_balance.cli import app
from nullspace_balance.config import load_config
from nullspace_balance.scenarios.compensation import COMPENSATION, run_study, study_metrics

pytestmark = pytest.mark.acceptance  # closed-loop runs in the simulator

REDUCED = [
    "identify.frequencies_hz=[0.5, 1.0, 2.0, 3.0]",
    "identify.amplitudes_m=[0.01]",
    "identify.cycles=1",
]


def test_compensation_balances_a_slower_robot() -> None:
    config = load_config(extra=COMPENSATION.config_defaults, overrides=REDUCED)
    assert not config.joint_control.velocity_feedforward  # the lagging joint loop is studied
    study = run_study(config, (8.0, 3.0), seed=3, duration_s=6.0, settling_limit_s=4.0)
    m = study_metrics(study)
    low_without = m["lowest_settling_bandwidth_hz_without_compensation"]
    low_with = m["lowest_settling_bandwidth_hz_with_compensation"]
    assert math.isfinite(low_with) and math.isfinite(low_without)
    assert low_with < low_without
    row_slow = m["per_bandwidth"]["bw_3_hz"]
    assert row_slow["settled_with"] and not row_slow["settled_without"]
    # the identified lag is larger on the slower robot, and eq. 7 removes at least half of it
    assert (
        row_slow["phase_lag_deg_1hz_without"]
        > m["per_bandwidth"]["bw_8_hz"]["phase_lag_deg_1hz_without"]
    )
    for f in ("1hz", "2hz"):
        assert (
            abs(row_slow[f"phase_lag_deg_{f}_with"]) <= 0.5 * row_slow[f"phase_lag_deg_{f}_without"]
        )


def test_cli_runs_the_study(tmp_path: Path) -> None:
    out = tmp_path / "comp"
    sets = [*REDUCED, "compensation.study_bandwidths_hz=[3.0]"]
    args = ["run", "compensation", "--out", str(out), "--duration", "3"]
    res = CliRunner().invoke(app, args + [x for s in sets for x in ("--set", s)])
    assert res.exit_code == 0, res.output
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stabilize_duration_s"] == 3.0
    assert set(metrics["per_bandwidth"]) == {"bw_3_hz"}
    assert (out / "figures" / "compensation_study.png").stat().st_size > 10_000
