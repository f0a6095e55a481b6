"""`stabilize` (paper sec. 4.2, fig. 5-6) and `equilibrium` (r0 steps while balancing)."""

from __future__ import annotations

import numpy as np

from nullspace_balance.controller.loop import NullspaceBalanceController
from nullspace_balance.plots.balancing import tcp_trajectory_figure, tilt_figure
from nullspace_balance.scenarios.base import RunRequest, Scenario, ScenarioResult
from nullspace_balance.scenarios.closed_loop import balancing_metrics, run_closed_loop
from nullspace_balance.sim.plant import SimulatedRobot

EQUILIBRIUM_STEP_M = 0.1
EQUILIBRIUM_STEP_X_AT_S = 4.0
EQUILIBRIUM_STEP_Y_AT_S = 7.0


def run_stabilize(request: RunRequest) -> ScenarioResult:
    """Home pose, rod released at (initial_alpha_deg, initial_beta_deg)."""
    result = run_closed_loop(request)
    metrics = balancing_metrics(result, request.config.control.fall_threshold_deg)
    figures = {
        "fig5_tilt": tilt_figure(result.log, "Inclination angles during the stabilization"),
        "fig6_tcp": tcp_trajectory_figure(result.log, "TCP trajectory (horizontal projection)"),
    }
    return ScenarioResult(metrics=metrics, log=result.log, figures=figures)


def run_equilibrium(request: RunRequest) -> ScenarioResult:
    """r0 steps by 0.1 m in x at 4 s and in y at 7 s; the TCP follows while balancing."""
    start: dict[str, np.ndarray] = {}

    def events(t_s: float, robot: SimulatedRobot, controller: NullspaceBalanceController) -> None:
        if "r0" not in start:
            start["r0"] = controller.balance.r0_xy_m.copy()
        r0 = start["r0"].copy()
        if t_s >= EQUILIBRIUM_STEP_X_AT_S:
            r0[0] += EQUILIBRIUM_STEP_M
        if t_s >= EQUILIBRIUM_STEP_Y_AT_S:
            r0[1] += EQUILIBRIUM_STEP_M
        if not np.array_equal(r0, controller.balance.r0_xy_m):
            controller.balance.set_equilibrium(r0)

    result = run_closed_loop(request, events=events)
    metrics = balancing_metrics(result, request.config.control.fall_threshold_deg)
    log = result.log
    t = log["t_s"]
    final = log["p_world_flange_m"][-1, :2]
    metrics["final_tcp_error_from_r0_m"] = float(np.linalg.norm(final - log["r0_xy_m"][-1]))
    before = t < EQUILIBRIUM_STEP_X_AT_S
    metrics["tcp_max_excursion_before_steps_m"] = float(
        np.max(np.linalg.norm(log["p_world_flange_m"][before, :2] - log["r0_xy_m"][before], axis=1))
    )
    figures = {
        "fig5_tilt": tilt_figure(log, "Inclination angles, equilibrium steps at 4 s (x), 7 s (y)"),
        "fig6_tcp": tcp_trajectory_figure(log, "TCP follows the equilibrium position r0"),
    }
    return ScenarioResult(metrics=metrics, log=log, figures=figures)


STABILIZE = Scenario(
    name="stabilize",
    description="Balance the rod released at 5 deg from the home pose (paper fig. 5, 6).",
    default_duration_s=10.0,
    run=run_stabilize,
)

EQUILIBRIUM = Scenario(
    name="equilibrium",
    description="Equilibrium r0 steps 0.1 m in x at 4 s and in y at 7 s; the TCP follows.",
    default_duration_s=10.0,
    run=run_equilibrium,
)
