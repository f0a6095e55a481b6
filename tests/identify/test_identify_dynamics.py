"""Inertial parameters, friction and offsets from the joint torque sensors (DESIGN.md sec. 13).

The regressor is checked against MuJoCo's own inverse dynamics (an independent oracle: the model is
rebuilt through `apply_link_parameters`, not the regressor's own mapping); the experiment runs on
a plant whose links are off by up to 10 % through a wrapper that exposes only the RobotInterface,
and its result is compared with the plant's truth.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from nullspace_balance.config import Config, NominalModelConfig, load_config
from nullspace_balance.identify import IdentificationResult, identify_robot
from nullspace_balance.identify.regressor import (
    ArmRegressor,
    base_parameters,
    com_inertia_from_parameters,
    consistency_violations,
    link_parameters,
    parameters_from_com_inertia,
)
from nullspace_balance.model.build import (
    ModelIndex,
    apply_link_parameters,
    build_nominal_model,
    robot_spec,
)
from nullspace_balance.robot import JointCommand, RobotDescription, SensorFrame
from nullspace_balance.sim.plant import SimulatedRobot


@pytest.fixture(scope="module")
def locked() -> Config:
    return load_config(overrides=["pendulum.locked=true"])


@pytest.fixture(scope="module")
def regressor(locked: Config) -> ArmRegressor:
    spec = robot_spec(locked)
    return ArmRegressor(build_nominal_model(locked), spec.joints, spec.links)


def _random_states(n: int, count: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    return (
        rng.uniform(-2.0, 2.0, (count, n)),
        rng.normal(0.0, 1.5, (count, n)),
        rng.normal(0.0, 4.0, (count, n)),
    )


def _mj_inverse(
    model: mujoco.MjModel, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray
) -> np.ndarray:
    """Arm torques of plain mj_inverse (rod hinges at zero, no constraints)."""
    model = model.__copy__()
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    data = mujoco.MjData(model)
    ix = ModelIndex.of(model)
    out = np.empty(q.shape)
    for k in range(q.shape[0]):
        data.qpos[:] = 0.0
        data.qvel[:] = 0.0
        data.qacc[:] = 0.0
        data.qpos[ix.arm_qpos] = q[k]
        data.qvel[ix.arm_dof] = qd[k]
        data.qacc[ix.arm_dof] = qdd[k]
        mujoco.mj_inverse(model, data)
        out[k] = data.qfrc_inverse[ix.arm_dof]
    return out


def test_regressor_reproduces_mj_inverse_for_any_link_parameters(
    locked: Config, regressor: ArmRegressor
) -> None:
    """tau = Y pi + tau_payload to 1e-9 Nm, at the nominal pi and at a perturbed (consistent) one
    written into a fresh model by the spine's apply_link_parameters."""
    q, qd, qdd = _random_states(regressor.n_joints, 25, seed=3)
    Y, payload = regressor.regressor(q, qd, qdd)
    nominal = build_nominal_model(locked)
    assert (
        np.max(np.abs(Y @ regressor.pi_nominal + payload - _mj_inverse(nominal, q, qd, qdd))) < 1e-9
    )
    rng = np.random.default_rng(7)
    masses, coms, inertias, pis = [], [], [], []
    for p in regressor.pi_nominal.reshape(-1, 10):
        m, c, inertia = com_inertia_from_parameters(p)
        m2 = m * rng.uniform(0.85, 1.15)
        c2 = c + rng.uniform(-0.02, 0.02, 3)
        i2 = inertia * rng.uniform(0.9, 1.1)
        masses.append(m2)
        coms.append(c2.tolist())
        inertias.append(i2.tolist())
        pis.append(parameters_from_com_inertia(m2, c2, i2))
    perturbed = build_nominal_model(locked)
    empty = NominalModelConfig(
        link_mass_kg=masses,
        link_com_m=coms,
        link_inertia_kg_m2=inertias,
        joint_friction_viscous_nm_s_rad=[],
        joint_friction_coulomb_nm=[],
        torque_offset_nm=[],
    )
    apply_link_parameters(perturbed, robot_spec(locked), empty)
    tau = _mj_inverse(perturbed, q, qd, qdd)
    assert np.max(np.abs(tau - _mj_inverse(nominal, q, qd, qdd))) > 0.1  # the change matters
    assert np.max(np.abs(Y @ np.concatenate(pis) + payload - tau)) < 1e-9


