"""External joint torque (eq. 25) in the simulated plant: at rest, steady push, moving arm, sign, NaN.

Ground truth is the plant's J^T F of the applied force; both estimators return tau_ext = -J^T F.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import mujoco
import numpy as np
import pytest

from nullspace_balance.config import EXACT_PLANT_OVERRIDES, Config, load_config
from nullspace_balance.errors import NullspaceBalanceError
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.model.build import build_model
from nullspace_balance.robot import JointCommand, SensorFrame
from nullspace_balance.sensing.external_torque import (
    ExternalTorqueEstimator,
    InverseDynamicsEstimator,
    MomentumObserver,
    make_external_torque_estimator,
)
from nullspace_balance.sim.plant import SimulatedRobot

K_O_1_S = 50.0
ACC_FILTER_HZ = 15.0
PUSH_N = np.array([0.0, 20.0, 0.0])  # horizontal, +y
PUSH_POINT_M = np.array([0.0, 0.1, 0.0])  # on link4, 0.1 m along the forearm
# a non-planar hold pose (home is planar: a +y push would load only joints 1 and 3)
Q_PUSH_RAD = np.array([0.3, 0.3, 0.4, -0.9, 0.3, -1.2, 0.0])


@dataclass(frozen=True)
class Run:
    t_s: np.ndarray  # (n,)
    estimates_nm: dict[str, np.ndarray]  # kind -> (n, 7)
    truth_nm: np.ndarray  # (n, 7) J^T F
    tau_sensed_nm: np.ndarray  # (n, 7)
    q_rad: np.ndarray  # (n, 7) measured


def _run(
    config: Config,
    seconds: float,
    *,
    push_start_s: float | None = None,
    moving: bool = False,
    seed: int = 3,
    q_start_rad: np.ndarray | None = None,
) -> Run:
    robot = SimulatedRobot(config, seed=seed)
    if q_start_rad is not None:
        qpos = robot.data.qpos.copy()
        qpos[robot.index.arm_qpos] = q_start_rad
        robot.reset(qpos)
    nominal = build_model(config, rod_as_pivot_load=True)
    T = config.control.sample_time_s
    estimators: dict[str, ExternalTorqueEstimator] = {
        kind: make_external_torque_estimator(
            kind, nominal, T, momentum_gain_1_s=K_O_1_S, acceleration_filter_hz=ACC_FILTER_HZ
        )
        for kind in ("momentum", "inverse_dynamics")
    }
    q_home = robot.truth().q_rad
    frame = robot.read()
    for e in estimators.values():
        e.reset(frame)
    ts, truth, sensed, qs = [], [], [], []
    est: dict[str, list[np.ndarray]] = {k: [] for k in estimators}
    for k in range(round(seconds / T)):
        t = (k + 1) * T
        q = q_home.copy()
        if moving:  # 0.2 rad at 0.5 Hz on joints 1, 2, 4, amplitude ramped in over 0.5 s
            ramp = min(t / 0.5, 1.0)
            q[[0, 1, 3]] += 0.2 * ramp * ramp * (3 - 2 * ramp) * np.sin(np.pi * t)
        if push_start_s is not None and t >= push_start_s:
            robot.apply_force("push", "link4", PUSH_N, PUSH_POINT_M)
        robot.write(JointCommand(q))
        robot.wait_for_next_cycle()
        frame = robot.read()
        for kind, e in estimators.items():
            est[kind].append(e.update(frame))
        ts.append(frame.t_s)
        truth.append(robot.truth().tau_ext_true_nm)
        sensed.append(frame.tau_sensed_nm)
        qs.append(frame.q_rad)
    return Run(
        np.array(ts),
        {k: np.array(v) for k, v in est.items()},
        np.array(truth),
        np.array(sensed),
        np.array(qs),
    )


def _rms_error(run: Run, kind: str, t_from_s: float) -> np.ndarray:
    """Per-joint RMS of tau_ext - (-J^T F) from `t_from_s` on."""
    sel = run.t_s >= t_from_s
    err = run.estimates_nm[kind][sel] + run.truth_nm[sel]
    return np.sqrt(np.mean(err**2, axis=0))


@pytest.fixture(scope="module")
def locked() -> Config:
    return load_config(overrides=[*EXACT_PLANT_OVERRIDES, "pendulum.locked=true"])


@pytest.fixture(scope="module")
def push_run(locked: Config) -> Run:
    return _run(locked, 1.0, push_start_s=0.3, q_start_rad=Q_PUSH_RAD)


KINDS = ("momentum", "inverse_dynamics")


@pytest.mark.parametrize("kind", KINDS)
def test_at_rest_no_touch_is_read(locked: Config, kind: str) -> None:
    run = _run(locked, 1.0)
    assert np.max(np.abs(run.estimates_nm[kind])) < 0.5  # measured max ~0.21 Nm (joint 2)
    assert np.all(_rms_error(run, kind, 0.0) < 0.15)  # measured <= 0.09 Nm


def test_unlocked_rod_load_is_not_a_touch(exact_config: Config) -> None:
    """Rod free at 5 deg, arm held: over the first 0.3 s (rod still near upright, < ~15 deg) its load
    is in the nominal model; a nominal model without the rod reads its weight on joint 2."""
    run = _run(exact_config, 0.3)
    for kind in KINDS:
        assert np.max(np.abs(run.estimates_nm[kind])) < 1.0  # measured max ~0.2 Nm
        assert np.all(_rms_error(run, kind, 0.0) < 0.15)  # measured <= 0.08 Nm
    # the same frames against a rod-less nominal model: the rod's load is what the bound excludes
    rodless = build_model(
        load_config(overrides=[*EXACT_PLANT_OVERRIDES, "pendulum.mass_kg=1e-6"]),
        rod_as_pivot_load=True,
    )
    observer = MomentumObserver(rodless, exact_config.control.sample_time_s, K_O_1_S)
    robot = SimulatedRobot(exact_config, seed=3)
    q_home = robot.truth().q_rad
    observer.reset(robot.read())
    for _ in range(30):
        robot.write(JointCommand(q_home))
        robot.wait_for_next_cycle()
        tau = observer.update(robot.read())
    assert np.max(np.abs(tau)) > 0.3  # the rod's ~1 N weight at the flange


@pytest.mark.parametrize("kind", KINDS)
def test_steady_push_matches_jt_f(push_run: Run, kind: str) -> None:
    truth_final = push_run.truth_nm[-1]
    assert np.max(np.abs(truth_final)) > 3.0  # a real load: |J^T F| = (3.9, 2.6, 1.2, -0.6, 0..) Nm
    rms = _rms_error(push_run, kind, 0.3 + 0.1)
    assert np.all(rms < 0.5), rms  # measured <= 0.10 Nm per joint (both)
    before = push_run.t_s < 0.3
    assert np.max(np.abs(push_run.estimates_nm[kind][before])) < 0.5


def test_momentum_observer_lag_is_one_over_ko(push_run: Run) -> None:
    """First-order response to the push step: 63 % after about 1/K_O = 20 ms (ZOH gain)."""
    j = int(np.argmax(np.abs(push_run.truth_nm[-1])))
    est = -push_run.estimates_nm["momentum"][:, j]
    final = push_run.truth_nm[-1, j]
    after = push_run.t_s >= 0.3 - 1e-9
    t_after = push_run.t_s[after] - push_run.t_s[after][0]
    reached = t_after[np.abs(est[after]) >= 0.632 * abs(final)][0]
    assert 0.010 <= reached <= 0.032  # 1/K_O = 20 ms, sampled at 6 ms


def test_sign_is_minus_jt_f(locked: Config, push_run: Run) -> None:
    """Push in +y on link4: tau_ext = -J^T F from the controller's own Jacobian, dominant joints."""
    kin = ArmKinematics(build_model(locked, rod_as_pivot_load=True))
    q = push_run.q_rad[-1]
    kin.update(q)
    body = kin.model.body("link4").id
    p_world = kin.data.xpos[body] + kin.data.xmat[body].reshape(3, 3) @ PUSH_POINT_M
    jt_f = kin.point_jacobian(p_world, body).T @ PUSH_N
    dominant = np.abs(jt_f) > 2.0
    assert dominant.sum() >= 2
    for kind in KINDS:
        tau = push_run.estimates_nm[kind][-1]
        np.testing.assert_array_equal(np.sign(tau[dominant]), -np.sign(jt_f[dominant]))
        np.testing.assert_allclose(tau, -jt_f, atol=0.3)


