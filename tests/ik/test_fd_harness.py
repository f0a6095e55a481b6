"""One finite-difference harness for the main task and every subtask of `ik/subtasks.py`.

For each producer of rows, at random configurations: the rows A are the Jacobian of the quantity
the producer drives (A dq equals the central finite difference of that quantity along dq), and a is
the intended change of that quantity (computed here independently of the producer's code).
"""

from __future__ import annotations

import inspect
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nullspace_balance.config import load_config
from nullspace_balance.devices.base import ScriptedDevice
from nullspace_balance.ik import subtasks as subtask_module
from nullspace_balance.ik.distance import nearest_obstacle_distance
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.linear import LinearCondition
from nullspace_balance.ik.main_task import MainTask
from nullspace_balance.ik.subtasks import (
    CollisionAvoidance,
    CommandedFrameMotion,
    HeightHold,
    JointLimitAvoidance,
    MinimumNorm,
    PausedWhileDeviceActive,
    SubtaskContext,
    TouchYield,
    YieldToAvoidance,
)
from nullspace_balance.model.build import build_model
from nullspace_balance.robot import SensorFrame

T_S = 0.006
STEP_RAD = 1e-6  # finite-difference step along a unit direction
CONFIGURATIONS = 4  # random configurations per producer
DIRECTIONS = 3  # random directions per configuration


@pytest.fixture(scope="module", params=["iiwa14", "panda"])
def kin(request: pytest.FixtureRequest) -> ArmKinematics:
    """The controller's kinematics of each arm the package ships."""
    return ArmKinematics(build_model(load_config(overrides=[f"robot.name={request.param}"])))


@dataclass(frozen=True)
class Case:
    """What one producer's rows must match at q: the quantity it drives and its intended change."""

    condition: LinearCondition | None
    quantity: Callable[[np.ndarray], np.ndarray]  # q -> the driven quantity (k,)
    intended: np.ndarray  # the change of the quantity the rows ask for (k,)


def _ctx(
    kin: ArmKinematics,
    q: np.ndarray,
    tau_ext_nm: np.ndarray | None = None,
    obstacles_world_m: list[np.ndarray] | None = None,
    d0_m: float = 0.15,
) -> SubtaskContext:
    """The step's context at q; obstacle distances measured as the IK stage does (once)."""
    kin.update(q)
    frame = SensorFrame(1.0, q, np.zeros(q.size), np.zeros(q.size), np.zeros(2), True)
    measured = None
    if obstacles_world_m is not None:
        geoms = kin.index.arm_geoms
        measured = tuple(nearest_obstacle_distance(kin, obstacles_world_m, geoms, d0_m))
    return SubtaskContext(1.0, q, kin, frame, T_S, tau_ext_nm, measured)