def test_payload_is_the_locked_rod_alone(locked: Config, regressor: ArmRegressor) -> None:
    """tau_payload = what the model gives with massless arm links (only the rod left)."""
    q, qd, qdd = _random_states(regressor.n_joints, 10, seed=5)
    _, payload = regressor.regressor(q, qd, qdd)
    massless = build_nominal_model(locked)
    for link in robot_spec(locked).links:
        b = massless.body(link).id
        massless.body_mass[b] = 0.0
        massless.body_inertia[b] = 0.0
    assert np.max(np.abs(payload - _mj_inverse(massless, q, qd, qdd))) < 1e-9
    assert np.max(np.abs(payload)) > 0.1  # the 0.11 kg rod at ~1.3 m does show


def test_base_parameters_reproduce_the_torques_of_every_parameter_set(
    regressor: ArmRegressor,
) -> None:
    """Y pi = Y_b (B pi) for arbitrary pi (the dependent columns are exact combinations), the base
    regressor has full column rank, and the unidentifiable parameters have zero columns (link 1
    only turns about the vertical: its mass and first moments do no work)."""
    q, qd, qdd = _random_states(regressor.n_joints, 60, seed=11)
    Y, _ = regressor.regressor(q, qd, qdd)
    base = base_parameters(Y, regressor.parameter_names)
    q2, qd2, qdd2 = _random_states(regressor.n_joints, 20, seed=12)  # other states
    Y2, _ = regressor.regressor(q2, qd2, qdd2)
    pi = np.random.default_rng(1).normal(size=regressor.n_parameters)
    assert np.max(np.abs(Y2 @ pi - base.reduce(Y2) @ (base.projection @ pi))) < 1e-8
    Yb = base.reduce(Y).reshape(-1, base.rank)
    assert np.linalg.matrix_rank(Yb) == base.rank
    assert base.rank == 43  # 70 - 27: the known count for a 7R arm with a vertical first axis
    described = base.describe()
    for name in ("link1.m", "link1.mc_x", "link1.mc_z", "link2.m"):
        assert name in described["not_identifiable"]
        assert np.max(np.abs(Y2[..., regressor.parameter_names.index(name)])) < 1e-9
    assert "link1.I_zz" in described["identifiable_in_combination"]


def test_consistency_check_catches_each_violation() -> None:
    ok = parameters_from_com_inertia(
        2.0, np.array([0.0, 0.01, 0.1]), np.array([0.02, 0.02, 0.01, 0, 0, 0])
    )
    assert consistency_violations(ok, "ok") == []
    negative = ok.copy()
    negative[0] = -1.0
    assert "mass" in consistency_violations(negative, "l")[0]
    not_pd = parameters_from_com_inertia(2.0, np.zeros(3), np.array([0.02, -0.001, 0.01, 0, 0, 0]))
    assert any("positive definite" in v for v in consistency_violations(not_pd, "l"))
    thin = parameters_from_com_inertia(2.0, np.zeros(3), np.array([0.01, 0.01, 0.03, 0, 0, 0]))
    assert any("triangle" in v for v in consistency_violations(thin, "l"))


def test_link_parameters_round_trip_through_mujoco(locked: Config) -> None:
    """The 10 parameters read from a model, written into another and read again are unchanged
    (body_inertia is principal in the body_iquat frame: the tensor is rotated back)."""
    model = build_nominal_model(locked)
    spec = robot_spec(locked)
    for link in spec.links:
        b = model.body(link).id
        pi = link_parameters(model, b)
        m, c, inertia = com_inertia_from_parameters(pi)
        assert m == pytest.approx(model.body_mass[b])
        assert np.allclose(c, model.body_ipos[b])
        assert np.allclose(parameters_from_com_inertia(m, c, inertia), pi, atol=1e-14)


# --- the experiment, through the RobotInterface only -----------------------------------------

MASS_ERROR = ["pendulum.locked=true", "plant.link_mass_error_percent=10"]
SHORT = [  # a 2.5 s excitation period keeps the closed loop to a few seconds of simulated time
    "identify.dynamics_base_frequency_hz=0.4",
    "identify.dynamics_ramp_s=0.4",
    "identify.rest_s=0.3",
    "identify.dynamics_candidates=6",
]


class InterfaceOnly:
    """A robot seen only through the RobotInterface: no model, data or truth to peek at."""

    __slots__ = ("_description", "_read", "_wait", "_write")

    def __init__(self, robot: SimulatedRobot) -> None:
        self._description = robot.description
        self._read = robot.read
        self._write = robot.write
        self._wait = robot.wait_for_next_cycle

    @property
    def description(self) -> RobotDescription:
        return self._description

    def read(self) -> SensorFrame:
        return self._read()

    def write(self, command: JointCommand) -> None:
        self._write(command)

    def wait_for_next_cycle(self) -> None:
        self._wait()


@pytest.fixture(scope="module")
def plant_config() -> Config:
    return load_config(overrides=[*MASS_ERROR, *SHORT])


