"""Issue 8 item 3 in the closed loop, on the realistic default plant: the touch estimate quiet in
fast self motion, and without an identified model with the arm's link parameters 10 % off
(`--set plant.link_mass_error_percent=10`; acceptance: `tau_ext_rest_max_nm` <= 1.5,
`elbow_creep_baseline_m` <= 0.01, `yield_direction_cos` >= 0.9, the yield not halved).

Bounds sit near the measured figures (seed 0), which the comments give.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from nullspace_balance.config import EXACT_PLANT_OVERRIDES, load_config
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.devices.base import ScriptedDevice
from nullspace_balance.robot import SensorFrame
from nullspace_balance.scenarios.base import RunRequest
from nullspace_balance.scenarios.closed_loop import run_closed_loop
from nullspace_balance.scenarios.interaction import INTERACT, TOUCH
from nullspace_balance.sim.plant import SimulatedRobot

pytestmark = pytest.mark.acceptance

MASS_ERROR = "plant.link_mass_error_percent=10"


def _touch(overrides: list[str]) -> dict[str, Any]:
    request = RunRequest(load_config(overrides=overrides), 0, TOUCH.default_duration_s)
    return dict(TOUCH.run(request).metrics)


@pytest.fixture(scope="module")
def default_touch() -> dict[str, Any]:
    return _touch([])


def test_touch_rest_metrics_on_the_default_plant(default_touch: dict[str, Any]) -> None:
    m = default_touch
    assert m["tau_ext_rest_max_nm"] <= 0.2  # measured 0.099 Nm (raw, without the offset: 0.99)
    assert m["elbow_creep_baseline_m"] <= 0.006  # measured 3.4 mm (the nullspace settling home)
    assert m["elbow_creep_after_push_m"] <= 0.006  # measured 2.6 mm
    assert m["yield_direction_cos"] >= 0.9  # measured 0.975


def test_touch_with_10_percent_link_error_without_identification(
    default_touch: dict[str, Any],
) -> None:
    """Rest offset on (the default without an identified model) against off, same plant."""
    on = _touch([MASS_ERROR])
    off = _touch([MASS_ERROR, "interaction.touch_rest_offset=off"])
    assert off["tau_ext_rest_max_nm"] >= 1.2  # measured 1.65 Nm: the error is real
    assert on["tau_ext_rest_max_nm"] <= 0.3  # measured 0.105 Nm (issue: <= 1.5)
    assert on["elbow_creep_baseline_m"] <= 0.006  # measured 3.4 mm (issue: <= 0.01 m)
    assert on["elbow_creep_after_push_m"] <= 0.006  # measured 2.5 mm
    assert on["tau_ext_after_push_max_nm"] <= 0.8  # measured 0.49 Nm (off: 1.54), dead-band 1 Nm
    assert on["yield_direction_cos"] >= 0.9  # measured 0.979
    # not halved: measured 0.083 m against 0.089 m (default plant), 0.097 m (exact plant)
    assert on["elbow_yield_during_push_m"] >= 0.7 * default_touch["elbow_yield_during_push_m"]


def _interact(overrides: list[str], duration_s: float) -> dict[str, np.ndarray]:
    request = RunRequest(load_config(overrides=overrides), 0, duration_s)
    return dict(INTERACT.run(request).log.signals)


def test_interact_self_motion_reads_no_touch_exact_plant() -> None:
    """After the push, the avoidance swings joint 3 by ~110 deg in 1.5 s: nobody touches the arm.
    On the exact plant (the observer's own model), the torque quadrature of two period means read
    up to 3.39 Nm there (RMS 0.215 Nm); with the period mean as the exact integral 0.09 Nm (RMS
    0.024 Nm)."""
    log = _interact(list(EXACT_PLANT_OVERRIDES), INTERACT.min_duration_s)
    t = log["t_s"]
    window = (t >= 4.7) & (t < 7.0)
    q3 = log["q_rad"][window, 2]
    assert np.degrees(np.max(q3) - np.min(q3)) > 90.0  # the fast swing is in the window
    err = log["tau_ext_momentum_nm"][window] + log["tau_ext_true_nm"][window]
    assert np.max(np.abs(err)) <= 0.3
    assert np.sqrt(np.mean(err**2)) <= 0.05


def test_interact_self_motion_on_the_default_plant() -> None:
    """The realistic plant: no ringing in the swing (sample-to-sample change measured 0.11 Nm; the
    old quadrature 0.35 Nm on the same frames); the model error's slow drift along the swing
    (joint 2, measured 1.1 Nm) is relearned once the arm rests at the new pose (measured 0.07 Nm)."""
    log = _interact([], 9.0)
    t, est = log["t_s"], log["tau_ext_momentum_nm"]
    window = (t >= 4.7) & (t < 7.0)
    step = np.abs(np.diff(est[window], axis=0))
    assert np.max(step) <= 0.2
    rested = t >= 8.3
    assert np.max(np.abs(est[rested])) <= 0.25


def test_touch_loop_after_a_long_jog_needs_no_smoothing() -> None:
    """README's touch-loop note: after a long elbow jog (live mode; touch paused while jogging) a
    20 N push made the yield ring at the control rate through the estimate until the reflex stopped
    the arm. Same run, exact plant, `touch_smoothing_s = 0`: with the old torque quadrature the
    reflex stopped it (`excessive_force`, largest commanded joint step 0.0082 rad); with the period
    mean it yields 0.094 m, largest joint step 0.0031 rad (measured)."""
    config = load_config(overrides=[*EXACT_PLANT_OVERRIDES, "interaction.touch_smoothing_s=0"])
    jog_end_s, push_s = 6.0, 7.0

    def twist(t_s: float) -> np.ndarray:
        return np.array([0.0, 0.06 if 2.0 <= t_s < jog_end_s else 0.0, 0.0, 0.0, 0.0, 0.0])

    teach = ScriptedDevice("teach_device", twist, period_s=0.01, stop_s=jog_end_s)

    def stack(robot: SimulatedRobot, frame: SensorFrame) -> StackRequest:
        return StackRequest(teach_device=teach, touch=True, pause_touch_while_teaching=True)

    def events(t_s: float, robot: SimulatedRobot, controller: object) -> None:
        force = np.array([0.0, 20.0, 0.0]) if push_s <= t_s < push_s + 2.0 else np.zeros(3)
        robot.apply_force("push", robot.spec.push_body, force, robot.spec.push_point_m)

    result = run_closed_loop(RunRequest(config, 0, push_s + 2.0), stack=stack, events=events)
    log = result.log
    t, elbow = log["t_s"], log["p_world_elbow_m"]
    i_push = int(np.searchsorted(t, push_s))
    assert np.linalg.norm(elbow[i_push] - elbow[0]) > 0.12  # the jog: measured 0.167 m
    assert result.stop_reason == "none"
    assert np.linalg.norm(elbow[-1] - elbow[i_push]) >= 0.05  # measured 0.094 m
    assert np.max(np.abs(np.diff(log["q_cmd_rad"][i_push:], axis=0))) <= 0.005
