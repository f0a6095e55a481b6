"""`[plant]` rod errors: the simulated rod differs from the design, the controller's model does not."""

from __future__ import annotations

import numpy as np
import pytest

from nullspace_balance.config import EXACT_PLANT_OVERRIDES, load_config
from nullspace_balance.model import names
from nullspace_balance.model.build import build_nominal_model
from nullspace_balance.robot import JointCommand
from nullspace_balance.sim.plant import SimulatedRobot, tilt_growth_rate_1_s


@pytest.mark.parametrize(("length_error_pct", "mass_error_pct"), [(30.0, 0.0), (-30.0, 30.0)])
def test_the_plant_rod_falls_at_its_own_pole_not_the_designs(
    length_error_pct: float, mass_error_pct: float
) -> None:
    config = load_config(
        overrides=[
            *EXACT_PLANT_OVERRIDES,
            "pendulum.initial_alpha_deg=5.0",
            f"plant.rod_length_error_percent={length_error_pct}",
            f"plant.rod_mass_error_percent={mass_error_pct}",
        ]
    )
    robot = SimulatedRobot(config, seed=0)
    length_m = 0.5 * (1 + length_error_pct / 100)
    mass_kg = 0.11 * (1 + mass_error_pct / 100)
    rod = robot.model.body(names.PENDULUM_BODY).id
    assert robot.model.body_mass[rod] == pytest.approx(mass_kg)
    assert robot.rod_length_m == pytest.approx(length_m)
    # the controller's (and the drive's) model keeps the design rod
    assert build_nominal_model(config).body_mass[rod] == pytest.approx(0.11)
    q_home = robot.truth().q_rad
    alpha0 = robot.truth().tilt_rad[0]
    t, alpha = [], []
    while robot.data.time < 0.3:
        robot.write(JointCommand(q_home))
        robot.wait_for_next_cycle()
        t.append(robot.truth().t_s)
        alpha.append(robot.truth().tilt_rad[0])
    grid = np.linspace(3.0, 8.0, 5001)
    ratio = np.array(alpha) / alpha0
    lam_fit = grid[
        int(np.argmin([np.sum((np.cosh(lam * np.array(t)) - ratio) ** 2) for lam in grid]))
    ]
    lam_plant = tilt_growth_rate_1_s(length_m, mass_kg, 9.81)
    lam_design = tilt_growth_rate_1_s(0.5, 0.11, 9.81)
    assert abs(lam_plant - lam_design) > 0.1 * lam_design  # the test can tell them apart
    assert abs(lam_fit - lam_plant) < 0.03 * lam_plant
