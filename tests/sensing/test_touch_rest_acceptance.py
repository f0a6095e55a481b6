"""Issue 8 item 3 in the closed loop: the touch estimate quiet in fast self motion, and without an
identified model with the arm's links 10 % off (acceptance: `tau_ext_rest_max_nm` <= 1.5,
`elbow_creep_baseline_m` <= 0.01, `yield_direction_cos` >= 0.9, the yield not halved).

Until `[plant] link_mass_error_percent` is wired into the simulator, the 10 % error is emulated: the
plant's link masses and inertias are scaled after construction (the controller keeps the published
model). Bounds sit near the measured figures (seed 0), which the comments give.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import mujoco
import numpy as np
import pytest

import nullspace_balance.scenarios.closed_loop as closed_loop
from nullspace_balance.config import Config, load_config
from nullspace_balance.model.build import robot_spec
from nullspace_balance.scenarios.base import RunRequest, ScenarioResult
from nullspace_balance.scenarios.interaction import INTERACT, TOUCH
from nullspace_balance.sim.plant import SimulatedRobot

pytestmark = pytest.mark.acceptance

MASS_ERROR = 0.10


class HeavierRobot(SimulatedRobot):
    """The simulated arm with every link's mass and inertia x (1 + MASS_ERROR)."""

    def __init__(self, config: Config, seed: int = 0) -> None:
        super().__init__(config, seed=seed)
        for link in robot_spec(config).links:
            body = self.model.body(link).id
            self.model.body_mass[body] *= 1.0 + MASS_ERROR
            self.model.body_inertia[body] *= 1.0 + MASS_ERROR
        mujoco.mj_setConst(self.model, self.data)
        self.reset()


@pytest.fixture
def heavier_plant(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    monkeypatch.setattr(closed_loop, "SimulatedRobot", HeavierRobot)
    yield


def _touch(overrides: list[str]) -> dict[str, Any]:
    request = RunRequest(load_config(overrides=overrides), 0, TOUCH.default_duration_s)
    return dict(TOUCH.run(request).metrics)


@pytest.fixture(scope="module")
def exact_touch() -> dict[str, Any]:
    return _touch([])


def test_touch_exact_model_rest_metrics(exact_touch: dict[str, Any]) -> None:
    m = exact_touch
    assert m["tau_ext_rest_max_nm"] <= 0.2  # measured 0.096 Nm (noise and the rod's balancing)
    assert m["elbow_creep_baseline_m"] <= 0.006  # measured 3.5 mm (the nullspace settling home)
    assert m["elbow_creep_after_push_m"] <= 0.006  # measured 2.6 mm
    assert m["yield_direction_cos"] >= 0.9  # measured 0.964


def test_touch_with_10_percent_mass_error_without_identification(
    heavier_plant: None, exact_touch: dict[str, Any]
) -> None:
    """Rest offset on (the default without an identified model) against off, same plant."""
    on = _touch([])
    off = _touch(["interaction.touch_rest_offset=off"])
    assert off["tau_ext_rest_max_nm"] >= 3.0  # measured 3.92 Nm: the error is real
    assert off["elbow_creep_after_push_m"] >= 0.05  # measured 0.135 m: a phantom touch
    assert on["tau_ext_rest_max_nm"] <= 0.5  # measured 0.28 Nm (issue: <= 1.5)
    assert on["elbow_creep_baseline_m"] <= 0.006  # measured 3.3 mm (issue: <= 0.01 m)
    assert on["elbow_creep_after_push_m"] <= 0.006  # measured 2.5 mm
    assert on["tau_ext_after_push_max_nm"] <= 0.8  # measured 0.55 Nm, below the 1 Nm dead-band
    assert on["yield_direction_cos"] >= 0.9  # measured 0.979
    # not halved: measured 0.074 m against 0.097 m with the exact model
    assert on["elbow_yield_during_push_m"] >= 0.6 * exact_touch["elbow_yield_during_push_m"]


def test_interact_self_motion_reads_no_touch() -> None:
    """After the push, the avoidance swings joint 3 by ~110 deg in 1.5 s: nobody touches the arm.
    The observer read up to 3.39 Nm there (RMS 0.215 Nm) with the torque quadrature of two period
    means; with the period mean as the exact integral, measured 0.09 Nm (RMS 0.022 Nm)."""
    request = RunRequest(load_config(), 0, INTERACT.min_duration_s)
    result: ScenarioResult = INTERACT.run(request)
    log = result.log
    t = log["t_s"]
    window = (t >= 4.7) & (t < 7.0)
    q3 = log["q_rad"][window, 2]
    assert np.degrees(np.max(q3) - np.min(q3)) > 90.0  # the fast swing is in the window
    err = log["tau_ext_momentum_nm"][window] + log["tau_ext_true_nm"][window]
    assert np.max(np.abs(err)) <= 0.3
    assert np.sqrt(np.mean(err**2)) <= 0.05