@pytest.fixture(scope="module")
def plant(plant_config: Config) -> SimulatedRobot:
    return SimulatedRobot(plant_config, seed=0)


@pytest.fixture(scope="module")
def identified(plant_config: Config, plant: SimulatedRobot) -> IdentificationResult:
    wrapper = InterfaceOnly(plant)
    for hidden in ("model", "data", "truth", "imperfections", "reset"):
        assert not hasattr(wrapper, hidden)
    return identify_robot(
        wrapper,
        plant_config,
        frequencies_hz=(1.0, 2.0, 3.0),
        amplitudes_m=(0.01,),
        cycles=1,
        check_compensation=False,
    )


@pytest.mark.acceptance
def test_identified_model_predicts_the_plant_five_times_better(
    identified: IdentificationResult, plant: SimulatedRobot, plant_config: Config
) -> None:
    """On the validation trajectory: sensed torque RMS error of the identified model below a fifth
    of the nominal model's; and against the plant's true rigid-body torques (its own parameters,
    read from the simulator) likewise."""
    d = identified.dynamics
    # acceptance: below a fifth; measured 0.050 (regression guard at twice that)
    assert d.validation_rms_ratio < 0.1, (
        d.validation_rms_identified_nm,
        d.validation_rms_nominal_nm,
    )
    spec = robot_spec(plant_config)
    truth = ArmRegressor(plant.model, spec.joints, spec.links)
    states = (d.validation_q_rad, d.validation_qd_rad_s, d.validation_qdd_rad_s2)
    Y, payload = truth.regressor(*states)
    tau_true = Y @ truth.pi_nominal + payload
    tau_id = Y @ d.pi_identified + payload
    tau_nom = Y @ d.pi_nominal + payload
    rms_id = np.sqrt(np.mean((tau_id - tau_true) ** 2))
    rms_nom = np.sqrt(np.mean((tau_nom - tau_true) ** 2))
    assert rms_id < 0.1 * rms_nom, (rms_id, rms_nom)  # measured 0.021 vs 0.637 Nm
    assert d.base.rank == 43
    assert d.cond_base_regressor < 3e3  # measured 1671
    assert d.fit_relative_residual < 0.003  # measured 0.0013


@pytest.mark.acceptance
def test_friction_and_offsets_are_recovered(
    identified: IdentificationResult, plant: SimulatedRobot
) -> None:
    """Motor side: viscous, Coulomb, rotor inertia; the sensor offsets within a few 0.01 Nm
    (tolerances: about twice the largest errors measured at this trajectory length: viscous
    0.13 Nm s/rad, Coulomb 0.05 Nm, rotor inertia 0.024 kg m^2, offsets 0.036 Nm)."""
    d = identified.dynamics
    imp = plant.imperfections
    assert d.friction is not None and d.offset_source == "motor side"
    assert np.max(np.abs(np.array(d.friction.viscous_nm_s_rad) - imp.viscous_nm_s_rad)) < 0.25
    assert np.max(np.abs(np.array(d.friction.coulomb_nm) - imp.coulomb_nm)) < 0.1
    assert np.max(np.abs(np.array(d.friction.armature_kg_m2) - imp.armature_kg_m2)) < 0.04
    assert np.max(np.abs(d.torque_offset_nm - imp.torque_offset_nm)) < 0.07
    assert np.max(np.abs(d.rest_offset_nm - imp.torque_offset_nm)) < 0.07


@pytest.mark.acceptance
def test_identified_links_are_physical_and_the_file_round_trips(
    identified: IdentificationResult, plant_config: Config, tmp_path: Path
) -> None:
    """The written TOML loads with load_config; the controller's model built from it carries the
    identified parameters (to rounding), the offsets and friction are those identified."""
    d = identified.dynamics
    assert d.consistency == ()
    path = identified.write_toml(tmp_path / "identified.toml")
    loaded = load_config(path, ["pendulum.locked=true"])
    assert loaded.robot.name == identified.robot_name
    assert loaded.nominal_model.torque_offset_nm == pytest.approx(d.torque_offset_nm.tolist())
    assert d.friction is not None
    assert loaded.nominal_model.joint_friction_coulomb_nm == pytest.approx(
        [max(0.0, c) for c in d.friction.coulomb_nm]
    )
    assert loaded.joint_control == plant_config.joint_control
    spec = robot_spec(loaded)
    rebuilt = ArmRegressor(build_nominal_model(loaded), spec.joints, spec.links)
    assert np.max(np.abs(rebuilt.pi_nominal - d.pi_identified)) < 1e-9
    assert load_config(path).compensation.enabled == identified.cartesian.acceptable