def _rotation_log(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_rotvec()


def _flange_pose(kin: ArmKinematics, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    kin.update(q)
    site = kin.index.flange_site
    return kin.data.site_xpos[site].copy(), kin.data.site_xmat[site].reshape(3, 3).copy()


def _body_pose(kin: ArmKinematics, q: np.ndarray, body: int) -> tuple[np.ndarray, np.ndarray]:
    kin.update(q)
    return kin.data.xpos[body].copy(), kin.data.xmat[body].reshape(3, 3).copy()


def _random_q(kin: ArmKinematics, rng: np.random.Generator) -> np.ndarray:
    """A random configuration well inside the joint ranges."""
    lo, hi = kin.model.jnt_range[kin.index.arm_qpos].T  # one hinge per qpos, in order
    return lo + (hi - lo) * rng.uniform(0.2, 0.8, lo.size)


def _check(kin: ArmKinematics, case: Case, q: np.ndarray, rng: np.random.Generator) -> None:
    c = case.condition
    assert c is not None
    k, n = c.A.shape
    assert case.intended.shape == (k,)
    np.testing.assert_allclose(c.a, case.intended, rtol=1e-9, atol=1e-14)
    for _ in range(DIRECTIONS):
        dq = rng.standard_normal(n)
        dq /= np.linalg.norm(dq)
        plus = case.quantity(q + STEP_RAD * dq)
        minus = case.quantity(q - STEP_RAD * dq)
        fd = (plus - minus) / (2.0 * STEP_RAD)
        scale = max(1.0, float(np.abs(fd).max()))
        np.testing.assert_allclose(c.A @ dq, fd, rtol=0, atol=2e-6 * scale)
    kin.update(q)


# --- one case builder per producer: (kin, q, rng) -> Case ------------------------------------------


def main_task_case(kin: ArmKinematics, q: np.ndarray, rng: np.random.Generator) -> Case:
    """Eq. 21-22: rows x, y, rx, ry, rz of the flange; a = x_d_dot Ta + k (x_d - x), k e_rot."""
    p, R = _flange_pose(kin, q)
    R_d = Rotation.from_rotvec(0.05 * rng.standard_normal(3)).as_matrix() @ R
    gain = 0.4
    task = MainTask(R_d, gain, T_S)
    x_d = p[:2] + 0.01 * rng.standard_normal(2)
    v = 0.1 * rng.standard_normal(2)
    kin.update(q)
    condition = task.rows(kin, x_d, v).condition()

    def quantity(qq: np.ndarray) -> np.ndarray:  # xy and orientation relative to R(q)
        pp, RR = _flange_pose(kin, qq)
        return np.concatenate([pp[:2], _rotation_log(RR @ R.T)])

    intended = np.concatenate([v * T_S + gain * (x_d - p[:2]), gain * _rotation_log(R_d @ R.T)])
    return Case(condition, quantity, intended)


def minimum_norm_case(kin: ArmKinematics, q: np.ndarray, rng: np.random.Generator) -> Case:
    """Eq. 19 remark: the joints themselves, no change asked."""
    return Case(MinimumNorm(weight=0.7).rows(_ctx(kin, q)), lambda qq: qq.copy(), np.zeros(q.size))


def height_hold_case(kin: ArmKinematics, q: np.ndarray, rng: np.random.Generator) -> Case:
    """The free flange height z (eq. 21) back toward z0 at `gain` per step."""
    z = _flange_pose(kin, q)[0][2]
    z0 = z + 0.02 * rng.standard_normal()
    condition = HeightHold(z0_m=z0, weight=0.3, gain=0.2).rows(_ctx(kin, q))
    return Case(condition, lambda qq: _flange_pose(kin, qq)[0][2:3], np.array([0.2 * (z0 - z)]))


def joint_limit_case(kin: ArmKinematics, q: np.ndarray, rng: np.random.Generator) -> Case:
    """Eq. 19: the joints, moved down the gradient of h (the gradient by finite differences)."""
    lo, hi = kin.model.jnt_range[kin.index.arm_qpos].T
    subtask = JointLimitAvoidance(lo, hi, weight=0.1, step_size=1e-3)
    eye = np.eye(q.size)
    grad = np.array([(subtask.cost(q + 1e-6 * e) - subtask.cost(q - 1e-6 * e)) / 2e-6 for e in eye])
    return Case(subtask.rows(_ctx(kin, q)), lambda qq: qq.copy(), -1e-3 * grad)


def _command_case(
    mask: tuple[int, ...],
) -> Callable[[ArmKinematics, np.ndarray, np.random.Generator], Case]:
    def build(kin: ArmKinematics, q: np.ndarray, rng: np.random.Generator) -> Case:
        """Eq. 23-24: the elbow body frame follows the teach device's twist for one period."""
        body = kin.model.body("link4").id
        twist = 0.1 * rng.standard_normal(6)
        device = ScriptedDevice("teach", lambda t, w=twist: w)
        subtask = CommandedFrameMotion(device, body, 3.0, 0.1, mask=mask)
        _p0, R0 = _body_pose(kin, q, body)

        def quantity(qq: np.ndarray) -> np.ndarray:
            pp, RR = _body_pose(kin, qq, body)
            return np.concatenate([pp, _rotation_log(RR @ R0.T)])[list(mask)]

        return Case(subtask.rows(_ctx(kin, q)), quantity, twist[list(mask)] * T_S)

    return build


def touch_case(kin: ArmKinematics, q: np.ndarray, rng: np.random.Generator) -> Case:
    """Eq. 25: the joints yield by -c deadband(tau_ext) (one smoothed step: alpha of it)."""
    tau = 3.0 * rng.standard_normal(q.size)
    gains = rng.uniform(0.001, 0.01, q.size)
    smoothing_s = 0.05
    subtask = TouchYield(gains, deadband_nm=0.5, weight=1.0, smoothing_s=smoothing_s)
    band = np.sign(tau) * np.maximum(np.abs(tau) - 0.5, 0.0)
    alpha = T_S / (smoothing_s + T_S)
    intended = alpha * (-gains * band)  # first step of the low-pass from zero
    return Case(subtask.rows(_ctx(kin, q, tau)), lambda qq: qq.copy(), intended)


def _near_obstacles(
    kin: ArmKinematics, q: np.ndarray, rng: np.random.Generator, d0: float
) -> list[np.ndarray]:
    kin.update(q)
    elbow = kin.data.xpos[kin.model.body("link4").id].copy()
    wrist = kin.data.xpos[kin.model.body("link6").id].copy()
    while True:
        out = []
        for centre in (elbow, wrist):
            u = rng.standard_normal(3)
            out.append(centre + 0.17 * u / np.linalg.norm(u))
        kin.update(q)
        near = [r for r in nearest_obstacle_distance(kin, out, kin.index.arm_geoms, d0)]
        if sum(r.distance_m < d0 for r in near) >= 1:
            return out


def avoidance_case(kin: ArmKinematics, q: np.ndarray, rng: np.random.Generator) -> Case:
    """Eq. 26-28: per near obstacle, V = 1/2 (d - d0)^2 decreased by `rate` V per step."""
    d0, rate = 0.15, 0.3
    geoms = kin.index.arm_geoms
    obstacles = _near_obstacles(kin, q, rng, d0)
    subtask = CollisionAvoidance(d0, 100.0, rate)
    condition = subtask.rows(_ctx(kin, q, obstacles_world_m=obstacles, d0_m=d0))
    kin.update(q)
    near = [
        i for i, r in enumerate(nearest_obstacle_distance(kin, obstacles, geoms, d0))
        if r.distance_m < d0
    ]  # fmt: skip

    def potentials(qq: np.ndarray) -> np.ndarray:
        kin.update(qq)
        d = np.array([r.distance_m for r in nearest_obstacle_distance(kin, obstacles, geoms, d0)])
        return 0.5 * (d[near] - d0) ** 2

    return Case(condition, potentials, -rate * potentials(q))


def yielding_command_case(kin: ArmKinematics, q: np.ndarray, rng: np.random.Generator) -> Case:
    """YieldToAvoidance scales the weight only: the inner subtask's rows and intended change."""
    inner = _command_case((0, 1, 2))(kin, q, rng)
    body = kin.model.body("link4").id
    twist = inner.intended / T_S
    device = ScriptedDevice("teach", lambda t, w=np.r_[twist, 0.0, 0.0, 0.0]: w)
    command = CommandedFrameMotion(device, body, 3.0, 0.1)
    kin.update(q)
    elbow = kin.data.xpos[body].copy()
    geoms = kin.index.arm_geoms
    u = rng.standard_normal(3)
    u /= np.linalg.norm(u)
    for offset_m in np.arange(0.05, 0.4, 0.005):  # an obstacle between floor d0 and d0
        obstacle = elbow + offset_m * u
        kin.update(q)
        d = nearest_obstacle_distance(kin, [obstacle], geoms, 0.15)[0].distance_m
        if 0.09 < d < 0.14:
            break
    gated = YieldToAvoidance(command, 0.15, floor=0.5)
    condition = gated.rows(_ctx(kin, q, obstacles_world_m=[obstacle]))
    assert 0.0 < gated.last_factor < 1.0  # the scaled copy of the inner rows is what is checked
    return Case(condition, inner.quantity, inner.intended)


def paused_touch_case(kin: ArmKinematics, q: np.ndarray, rng: np.random.Generator) -> Case:
    """PausedWhileDeviceActive passes its inner subtask through while the device is silent."""
    idle = ScriptedDevice("teach", lambda t: np.zeros(6), start_s=10.0)  # no sample yet at t = 1
    tau = 3.0 * rng.standard_normal(q.size)
    gains = np.full(q.size, 0.005)
    touch = TouchYield(gains, deadband_nm=0.5, weight=1.0, smoothing_s=0.0)
    paused = PausedWhileDeviceActive(touch, idle, 0.1)
    intended = -gains * np.sign(tau) * np.maximum(np.abs(tau) - 0.5, 0.0)
    return Case(paused.rows(_ctx(kin, q, tau)), lambda qq: qq.copy(), intended)


CASES: dict[str, Callable[[ArmKinematics, np.ndarray, np.random.Generator], Case]] = {
    "MainTask": main_task_case,
    "MinimumNorm": minimum_norm_case,
    "HeightHold": height_hold_case,
    "JointLimitAvoidance": joint_limit_case,
    "CommandedFrameMotion": _command_case((0, 1, 2)),
    "CommandedFrameMotion[twist]": _command_case((0, 1, 2, 3, 4, 5)),
    "TouchYield": touch_case,
    "CollisionAvoidance": avoidance_case,
    "YieldToAvoidance": yielding_command_case,
    "PausedWhileDeviceActive": paused_touch_case,
}


def test_every_subtask_class_has_a_case() -> None:
    """A new subtask in ik/subtasks.py must come with its finite-difference case here."""
    producers = {
        name
        for name, obj in inspect.getmembers(subtask_module, inspect.isclass)
        if obj.__module__ == subtask_module.__name__ and callable(getattr(obj, "rows", None))
        and name != "Subtask"
    }  # fmt: skip
    assert producers, "no subtask classes found"
    assert producers <= set(CASES), f"no finite-difference case for {producers - set(CASES)}"


@pytest.mark.parametrize("name", list(CASES))
def test_rows_are_the_jacobian_of_the_driven_quantity(kin: ArmKinematics, name: str) -> None:
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    for _ in range(CONFIGURATIONS):
        q = _random_q(kin, rng)
        case = CASES[name](kin, q, rng)
        _check(kin, case, q, rng)


def test_harness_catches_a_wrong_row(kin: ArmKinematics) -> None:
    """The harness is not vacuous: a perturbed row or a wrong intended change fails it."""
    rng = np.random.default_rng(11)
    q = _random_q(kin, rng)
    case = height_hold_case(kin, q, rng)
    assert case.condition is not None
    bad_row = LinearCondition(case.condition.A * 1.01, case.condition.a, 1.0)
    with pytest.raises(AssertionError):
        _check(kin, Case(bad_row, case.quantity, case.intended), q, rng)
    with pytest.raises(AssertionError):
        _check(kin, Case(case.condition, case.quantity, case.intended * 1.01), q, rng)
