"""Rest offset of the touch estimate without an identified model (issue 8 item 3, DESIGN.md 13).

The plant's links are 10 % heavier than the controller's nominal model (the `[plant]` error the
lead's realistic plant seeds; emulated here on the plant's own MjModel): the raw tau_sens - tau_nom
reads several Nm with nobody touching. The rest offset removes that at each rest pose and keeps a
real push, whose J^T F comes from the controller's kinematics (independent of the estimator).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from nullspace_balance.config import EXACT_PLANT_OVERRIDES, Config, load_config
from nullspace_balance.errors import NullspaceBalanceError
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.kernels import numba_available
from nullspace_balance.model.build import build_nominal_model, robot_spec
from nullspace_balance.robot import JointCommand, SensorFrame
from nullspace_balance.sensing.external_torque import (
    MomentumObserver,
    external_torque_estimator_from_config,
    has_identified_model,
    rest_offset_enabled,
)
from nullspace_balance.sensing.rest_offset import (
    RestOffsetEstimator,
    RestOffsetSettings,
    SensorOffsetCorrection,
)
from nullspace_balance.sim.plant import SimulatedRobot

T_S = 0.006
SETTINGS = RestOffsetSettings(window_s=0.3, speed_rad_s=0.05, relearn_rad=0.05)
PUSH_N = np.array([0.0, 20.0, 0.0])
PUSH_POINT_M = np.array([0.0, 0.09, 0.0])  # link 4, as in `touch`
Q_SECOND_REST_RAD = np.array([0.3, 0.5, 0.4, -1.2, 0.3, -0.9, 0.2])  # off home by up to 0.5 rad


def _frame(t_s: float, q: np.ndarray, speed: float) -> SensorFrame:
    return SensorFrame(
        t_s=t_s,
        q_rad=q,
        qd_rad_s=np.full(7, speed),
        tau_sensed_nm=np.zeros(7),
        tilt_rad=np.zeros(2),
        tilt_fresh=True,
    )


def test_learner_logic_startup_touch_kept_new_pose_relearned(
    kernels: str, replay_estimator: type
) -> None:
    """Start-up low-pass while moving, replaced at the first rest; at the same pose a step is a touch;
    a new rest pose relearns."""
    n_win = round(SETTINGS.window_s / T_S)  # 50 frames
    q0, q1 = np.zeros(7), np.full(7, 0.2)
    residual0, touch, residual1 = np.full(7, 4.0), np.full(7, 3.0), np.full(7, -2.0)
    script: list[tuple[np.ndarray, np.ndarray, float]] = []  # (raw, q, speed)
    script += [(residual0 + 0.01 * (-1) ** k, q0, 0.3) for k in range(n_win)]  # start-up, moving
    script += [(residual0, q0, 0.0)] * (2 * n_win)  # at rest
    script += [(residual0 + touch, q0, 0.0)] * (2 * n_win)  # a push that does not move the arm
    script += [(residual1, q1, 0.5)] * 10  # moves to a new pose
    script += [(residual1, q1, 0.0)] * (2 * n_win)  # rests there
    est = RestOffsetEstimator(
        replay_estimator([s[0] for s in script]), SETTINGS, T_S, kernels=kernels
    )
    out = []
    for k, (_, q, speed) in enumerate(script):
        frame = _frame(k * T_S, q, speed)
        if k == 0:
            est.reset(frame)
            out.append(est.estimate_nm)
        else:
            out.append(est.update(frame))
    out_a = np.array(out)
    startup_end = n_win - 1
    assert est.learned_count == 3  # the start-up, its first rest, the new pose; never the push
    np.testing.assert_allclose(out_a[startup_end + 1 : 3 * n_win], 0.0, atol=0.01)
    np.testing.assert_allclose(out_a[3 * n_win + 1 : 5 * n_win] - touch, 0.0, atol=0.01)  # kept
    np.testing.assert_allclose(out_a[5 * n_win + 5], residual1 - residual0, atol=0.01)  # stale...
    np.testing.assert_allclose(out_a[-n_win // 2 :], 0.0, atol=1e-9)  # ...until it rested there


def test_settings_are_validated() -> None:
    with pytest.raises(NullspaceBalanceError, match="window_s"):
        RestOffsetSettings(window_s=0.0, speed_rad_s=0.05, relearn_rad=0.05)
    with pytest.raises(NullspaceBalanceError, match="relearn_rad"):
        RestOffsetSettings(window_s=0.5, speed_rad_s=0.05, relearn_rad=float("nan"))


def _heavier_plant(config: Config, scale: float) -> SimulatedRobot:
    """The plant's link masses and inertias x `scale`; the controller keeps the published ones."""
    robot = SimulatedRobot(config, seed=2)
    for link in robot_spec(config).links:
        b = robot.model.body(link).id
        robot.model.body_mass[b] *= scale
        robot.model.body_inertia[b] *= scale
    mujoco.mj_setConst(robot.model, robot.data)
    robot.reset()
    return robot


