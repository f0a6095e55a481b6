"""Momentum observer discretisation (eq. 25, DESIGN.md 9): the period-mean torque sensor.

The plant's torque sensor reads the mean link-side torque over the control period that ended at the
frame, while q and qd are instantaneous. T tau_sens_k is then the exact torque integral over the
period; a trapezoid over two period means shifts the torque by T/2 against the momentum p_k - p_{k-1}
and reads K_d T/2 (tau_sens_k - tau_sens_{k-1}) as a touch. The fast self motion of `interact` (joint 3
at its speed bound, then braking) made that a ringing estimate of up to 3.4 Nm with nobody touching.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
import pytest

from nullspace_balance.config import EXACT_PLANT_OVERRIDES, Config, load_config
from nullspace_balance.model.build import build_model
from nullspace_balance.robot import JointCommand, SensorFrame
from nullspace_balance.sensing.external_torque import MomentumObserver
from nullspace_balance.sim.plant import SimulatedRobot

K_O_1_S = 50.0
SWING_SPEED_RAD_S = 1.5  # joint 3, about its IK speed bound (0.9 x 1.75 rad/s)
BRAKE_RAD_S2 = 50.0  # the interact swing brakes from 1.57 to 0.98 rad/s within ~30 ms


class ReferenceObserver:
    """An independent momentum observer on its own MjData; `torque_rule` picks the quadrature of
    the sensed torque: "period_mean" (T tau_k) or "trapezoid" (T/2 (tau_k + tau_{k-1}), the old one)."""

    def __init__(self, model: mujoco.MjModel, sample_time_s: float, torque_rule: str) -> None:
        self.m, self.d = model, mujoco.MjData(model)
        self.d.eq_active[:] = 0
        self.T = sample_time_s
        self.rule = torque_rule
        self.kd = (1.0 - math.exp(-K_O_1_S * sample_time_s)) / sample_time_s
        self.qadr = np.array([model.joint(f"joint{i}").qposadr[0] for i in range(1, 8)])
        self.dof = np.array([model.joint(f"joint{i}").dofadr[0] for i in range(1, 8)])

    def _dyn(self, f: SensorFrame) -> tuple[np.ndarray, np.ndarray]:
        d = self.d
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        d.qpos[self.qadr] = f.q_rad
        d.qvel[self.dof] = f.qd_rad_s
        mujoco.mj_forward(self.m, d)
        full = np.zeros((self.m.nv, self.m.nv))
        mujoco.mj_fullM(self.m, d, full)
        mass = full[np.ix_(self.dof, self.dof)]
        return mass, d.qfrc_bias[self.dof] - d.qfrc_passive[self.dof]

    def run(self, frames: list[SensorFrame]) -> np.ndarray:
        mass0, bias_prev = self._dyn(frames[0])
        m_prev, qd_prev, tau_prev = mass0, frames[0].qd_rad_s, frames[0].tau_sensed_nm
        p0 = mass0 @ qd_prev
        r = -(tau_prev - bias_prev)  # steady state at rest: the estimate starts at the residual
        sigma, out = -r / self.kd, []
        for f in frames[1:]:
            mass, bias = self._dyn(f)
            if self.rule == "period_mean":
                torque = self.T * f.tau_sensed_nm
            else:
                torque = 0.5 * self.T * (f.tau_sensed_nm + tau_prev)
            sigma = (
                sigma
                + torque
                - 0.5 * self.T * (bias + bias_prev)
                + 0.5 * (mass - m_prev) @ (f.qd_rad_s + qd_prev)
                + self.T * r
            )
            r = self.kd * (mass @ f.qd_rad_s - p0 - sigma)
            out.append(-r)
            m_prev, bias_prev, qd_prev, tau_prev = mass, bias, f.qd_rad_s, f.tau_sensed_nm
        return np.array(out)


@dataclass(frozen=True)
class Swing:
    frames: list[SensorFrame]
    observer_nm: np.ndarray  # (n, 7) the package's MomentumObserver, frames[1:]
    torque_step_max_nm: float  # largest |tau_sens_k - tau_sens_{k-1}| over joints


@pytest.fixture(scope="module")
def locked() -> Config:
    return load_config(overrides=[*EXACT_PLANT_OVERRIDES, "pendulum.locked=true"])


@pytest.fixture(scope="module")
def swing(locked: Config) -> Swing:
    """Joint 3 ramps to 1.5 rad/s, swings for 0.8 s (about 65 deg), brakes at 50 rad/s^2; no force."""
    robot = SimulatedRobot(locked, seed=0)
    T = locked.control.sample_time_s
    observer = MomentumObserver(build_model(locked, rod_as_pivot_load=True), T, K_O_1_S)
    frames = [robot.read()]
    observer.reset(frames[0])
    q = robot.truth().q_rad.copy()
    speed, estimates = 0.0, []
    for k in range(round(1.4 / T)):
        target = SWING_SPEED_RAD_S if (k + 1) * T < 0.8 else 0.0
        speed += float(np.clip(target - speed, -BRAKE_RAD_S2 * T, BRAKE_RAD_S2 * T))
        q[2] += speed * T
        robot.write(JointCommand(q.copy()))
        robot.wait_for_next_cycle()
        frames.append(robot.read())
        estimates.append(observer.update(frames[-1]))
    tau = np.array([f.tau_sensed_nm for f in frames])
    return Swing(frames, np.array(estimates), float(np.max(np.abs(np.diff(tau, axis=0)))))


def test_fast_swing_reads_no_touch(locked: Config, swing: Swing) -> None:
    """Nobody touches the arm: before (trapezoid) the swing read as up to ~5.5 Nm on joint 2,
    after (period mean) it stays at the noise level, far inside the 1 Nm dead-band."""
    model = build_model(locked, rod_as_pivot_load=True)
    T = locked.control.sample_time_s
    before = ReferenceObserver(model, T, "trapezoid").run(swing.frames)
    after = ReferenceObserver(model, T, "period_mean").run(swing.frames)
    assert swing.torque_step_max_nm > 10.0  # a real test: the torque jumps within a period
    assert np.max(np.abs(before)) > 3.0  # measured 5.45 Nm (joint 2), RMS 0.47 Nm
    assert np.max(np.abs(after)) < 0.3  # measured 0.18 Nm, RMS 0.04 Nm
    assert np.sqrt(np.mean(after**2)) < 0.5 * np.sqrt(np.mean(before**2))
    # the package's observer is the period-mean rule (independent code, same frames)
    np.testing.assert_allclose(swing.observer_nm, after, atol=1e-9)


def test_trapezoid_error_is_the_torque_step(locked: Config, swing: Swing) -> None:
    """The old rule's error is exactly the half-period shift: e_k = a e_{k-1} - K_d T/2 (tau_k -
    tau_{k-1}), a = exp(-K_O T); the cause, not a fit."""
    model = build_model(locked, rod_as_pivot_load=True)
    T = locked.control.sample_time_s
    before = ReferenceObserver(model, T, "trapezoid").run(swing.frames)
    after = ReferenceObserver(model, T, "period_mean").run(swing.frames)
    tau = np.array([f.tau_sensed_nm for f in swing.frames])
    kd = (1.0 - math.exp(-K_O_1_S * T)) / T
    predicted = np.zeros(7)
    for k, step in enumerate(np.diff(tau, axis=0)):
        predicted = math.exp(-K_O_1_S * T) * predicted - kd * 0.5 * T * step
        np.testing.assert_allclose(before[k] - after[k], predicted, atol=1e-6)
