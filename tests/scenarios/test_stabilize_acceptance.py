"""Acceptance of issue "Balancing" in the real simulator: seeds, rods, sensor offset, r0 steps."""

from __future__ import annotations

import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.scenarios.base import RunRequest
from nullspace_balance.scenarios.closed_loop import balancing_metrics, run_closed_loop
from nullspace_balance.scenarios.stabilize import EQUILIBRIUM, STABILIZE

pytestmark = pytest.mark.acceptance  # closed-loop runs in the simulator


@pytest.mark.parametrize("seed", range(20))
def test_default_configuration_twenty_seeds(seed: int) -> None:
    config = load_config()
    metrics = STABILIZE.run(RunRequest(config=config, seed=seed, duration_s=10.0)).metrics
    # wave-1 thresholds: settle <= 2.5 s, tilt RMS <= 0.15 deg, TCP <= 0.15 m, orientation <= 0.2
    # deg; guarded here near the README's 20-seed figures on the realistic plant (settle 0.89-0.96
    # s, tilt RMS 0.038-0.050 deg, TCP 0.072-0.075 m, position 1.42-1.60 mm, orientation
    # 0.173-0.187 deg)
    assert not metrics["fell"]
    assert metrics["settling_time_s"] <= 1.2
    assert metrics["tilt_rms_deg_last_5s"] <= 0.065
    assert metrics["tcp_max_excursion_m"] <= 0.09
    assert metrics["main_task_position_error_max_mm"] <= 2.0
    assert metrics["main_task_orientation_error_max_deg"] <= 0.2
    assert metrics["ik_modes"]["hold"] == 0 and metrics["ik_modes"]["soft"] == 0


@pytest.mark.parametrize(
    ("length_m", "mass_kg"), [(0.3, 0.05), (0.3, 0.5), (1.2, 0.05), (1.2, 0.5), (0.8, 0.2)]
)
def test_any_rod_in_range_is_stabilised_without_tuning(length_m: float, mass_kg: float) -> None:
    config = load_config(overrides=[f"pendulum.length_m={length_m}", f"pendulum.mass_kg={mass_kg}"])
    metrics = STABILIZE.run(RunRequest(config=config, seed=1, duration_s=12.0)).metrics
    assert not metrics["fell"]
    assert metrics["settling_time_s"] < 11.0  # settled, and stays settled to the end
    assert metrics["tilt_rms_deg_last_5s"] <= 0.3


def test_constant_tilt_offset_gives_bounded_tcp_drift() -> None:
    """Paper fig. 6: with an offset the TCP deviation is bounded but not brought to zero."""
    config = load_config(overrides=["sensors.tilt_offset_deg=0.5"])
    result = run_closed_loop(RunRequest(config=config, seed=2, duration_s=20.0))
    metrics = balancing_metrics(result, config.control.fall_threshold_deg)
    assert not metrics["fell"]
    log = result.log
    t = log["t_s"]
    dev = log["p_world_flange_m"][:, :2] - log["r0_xy_m"]
    late = np.linalg.norm(dev[t > 10.0], axis=1)
    assert late.max() < 0.2  # bounded
    # not brought to zero: a steady offset remains ...
    mean_a = dev[(t > 10.0) & (t <= 15.0)].mean(axis=0)
    mean_b = dev[t > 15.0].mean(axis=0)
    assert np.linalg.norm(mean_b) > 0.005
    # ... and it has stopped growing
    assert np.linalg.norm(mean_b - mean_a) < 0.01


def test_equilibrium_steps_are_followed() -> None:
    config = load_config()
    result = EQUILIBRIUM.run(RunRequest(config=config, seed=0, duration_s=10.0))
    m = result.metrics
    assert not m["fell"]
    assert m["final_tcp_error_from_r0_m"] < 0.02
    r0 = result.log["r0_xy_m"]
    np.testing.assert_allclose(r0[-1] - r0[0], [0.1, 0.1], atol=1e-12)