def _static_error_rms(run: Run, config: Config, t_from_s: float) -> np.ndarray:
    """What a static model (tau_sens - g(q), no inertia) reads against -J^T F."""
    m = build_model(config, rod_as_pivot_load=True)
    d = mujoco.MjData(m)
    d.eq_active[:] = 0
    adr = np.array([m.joint(f"joint{i}").qposadr[0] for i in range(1, 8)])
    errs = []
    for q, tau, truth, t in zip(run.q_rad, run.tau_sensed_nm, run.truth_nm, run.t_s, strict=True):
        if t < t_from_s:
            continue
        d.qpos[:] = 0.0
        d.qpos[adr] = q
        d.qvel[:] = 0.0
        d.qacc[:] = 0.0
        mujoco.mj_inverse(m, d)
        errs.append(tau - d.qfrc_inverse[adr] + truth)
    return np.sqrt(np.mean(np.array(errs) ** 2, axis=0))


def test_moving_arm(locked: Config) -> None:
    """Sinusoid 0.2 rad at 0.5 Hz on joints 1, 2, 4 plus the push (the plant's torque sensor reads
    the period mean): both dynamic estimators within 0.5 Nm RMS per joint, a static model far
    outside."""
    run = _run(locked, 2.0, push_start_s=0.0, moving=True)
    for kind in KINDS:
        rms = _rms_error(run, kind, 0.6)
        assert np.all(rms < 0.5), (kind, rms)  # measured <= 0.22 (MO), 0.16 (ID) Nm, joint 2
    static = _static_error_rms(run, locked, 0.6)
    assert np.max(static) > 1.5  # the inertial torque of the motion: ~4 Nm RMS on joint 2


