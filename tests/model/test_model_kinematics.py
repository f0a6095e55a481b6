"""The MJCF model against the DH table of DESIGN.md section 5, finite differences and MuJoCo warnings."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.model.build import ModelIndex, build_model
from nullspace_balance.robot import JointCommand
from nullspace_balance.sim.plant import SimulatedRobot

DH_D_M = (0.36, 0.0, 0.42, 0.0, 0.40, 0.0, 0.126)
DH_ALPHA_RAD = np.radians((-90.0, 90.0, 90.0, -90.0, -90.0, 90.0, 0.0))


def dh_forward(q: np.ndarray) -> np.ndarray:
    """Standard DH (a = 0): T_i = Rz(q_i) Tz(d_i) Rx(alpha_i); joint angles map one to one."""
    T = np.eye(4)
    for qi, di, ai in zip(q, DH_D_M, DH_ALPHA_RAD, strict=True):
        c, s, ca, sa = np.cos(qi), np.sin(qi), np.cos(ai), np.sin(ai)
        T = T @ np.array(
            [[c, -s * ca, s * sa, 0], [s, c * ca, -c * sa, 0], [0, sa, ca, di], [0, 0, 0, 1]]
        )
    return T


def test_flange_height_straight_arm(model: mujoco.MjModel) -> None:
    kin = ArmKinematics(model)
    kin.update(np.zeros(7))
    np.testing.assert_allclose(kin.flange.p_world_m, [0.0, 0.0, 1.306], atol=1e-12)


def test_forward_kinematics_matches_dh_table(model: mujoco.MjModel) -> None:
    kin = ArmKinematics(model)
    ix = ModelIndex.of(model)
    rng = np.random.default_rng(7)
    offsets = []
    for _ in range(100):
        q = rng.uniform(ix.q_min_rad, ix.q_max_rad)
        kin.update(q)
        T = dh_forward(q)
        np.testing.assert_allclose(kin.flange.p_world_m, T[:3, 3], atol=1e-9)
        offsets.append(T[:3, :3].T @ kin.flange.R_world)
    # the orientation differs from the DH frame by one constant rotation
    np.testing.assert_allclose(np.array(offsets) - offsets[0], 0.0, atol=1e-9)


def test_site_jacobians_match_finite_differences(model: mujoco.MjModel) -> None:
    kin = ArmKinematics(model)
    ix = ModelIndex.of(model)
    rng = np.random.default_rng(3)
    eps = 1e-6
    for site in (ix.flange_site, ix.elbow_site):
        for _ in range(10):
            q = rng.uniform(ix.q_min_rad, ix.q_max_rad) * 0.8
            kin.update(q)
            J = kin.site_jacobian(site)
            pose0 = kin.site_pose(site)
            J_fd = np.zeros((6, 7))
            for j in range(7):
                dq = np.zeros(7)
                dq[j] = eps
                kin.update(q + dq)
                plus = kin.site_pose(site)
                kin.update(q - dq)
                minus = kin.site_pose(site)
                J_fd[:3, j] = (plus.p_world_m - minus.p_world_m) / (2 * eps)
                # angular: vee of (dR/dq) R^T
                W = (plus.R_world - minus.R_world) / (2 * eps) @ pose0.R_world.T
                J_fd[3:, j] = [W[2, 1], W[0, 2], W[1, 0]]
            kin.update(q)
            np.testing.assert_allclose(J, J_fd, atol=1e-7)


@pytest.mark.acceptance
def test_steps_ten_seconds_without_warnings() -> None:
    config = load_config(overrides=["pendulum.locked=true"])
    robot = SimulatedRobot(config, seed=0)
    q_home = robot.truth().q_rad
    for _ in range(round(10.0 / config.control.sample_time_s)):
        robot.write(JointCommand(q_home))
        robot.wait_for_next_cycle()  # raises SimulationError on any MuJoCo warning
    assert all(w.number == 0 for w in robot.data.warning)
    assert robot.data.time >= 10.0 - 1e-9


def test_home_is_dexterous_flange_up(model: mujoco.MjModel) -> None:
    ix = ModelIndex.of(model)
    q_home = model.key("home").qpos[ix.arm_qpos]
    kin = ArmKinematics(model)
    kin.update(q_home)
    np.testing.assert_allclose(kin.flange.R_world[:, 2], [0, 0, 1], atol=1e-9)
    J = kin.flange_jacobian()[[0, 1, 3, 4, 5]]
    assert np.linalg.svd(J, compute_uv=False).min() > 0.2  # far from singular
    margin = np.minimum(q_home - ix.q_min_rad, ix.q_max_rad - q_home)
    assert margin.min() > 0.8  # rad from every joint limit


def test_rod_length_and_mass_come_from_config() -> None:
    config = load_config(overrides=["pendulum.length_m=0.9", "pendulum.mass_kg=0.3"])
    m = build_model(config)
    rod = m.body("pendulum_rod")
    assert abs(float(rod.mass[0]) - 0.3) < 1e-12
    # inertia about the pivot: m L^2 / 3
    inertia_pivot = float(rod.inertia[0]) + 0.3 * (0.9 / 2) ** 2
    assert abs(inertia_pivot - 0.3 * 0.9**2 / 3) < 1e-9