def _hold_then_move(
    robot: SimulatedRobot, config: Config, estimators: dict[str, object]
) -> dict[str, np.ndarray]:
    """1 s at home, 1 s moving to the second pose (smooth), 1.5 s resting there, then a 20 N push
    on link 4 for 0.6 s at that pose. Returns the estimates (n, 7) per name and the time axis."""
    T = config.control.sample_time_s
    q_home = robot.truth().q_rad.copy()
    frame = robot.read()
    for e in estimators.values():
        e.reset(frame)  # type: ignore[attr-defined]
    out: dict[str, list[np.ndarray]] = {k: [] for k in estimators}
    ts = []
    for k in range(round(4.1 / T)):
        t = (k + 1) * T
        s = min(max((t - 1.0) / 1.0, 0.0), 1.0)
        q = q_home + (s * s * (3.0 - 2.0 * s)) * (Q_SECOND_REST_RAD - q_home)
        if t >= 3.5:
            robot.apply_force("push", "link4", PUSH_N, PUSH_POINT_M)
        robot.write(JointCommand(q))
        robot.wait_for_next_cycle()
        frame = robot.read()
        for name, e in estimators.items():
            out[name].append(e.update(frame))  # type: ignore[attr-defined]
        ts.append(t)
    result = {k: np.array(v) for k, v in out.items()}
    result["t_s"] = np.array(ts)
    return result


@pytest.fixture(scope="module")
def locked() -> Config:
    return load_config(overrides=[*EXACT_PLANT_OVERRIDES, "pendulum.locked=true"])


@pytest.fixture(scope="module")
def heavier_run(locked: Config) -> dict[str, np.ndarray]:
    robot = _heavier_plant(locked, 1.10)
    nominal = build_nominal_model(locked)
    raw = MomentumObserver(nominal, T_S, 50.0)
    corrected = RestOffsetEstimator(MomentumObserver(nominal, T_S, 50.0), SETTINGS, T_S)
    estimators: dict[str, object] = {"raw": raw, "rest": corrected}
    if numba_available():  # the same on the compiled path (`[performance] kernels`)
        estimators["rest_numba"] = RestOffsetEstimator(
            MomentumObserver(nominal, T_S, 50.0, kernels="numba"), SETTINGS, T_S, kernels="numba"
        )
    run = _hold_then_move(robot, locked, estimators)
    kin = ArmKinematics(nominal)
    kin.update(robot.truth().q_rad)
    body = kin.model.body("link4").id
    p_world = kin.data.xpos[body] + kin.data.xmat[body].reshape(3, 3) @ PUSH_POINT_M
    run["jt_f"] = kin.point_jacobian(p_world, body).T @ PUSH_N
    return run