def _nan_frame(frame: SensorFrame, field: str) -> SensorFrame:
    values = np.array(getattr(frame, field), dtype=float)
    values[2] = np.nan
    if field == "q_rad":
        return dataclasses.replace(frame, q_rad=values)
    if field == "qd_rad_s":
        return dataclasses.replace(frame, qd_rad_s=values)
    return dataclasses.replace(frame, tau_sensed_nm=values)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("field", ["q_rad", "qd_rad_s", "tau_sensed_nm"])
def test_non_finite_frame_holds_last_estimate(locked: Config, kind: str, field: str) -> None:
    robot = SimulatedRobot(locked, seed=1)
    q_home = robot.truth().q_rad
    nominal = build_model(locked, rod_as_pivot_load=True)
    est = make_external_torque_estimator(
        kind, nominal, 0.006, momentum_gain_1_s=K_O_1_S, acceleration_filter_hz=ACC_FILTER_HZ
    )
    assert isinstance(est, MomentumObserver | InverseDynamicsEstimator)
    robot.apply_force("push", "link4", PUSH_N, PUSH_POINT_M)
    est.reset(robot.read())

    def step() -> SensorFrame:
        robot.write(JointCommand(q_home))
        robot.wait_for_next_cycle()
        return robot.read()

    for _ in range(50):
        last = est.update(step())
    held = est.update(_nan_frame(step(), field))
    assert np.all(np.isfinite(held))
    np.testing.assert_array_equal(held, last)
    assert est.rejected_frames == 1
    for _ in range(20):
        after = est.update(step())
    assert np.all(np.isfinite(after))
    np.testing.assert_allclose(after, -robot.truth().tau_ext_true_nm, atol=0.5)


def test_factory_kinds_and_unknown_kind(locked: Config) -> None:
    nominal = build_model(locked, rod_as_pivot_load=True)

    def make(kind: str) -> ExternalTorqueEstimator:
        return make_external_torque_estimator(
            kind, nominal, 0.006, momentum_gain_1_s=K_O_1_S, acceleration_filter_hz=ACC_FILTER_HZ
        )

    assert isinstance(make("momentum"), MomentumObserver)
    assert isinstance(make("inverse_dynamics"), InverseDynamicsEstimator)
    with pytest.raises(NullspaceBalanceError, match=r"accepted: momentum, inverse_dynamics"):
        make("kalman")
    with pytest.raises(NullspaceBalanceError, match="Nyquist"):
        InverseDynamicsEstimator(nominal, 0.006, 100.0)
