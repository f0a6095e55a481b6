"""The Franka Emika Panda as data (DESIGN.md section 12): its MJCF fragment against the Craig DH
table and the inertial table, and its `home` against what balancing needs."""

from __future__ import annotations

import tomllib
from importlib import resources

import mujoco
import numpy as np
import pytest

_FOLDER = resources.files("nullspace_balance.model").joinpath("robots", "panda")
ROBOT = tomllib.loads(_FOLDER.joinpath("robot.toml").read_text())
ROD_MASS_KG = 0.11  # pendulum.mass_kg default

# DESIGN.md section 12, Craig (modified) DH: T_i = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(q_i) Tz(d_i)
DH_A_M = (0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088)
DH_D_M = (0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0)
DH_ALPHA_RAD = np.radians((0.0, -90.0, 90.0, 90.0, -90.0, 90.0, 90.0))
DH_FLANGE_D_M = 0.107

# DESIGN.md section 12: mass [kg], COM [m], fullinertia Ixx Iyy Izz Ixy Ixz Iyz [kg m^2]
INERTIAL = {
    "base": (0.629769, (-0.041018, -0.00014, 0.049974),
             (0.00315, 0.00388, 0.004285, 8.2904e-7, 0.00015, 8.2299e-6)),
    "link1": (4.970684, (0.003875, 0.002081, -0.04762),
              (0.70337, 0.70661, 0.009117, -0.000139, 0.006772, 0.019169)),
    "link2": (0.646926, (-0.003141, -0.02872, 0.003495),
              (0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 0.000704)),
    "link3": (3.228604, (0.027518, 0.039252, -0.066502),
              (0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805)),
    "link4": (3.587895, (-0.05317, 0.104419, 0.027454),
              (0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641)),
    "link5": (1.225946, (-0.011953, 0.041065, -0.038437),
              (0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 0.000229)),
    "link6": (1.666555, (0.060149, -0.014117, -0.010517),
              (0.001964, 0.004354, 0.005433, 0.000109, -0.001158, 0.000341)),
    "link7": (0.735522, (0.010517, -0.004252, 0.061597),
              (0.012516, 0.010027, 0.004815, -0.000428, -0.001196, -0.000741)),
}  # fmt: skip
RANGES_RAD = [(-2.8973, 2.8973), (-1.7628, 1.7628), (-2.8973, 2.8973), (-3.0718, -0.0698),
              (-2.8973, 2.8973), (-0.0175, 3.7525), (-2.8973, 2.8973)]  # fmt: skip

# measured on the shipped home (examples/find_home.py); the iiwa's home gives 0.339
SIGMA_MIN_AT_LEAST = 0.26


def standalone_model(pendulum_xml: str = "") -> mujoco.MjModel:
    """The fragment as the builder pastes it: inside <worldbody>, `${pendulum}` filled."""
    tree = _FOLDER.joinpath("arm.xml").read_text().replace("${pendulum}", pendulum_xml)
    xml = (
        '<mujoco><compiler angle="radian" autolimits="true"/>'
        '<default><geom contype="2" conaffinity="1"/></default><worldbody>'
        f'<geom name="floor" type="plane" size="3 3 0.05"/>{tree}</worldbody></mujoco>'
    )
    return mujoco.MjModel.from_xml_string(xml)


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    # the rod as what its free hinges pass to the flange: a point mass at the pivot
    return standalone_model(
        f'<inertial pos="0 0 0" mass="{ROD_MASS_KG}" diaginertia="1e-9 1e-9 1e-9"/>'
    )


def dh_flange(q: np.ndarray) -> np.ndarray:
    """4 x 4 pose of the flange from the Craig DH table."""
    T = np.eye(4)
    for qi, ai, di, alpha in zip(q, DH_A_M, DH_D_M, DH_ALPHA_RAD, strict=True):
        ca, sa, c, s = np.cos(alpha), np.sin(alpha), np.cos(qi), np.sin(qi)
        T = T @ np.array(
            [
                [c, -s, 0.0, ai],
                [s * ca, c * ca, -sa, -sa * di],
                [s * sa, c * sa, ca, ca * di],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return T @ np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, DH_FLANGE_D_M], [0, 0, 0, 1.0]])


def _forward(model: mujoco.MjModel, q: np.ndarray) -> mujoco.MjData:
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    return data


def test_names_and_ranges_match_the_spec(model: mujoco.MjModel) -> None:
    assert [model.joint(j).name for j in ROBOT["joints"]] == [f"joint{i}" for i in range(1, 8)]
    for joint, (lo, hi) in zip(ROBOT["joints"], RANGES_RAD, strict=True):
        assert tuple(model.joint(joint).range) == (lo, hi)
        np.testing.assert_array_equal(model.jnt_axis[model.joint(joint).id], [0, 0, 1])
    for link, joint in zip(ROBOT["links"], ROBOT["joints"], strict=True):
        assert model.body(link).id == model.jnt_bodyid[model.joint(joint).id]
    for geom in ROBOT["collision_geoms"]:
        assert model.geom_type[model.geom(geom).id] == mujoco.mjtGeom.mjGEOM_CAPSULE
    elbow = model.site(ROBOT["elbow_site"])
    assert elbow.bodyid == model.joint(ROBOT["joints"][ROBOT["elbow_joint"] - 1]).bodyid
    np.testing.assert_array_equal(elbow.pos, 0.0)
    base = model.geom("collision_base").id
    assert model.geom_contype[base] == 0 and model.geom_conaffinity[base] == 0
    assert model.nu == 0 and model.nsensor == 0 and model.nkey == 0  # the builder makes them


