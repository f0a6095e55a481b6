"""Obstacle distance (eq. 26-28): analytic capsule-sphere distance, gradient vs finite differences."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from nullspace_balance.config import Config
from nullspace_balance.ik.distance import ObstacleDistanceQuery, nearest_obstacle_distance
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.model.build import build_model, home_qpos
from nullspace_balance.sim.plant import SimulatedRobot

OBSTACLE_RADIUS_M = 0.05  # scene_xml default


@pytest.fixture()
def kin(default_config: Config) -> ArmKinematics:
    k = ArmKinematics(build_model(default_config, rod_as_pivot_load=True))
    k.update(home_qpos(k.model)[k.index.arm_qpos])
    return k


def _capsule_axis(kin: ArmKinematics, geom: int) -> tuple[np.ndarray, np.ndarray, float]:
    """World end points of a capsule's axis segment and its radius."""
    m, d = kin.model, kin.data
    center = d.geom_xpos[geom]
    axis = d.geom_xmat[geom].reshape(3, 3)[:, 2]
    half = m.geom_size[geom][1]
    return center - half * axis, center + half * axis, float(m.geom_size[geom][0])


def _analytic(a: np.ndarray, b: np.ndarray, radius: float, c: np.ndarray) -> float:
    s = np.clip(np.dot(c - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(c - (a + s * (b - a))) - radius - OBSTACLE_RADIUS_M)


@pytest.mark.parametrize("offset_m", [0.30, 0.16, 0.12, 0.10, 0.05])  # 0.10, 0.05: penetration
def test_distance_matches_analytic_capsule_sphere(kin: ArmKinematics, offset_m: float) -> None:
    g4 = int(kin.index.arm_geoms[3])
    a, b, radius = _capsule_axis(kin, g4)
    mid = 0.5 * (a + b)
    axis = (b - a) / np.linalg.norm(b - a)
    side = np.cross(axis, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    c = mid + offset_m * side
    (res,) = nearest_obstacle_distance(kin, [c], robot_geoms=[g4], distmax_m=1.0)
    expected = _analytic(a, b, radius, c)
    assert res.active
    assert res.robot_geom == g4 and res.robot_body == kin.model.geom_bodyid[g4]
    assert res.distance_m == pytest.approx(expected, abs=1e-9)
    assert np.linalg.norm(res.p_world_obstacle_m - c) == pytest.approx(OBSTACLE_RADIUS_M, abs=1e-9)
    # robot witness point on the capsule's surface
    s = np.dot(res.p_world_robot_m - a, axis)
    radial = np.linalg.norm(res.p_world_robot_m - (a + s * axis))
    assert radial == pytest.approx(radius, abs=1e-9)


def test_minimum_over_all_links_matches_analytic(kin: ArmKinematics) -> None:
    capsules = [
        int(g)
        for g in kin.index.arm_geoms
        if kin.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
    ]
    elbow = kin.data.site_xpos[kin.index.elbow_site]
    c = elbow + np.array([0.0, 0.14, 0.05])
    (res,) = nearest_obstacle_distance(kin, [c], robot_geoms=capsules, distmax_m=1.0)
    expected = min(_analytic(*_capsule_axis(kin, g), c) for g in capsules)
    assert res.distance_m == pytest.approx(expected, abs=1e-9)


def _fd_gradient(kin: ArmKinematics, q: np.ndarray, c: np.ndarray, h: float = 1e-6) -> np.ndarray:
    grad = np.zeros(7)
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        kin.update(q + dq)
        (plus,) = nearest_obstacle_distance(kin, [c], distmax_m=1.0)
        kin.update(q - dq)
        (minus,) = nearest_obstacle_distance(kin, [c], distmax_m=1.0)
        grad[j] = (plus.distance_m - minus.distance_m) / (2 * h)
    kin.update(q)
    return grad


@pytest.mark.parametrize(
    ("dq", "offset_m", "geom_index"),
    [
        ([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.15, 0.0], 3),  # beside link 4
        ([0.3, -0.2, 0.5, 0.3, -0.4, 0.2, 0.1], [0.1, -0.1, 0.1], 2),  # link 3, other pose
        ([-0.5, 0.4, -0.3, -0.2, 0.6, 0.5, 0.0], [0.0, 0.0, 0.14], 4),  # link 5
        ([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.08, 0.0], 3),  # penetration of link 4
    ],
)
def test_gradient_matches_central_differences(
    kin: ArmKinematics, dq: list[float], offset_m: list[float], geom_index: int
) -> None:
    q = home_qpos(kin.model)[kin.index.arm_qpos] + np.array(dq)
    kin.update(q)
    g = int(kin.index.arm_geoms[geom_index])
    c = kin.data.geom_xpos[g] + np.array(offset_m)
    (res,) = nearest_obstacle_distance(kin, [c], distmax_m=1.0)
    fd = _fd_gradient(kin, q, c)
    assert np.linalg.norm(res.gradient_1_per_rad) > 0.05  # a non-trivial row
    np.testing.assert_allclose(res.gradient_1_per_rad, fd, atol=1e-5)


def test_beyond_distmax_is_inactive_and_several_obstacles(kin: ArmKinematics) -> None:
    g4 = int(kin.index.arm_geoms[3])
    near = kin.data.geom_xpos[g4] + np.array([0.0, 0.0, 0.2])
    far = np.array([2.0, 2.0, 2.0])
    res = nearest_obstacle_distance(kin, [far, near, np.full(3, np.nan)], distmax_m=0.3)
    assert len(res) == 3
    assert not res[0].active and res[0].distance_m == 0.3 and not np.any(res[0].gradient_1_per_rad)
    assert res[1].active and res[1].distance_m < 0.3
    assert not res[2].active
    # the same obstacle just beyond a smaller distmax switches off
    (short,) = nearest_obstacle_distance(kin, [near], distmax_m=0.5 * res[1].distance_m)
    assert not short.active


def test_robot_model_is_not_the_simulator(default_config: Config) -> None:
    robot = SimulatedRobot(default_config, seed=0)
    kin = ArmKinematics(build_model(default_config, rod_as_pivot_load=True))
    qpos_before = robot.data.qpos.copy()
    mocap_before = robot.data.mocap_pos.copy()
    kin.update(robot.truth().q_rad + 0.3)
    nearest_obstacle_distance(kin, [np.array([0.4, 0.1, 0.8])], distmax_m=1.0)
    np.testing.assert_array_equal(robot.data.qpos, qpos_before)
    np.testing.assert_array_equal(robot.data.mocap_pos, mocap_before)
    assert not np.array_equal(kin.data.mocap_pos, mocap_before)


def test_reused_query_equals_fresh_one_along_a_sweep(kin: ArmKinematics) -> None:
    """One `ObstacleDistanceQuery` called step after step (its buffers reused) gives what a fresh
    query gives at each step, bit for bit, while the obstacle goes in and out of reach and the arm
    moves: nothing of an earlier call leaks into a later one."""
    geoms = kin.index.arm_geoms[1:]
    query = ObstacleDistanceQuery(kin, geoms, distmax_m=0.15)
    g4 = int(kin.index.arm_geoms[3])
    q0 = kin.q_rad.copy()
    center = kin.data.geom_xpos[g4].copy()
    active = 0
    for k in range(40):
        kin.update(q0 + 0.02 * np.sin(0.3 * k + np.arange(q0.size)))
        obstacle = center + np.array([0.0, 0.05 + 0.02 * (k % 20), 0.0])
        reused = query(np.atleast_2d(obstacle))
        (fresh,) = nearest_obstacle_distance(kin, [obstacle], geoms, 0.15)
        (got,) = reused
        assert got.active == fresh.active and got.distance_m == fresh.distance_m, k
        assert got.robot_geom == fresh.robot_geom and got.robot_body == fresh.robot_body
        np.testing.assert_array_equal(got.gradient_1_per_rad, fresh.gradient_1_per_rad)
        np.testing.assert_array_equal(got.p_world_robot_m, fresh.p_world_robot_m)
        np.testing.assert_array_equal(got.p_world_obstacle_m, fresh.p_world_obstacle_m)
        active += got.active
    assert 5 < active < 40  # in and out of the influence distance


def test_compiled_query_equals_the_bindings_path(kin: ArmKinematics, kernels: str) -> None:
    """`ObstacleDistanceQuery` on the numba kernel (libmujoco called directly) gives the bindings
    path's distances, witness points, geoms and bodies bit for bit and its gradient to round-off,
    for one to three obstacles in and out of reach, penetrating, and with a non-finite position;
    the "python" setting keeps the bindings path."""
    geoms = kin.index.arm_geoms[1:]
    plain = ObstacleDistanceQuery(kin, geoms, distmax_m=0.15)
    query = ObstacleDistanceQuery(kin, geoms, distmax_m=0.15, kernels=kernels)
    assert (query._kernel is not None) == (kernels == "numba")
    rng = np.random.default_rng(3)
    q0 = kin.q_rad.copy()
    elbow = kin.data.xpos[kin.model.body("link4").id].copy()
    active = 0
    for i in range(120):
        kin.update(q0 + 0.2 * rng.standard_normal(q0.size))
        positions = elbow + rng.uniform(-0.2, 0.2, (1 + i % 3, 3))
        if i % 11 == 5:
            positions[-1, 1] = np.nan
        if i % 4 == 0:
            positions.setflags(write=False)  # as a tracker hands its samples out
        want = plain(positions)
        got = query(list(positions) if i % 5 == 1 else positions)
        assert len(got) == len(want)
        for a, b in zip(got, want, strict=True):
            assert (a.distance_m, a.robot_geom, a.robot_body, a.active) == (
                b.distance_m, b.robot_geom, b.robot_body, b.active
            )  # fmt: skip
            np.testing.assert_array_equal(a.p_world_robot_m, b.p_world_robot_m)
            np.testing.assert_array_equal(a.p_world_obstacle_m, b.p_world_obstacle_m)
            np.testing.assert_allclose(a.gradient_1_per_rad, b.gradient_1_per_rad, atol=1e-14)
            active += a.active
    assert active > 20


def test_minimum_geom_distance_equals_the_plants_truth(
    default_config: Config, kernels: str
) -> None:
    """`MinimumGeomDistance` on the plant's model and data (the interaction scenarios' logged truth)
    equals `true_obstacle_distance_m` bit for bit on either kernel path, and reads the state only."""
    from nullspace_balance.ik.distance import MinimumGeomDistance
    from nullspace_balance.sim.plant import true_obstacle_distance_m

    robot = SimulatedRobot(default_config)
    ix = robot.index
    truth = MinimumGeomDistance(
        robot.model, robot.data, ix.arm_geoms[1:], ix.obstacle_geom, 1.0, kernels=kernels
    )
    assert (truth._kernel is not None) == (kernels == "numba")
    elbow = robot.truth().p_world_elbow_m.copy()
    for k in range(30):
        robot.set_obstacle_position(elbow + np.array([0.0, 0.01 * k - 0.05, 0.02]))
        robot.wait_for_next_cycle()
        qpos = robot.data.qpos.copy()
        assert truth() == true_obstacle_distance_m(robot), k
        np.testing.assert_array_equal(robot.data.qpos, qpos)