def test_model_error_reads_at_rest_and_is_removed(heavier_run: dict[str, np.ndarray]) -> None:
    """10 % heavier links: the raw estimate reads ~4 Nm at home and more at the second pose; the
    rest offset leaves about the noise at both (after the start-up window and its first rest, and
    once rested at the second pose for a window)."""
    t, raw, rest = heavier_run["t_s"], heavier_run["raw"], heavier_run["rest"]
    home = (t >= 2 * SETTINGS.window_s + 0.1) & (t < 1.0)  # start-up, then its first rest
    second = (t >= 2.0 + SETTINGS.window_s + 0.2) & (t < 3.5)
    assert np.max(np.abs(raw[home])) > 2.0  # measured 3.9 Nm (joint 2)
    assert np.max(np.abs(raw[second])) > 2.0  # measured 5.0 Nm (joint 2)
    assert np.max(np.abs(rest[home])) < 0.3  # measured 0.11 Nm
    assert np.max(np.abs(rest[second])) < 0.3  # measured 0.15 Nm


@pytest.mark.skipif(not numba_available(), reason="numba is not installed")
def test_compiled_path_equals_numpy_path(heavier_run: dict[str, np.ndarray]) -> None:
    """The numba kernels (observer step with libmujoco, rest-offset step): round-off."""
    rest, fast = heavier_run["rest"], heavier_run["rest_numba"]
    np.testing.assert_allclose(fast, rest, rtol=0, atol=1e-10 * np.max(np.abs(rest)))


def test_push_at_a_rest_pose_is_not_learned(heavier_run: dict[str, np.ndarray]) -> None:
    """The push comes while the arm rests at a learned pose: it is read as J^T F (paper sign)."""
    t, rest, jt_f = heavier_run["t_s"], heavier_run["rest"], heavier_run["jt_f"]
    assert np.max(np.abs(jt_f)) > 3.0
    pushed = t >= 3.5 + 0.1
    np.testing.assert_allclose(rest[pushed], np.broadcast_to(-jt_f, rest[pushed].shape), atol=0.3)


class OffsetSensors:
    """Adds a constant torque-sensor offset to what a SimulatedRobot reports."""

    def __init__(self, robot: SimulatedRobot, offset_nm: np.ndarray) -> None:
        self.robot, self.offset_nm = robot, offset_nm

    def read(self) -> SensorFrame:
        f = self.robot.read()
        return dataclasses.replace(f, tau_sensed_nm=f.tau_sensed_nm + self.offset_nm)


def test_identified_sensor_offset_is_subtracted(locked: Config) -> None:
    """`[nominal_model] torque_offset_nm` (identified) is taken off tau_sens; with it the rest
    offset is not learned ("auto"), so the arm at rest reads zero from the first frame."""
    offset = np.array([0.3, -0.25, 0.2, -0.3, 0.15, -0.1, 0.05])
    listed = "[" + ", ".join(str(v) for v in offset) + "]"
    identified = load_config(
        overrides=[
            *EXACT_PLANT_OVERRIDES,
            "pendulum.locked=true",
            f"nominal_model.torque_offset_nm={listed}",
        ]
    )
    assert has_identified_model(identified) and not rest_offset_enabled(identified)
    assert rest_offset_enabled(locked) and not has_identified_model(locked)
    est = external_torque_estimator_from_config(identified)
    assert isinstance(est, SensorOffsetCorrection)
    bare = external_torque_estimator_from_config(
        load_config(
            overrides=[
                *EXACT_PLANT_OVERRIDES,
                "pendulum.locked=true",
                "interaction.touch_rest_offset=off",
            ]
        )
    )
    robot = SimulatedRobot(locked, seed=4)
    sensors = OffsetSensors(robot, offset)
    q = robot.truth().q_rad.copy()
    est.reset(sensors.read())
    bare.reset(sensors.read())
    for _ in range(100):
        robot.write(JointCommand(q))
        robot.wait_for_next_cycle()
        frame = sensors.read()
        with_offset, without = est.update(frame), bare.update(frame)
    assert np.max(np.abs(with_offset)) < 0.15  # measured ~0.05 Nm (sensor noise)
    np.testing.assert_allclose(without, offset, atol=0.15)  # the offset reads as a touch