def test_forward_kinematics_matches_the_craig_dh_table(model: mujoco.MjModel) -> None:
    rng = np.random.default_rng(11)
    lo, hi = np.array(RANGES_RAD).T
    flange = model.site(ROBOT["flange_site"]).id
    for _ in range(100):
        q = rng.uniform(lo, hi)
        data = _forward(model, q)
        T = dh_flange(q)
        np.testing.assert_allclose(data.site_xpos[flange], T[:3, 3], atol=1e-9)
        np.testing.assert_allclose(data.site_xmat[flange].reshape(3, 3), T[:3, :3], atol=1e-9)


def test_dh_oracle_known_pose() -> None:
    """The oracle itself at q = 0: the flange 0.088 m forward, 0.926 m up, pointing down."""
    T = dh_flange(np.zeros(7))
    np.testing.assert_allclose(T[:3, 3], [0.088, 0.0, 0.926], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)


def test_masses_coms_and_inertias_match_the_table(model: mujoco.MjModel) -> None:
    for body, (mass, com, (ixx, iyy, izz, ixy, ixz, iyz)) in INERTIAL.items():
        b = model.body(body).id
        assert model.body_mass[b] == pytest.approx(mass, rel=1e-12)
        np.testing.assert_allclose(model.body_ipos[b], com, atol=1e-12)
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, model.body_iquat[b])
        R = R.reshape(3, 3)
        inertia = R @ np.diag(model.body_inertia[b]) @ R.T
        table = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        np.testing.assert_allclose(inertia, table, atol=1e-9)


@pytest.fixture(scope="module")
def home(model: mujoco.MjModel) -> tuple[np.ndarray, mujoco.MjData]:
    q = np.array(ROBOT["home_q_rad"])
    return q, _forward(model, q)


def test_home_flange_is_up_with_zero_yaw(
    model: mujoco.MjModel, home: tuple[np.ndarray, mujoco.MjData]
) -> None:
    _, data = home
    flange = model.site(ROBOT["flange_site"]).id
    np.testing.assert_allclose(data.site_xmat[flange].reshape(3, 3), np.eye(3), atol=1e-6)
    assert 0.5 <= data.site_xpos[flange][2] <= 0.9


def test_home_is_inside_the_limits_by_0_3_rad(home: tuple[np.ndarray, mujoco.MjData]) -> None:
    q, _ = home
    lo, hi = np.array(RANGES_RAD).T
    assert np.min(np.minimum(q - lo, hi - q)) >= 0.3


def test_home_main_task_is_well_conditioned(
    model: mujoco.MjModel, home: tuple[np.ndarray, mujoco.MjData]
) -> None:
    _, data = home
    J = np.zeros((6, model.nv))
    mujoco.mj_jacSite(model, data, J[:3], J[3:], model.site(ROBOT["flange_site"]).id)
    sigma = np.linalg.svd(J[[0, 1, 3, 4, 5]], compute_uv=False)
    assert sigma[-1] >= SIGMA_MIN_AT_LEAST


def test_home_elbow_is_clear_of_base_and_floor(
    model: mujoco.MjModel, home: tuple[np.ndarray, mujoco.MjData]
) -> None:
    _, data = home
    fromto = np.zeros(6)
    for link in (3, 4, 5):
        for other in ("floor", "collision_base"):
            distance = mujoco.mj_geomDistance(
                model, data, model.geom(f"collision_link{link}").id, model.geom(other).id, 1.0,
                fromto,
            )  # fmt: skip
            assert distance >= 0.1, (link, other)


def test_home_static_load_and_push_are_far_inside_the_torque_limits(
    model: mujoco.MjModel, home: tuple[np.ndarray, mujoco.MjData]
) -> None:
    q, data = home
    limits = np.array(ROBOT["torque_limits_nm"])
    gravity = data.qfrc_bias.copy()  # zero velocity: the arm's and the rod's weight
    # the rod's share, checked against J^T m g at the flange
    J = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, J, None, model.site(ROBOT["flange_site"]).id)
    without_rod = standalone_model()
    gravity_arm = _forward(without_rod, q).qfrc_bias
    np.testing.assert_allclose(gravity - gravity_arm, J.T @ [0, 0, ROD_MASS_KG * 9.81], atol=1e-9)
    # a 20 N push in any direction on the push point, or at the flange
    body = model.body(ROBOT["push_body"]).id
    point = data.xpos[body] + data.xmat[body].reshape(3, 3) @ np.array(ROBOT["push_point_m"])
    J_push = np.zeros((3, model.nv))
    mujoco.mj_jac(model, data, J_push, None, point, body)
    worst = 20.0 * np.linalg.norm(J_push, axis=0) + 20.0 * np.linalg.norm(J, axis=0)
    assert np.all(np.abs(gravity) + worst <= 0.6 * limits)
    assert np.all(np.abs(gravity[4:]) + worst[4:] <= 0.5 * limits[4:])  # the 12 Nm wrist


def test_push_point_is_on_the_push_body_surface(model: mujoco.MjModel) -> None:
    """On the capsule's surface (distance from its axis = its radius), within its length."""
    geom = model.geom(ROBOT["collision_geoms"][ROBOT["links"].index(ROBOT["push_body"])]).id
    assert model.geom_bodyid[geom] == model.body(ROBOT["push_body"]).id
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, model.geom_quat[geom])
    local = R.reshape(3, 3).T @ (np.array(ROBOT["push_point_m"]) - model.geom_pos[geom])
    radius, half_length = model.geom_size[geom][:2]
    assert np.hypot(local[0], local[1]) == pytest.approx(radius, abs=1e-9)
    assert abs(local[2]) <= half_length
