"""`hold`: the arm holds `home` with the rod locked upright; flange drift and joint bandwidth."""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.optimize import least_squares

from nullspace_balance.log import TimeSeries
from nullspace_balance.plots.hold import hold_figure
from nullspace_balance.robot import JointCommand
from nullspace_balance.scenarios.base import RunRequest, Scenario, ScenarioResult
from nullspace_balance.sim.plant import SimulatedRobot

STEP_SIZE_RAD = 0.005
STEP_RESPONSE_WINDOW_S = 0.5


def second_order_step(t_s: np.ndarray, omega_n: float, zeta: float) -> np.ndarray:
    """Unit step response of omega_n^2 / (s^2 + 2 zeta omega_n s + omega_n^2)."""
    from scipy import signal

    system = signal.lti([omega_n**2], [1.0, 2.0 * zeta * omega_n, omega_n**2])
    _, y = signal.step(system, T=t_s)
    return np.asarray(y)


def fit_step_bandwidth(t_s: np.ndarray, y_normalised: np.ndarray) -> tuple[float, float, float]:
    """Fit a 2nd-order model to a normalised step response; return (-3 dB bandwidth [rad/s],
    omega_n [rad/s], zeta)."""

    def residual(p: np.ndarray) -> np.ndarray:
        return second_order_step(t_s, p[0], p[1]) - y_normalised

    # initial guess from the 63 % rise time
    idx = int(np.argmax(y_normalised >= 0.63)) or 1
    omega0 = 2.0 / max(t_s[idx], 1e-3)
    fit = least_squares(residual, x0=[omega0, 1.0], bounds=([1e-2, 0.05], [1e4, 5.0]))
    wn, zeta = float(fit.x[0]), float(fit.x[1])
    z2 = zeta * zeta
    bw = wn * math.sqrt(1.0 - 2.0 * z2 + math.sqrt(4.0 * z2 * z2 - 4.0 * z2 + 2.0))
    return bw, wn, zeta


def run_hold(request: RunRequest) -> ScenarioResult:
    """Hold `home` for the duration, then measure a small joint step response."""
    config = request.config
    robot = SimulatedRobot(config, seed=request.seed)
    q_home = robot.truth().q_rad
    p0 = robot.truth().p_world_flange_m
    log = request.new_log()  # streamed to the run folder when run from the CLI
    n_cycles = round(request.duration_s / config.control.sample_time_s)
    wall0 = time.perf_counter()
    for _ in range(n_cycles):
        frame = robot.read()
        robot.write(JointCommand(q_home))
        robot.wait_for_next_cycle()
        truth = robot.truth()
        log.append(
            t_s=truth.t_s,
            q_rad=frame.q_rad,
            flange_drift_mm=1e3 * np.linalg.norm(truth.p_world_flange_m - p0),
            p_world_flange_m=truth.p_world_flange_m,
        )
    wall = time.perf_counter() - wall0
    # step response of every joint at once, sampled at the physics rate from the encoders' truth
    q_step = q_home + STEP_SIZE_RAD
    robot.set_joint_setpoint(q_step)
    n_steps = round(STEP_RESPONSE_WINDOW_S / config.sim.timestep_s)
    t = np.arange(1, n_steps + 1) * config.sim.timestep_s
    response = np.empty((n_steps, q_home.size))
    for k in range(n_steps):
        robot.advance_physics(1)
        response[k] = (robot.truth().q_rad - q_home) / STEP_SIZE_RAD
    # the -3 dB bandwidth of a fitted 2nd-order model is robust; its omega_n and zeta are not (the
    # 1 kHz semi-implicit Euler step leads a continuous model by about one step), so only it is reported
    fits = [fit_step_bandwidth(t, response[:, j]) for j in range(q_home.size)]
    bandwidth = min(f[0] for f in fits)  # the slowest joint
    series = log.arrays()
    metrics = {
        "flange_drift_max_mm": float(np.max(series["flange_drift_mm"])),
        "joint_tracking_bandwidth_rad_s": bandwidth,
        "joint_tracking_bandwidth_hz": bandwidth / (2.0 * math.pi),
        "real_time_factor": request.duration_s / wall if wall > 0 else float("inf"),
    }

    ts = TimeSeries(series)
    fig = hold_figure(ts, t, response, bandwidth)
    return ScenarioResult(metrics=metrics, log=ts, figures={"hold": fig})


HOLD = Scenario(
    name="hold",
    description="Arm holds home, rod locked upright: flange drift and joint tracking bandwidth.",
    default_duration_s=5.0,
    run=run_hold,
    config_defaults={"pendulum": {"locked": True}},
)
