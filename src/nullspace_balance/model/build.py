"""Build the MuJoCo model of the arm + pendulum scene from the validated configuration.

The robot (DESIGN.md section 5) is a fixed MJCF template, `scene.xml`; rod length, mass, the physics
step and the pendulum lock come from the configuration, so no model file is edited by hand.
"""

from __future__ import annotations

import math
import string
from dataclasses import dataclass
from importlib import resources

import mujoco
import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.model import names

OBSTACLE_PARK_POSITION_M = (5.0, 5.0, 0.5)


def _template() -> string.Template:
    text = resources.files("nullspace_balance.model").joinpath("scene.xml").read_text()
    return string.Template(text)


def scene_xml(config: Config, *, obstacle_radius_m: float = 0.05) -> str:
    """The MJCF text of the scene for `config`."""
    rod = config.pendulum
    mass = rod.mass_kg
    length = rod.length_m
    xml = _template().substitute(
        timestep_s=repr(config.sim.timestep_s),
        gravity_m_s2=repr(config.sim.gravity_m_s2),
        rod_length_m=repr(length),
        half_length_m=repr(length / 2.0),
        rod_mass_kg=repr(mass),
        rod_transverse_inertia_kg_m2=repr(mass * length**2 / 12.0),
        rod_axial_inertia_kg_m2=repr(mass * rod.radius_m**2 / 2.0),
        rod_radius_m=repr(rod.radius_m),
        initial_alpha_rad=repr(0.0 if rod.locked else math.radians(rod.initial_alpha_deg)),
        initial_beta_rad=repr(0.0 if rod.locked else math.radians(rod.initial_beta_deg)),
        obstacle_x_m=repr(OBSTACLE_PARK_POSITION_M[0]),
        obstacle_y_m=repr(OBSTACLE_PARK_POSITION_M[1]),
        obstacle_z_m=repr(OBSTACLE_PARK_POSITION_M[2]),
        obstacle_radius_m=repr(obstacle_radius_m),
        lock_active="true" if rod.locked else "false",
        lock_timeconst_s=repr(2.0 * config.sim.timestep_s),
    )
    return xml


def build_model(
    config: Config, *, mass_scale: float = 1.0, rod_as_pivot_load: bool = False
) -> mujoco.MjModel:
    """Compile the scene.

    `mass_scale` != 1 gives a deliberately wrong nominal model (link masses). `rod_as_pivot_load`
    moves the rod's mass to the pivot with no inertia: the load a free two-hinge joint actually
    passes to the flange (a force, never a moment). A nominal model for inverse dynamics must use
    it; a rigid rod would feed forward moments of m a h on the wrist that the hinges never transmit.
    """
    model = mujoco.MjModel.from_xml_string(scene_xml(config))
    if rod_as_pivot_load:
        rod = model.body(names.PENDULUM_BODY).id
        model.body_ipos[rod] = 0.0
        model.body_inertia[rod] = 1e-9
    if mass_scale != 1.0:
        for link in names.ARM_LINKS:
            body_id = model.body(link).id
            model.body_mass[body_id] *= mass_scale
            model.body_inertia[body_id] *= mass_scale
    return model


def build_nominal_model(config: Config, *, mass_scale: float = 1.0) -> mujoco.MjModel:
    """The model a robot's inverse dynamics should use: the rod as what it passes to the flange, a
    pure force at the pivot while its hinges are free, a rigid payload while it is locked."""
    return build_model(config, mass_scale=mass_scale, rod_as_pivot_load=not config.pendulum.locked)


@dataclass(frozen=True, eq=False)
class ModelIndex:
    """Addresses of the named elements in a compiled model (resolved once, used in the hot loop)."""

    arm_qpos: np.ndarray  # (7,) qpos addresses of the arm joints
    arm_dof: np.ndarray  # (7,) dof addresses of the arm joints
    pendulum_qpos: np.ndarray  # (2,) alpha, beta
    pendulum_dof: np.ndarray  # (2,)
    encoder_adr: np.ndarray  # (7,) sensordata addresses
    velocity_adr: np.ndarray
    torque_adr: np.ndarray
    tilt_adr: np.ndarray  # (2,)
    flange_site: int
    elbow_site: int
    pendulum_body: int
    obstacle_body: int
    obstacle_mocap: int
    obstacle_geom: int
    arm_geoms: np.ndarray  # collision geoms of links 1-7
    obstacle_mocaps: np.ndarray  # mocap ids of all obstacle bodies (names.OBSTACLE_BODIES)
    obstacle_geoms: np.ndarray  # their sphere geoms
    q_min_rad: np.ndarray
    q_max_rad: np.ndarray

    @staticmethod
    def of(model: mujoco.MjModel) -> ModelIndex:
        """Resolve every name of `names` in `model`."""

        def sensor_adr(prefix: str, count: int) -> np.ndarray:
            return np.array(
                [model.sensor_adr[model.sensor(f"{prefix}{i}").id] for i in range(1, count + 1)]
            )

        arm = [model.joint(n) for n in names.ARM_JOINTS]
        pend = [model.joint(n) for n in names.PENDULUM_JOINTS]
        obstacle_body = model.body(names.OBSTACLE_BODY).id
        return ModelIndex(
            arm_qpos=np.array([int(j.qposadr[0]) for j in arm]),
            arm_dof=np.array([int(j.dofadr[0]) for j in arm]),
            pendulum_qpos=np.array([int(j.qposadr[0]) for j in pend]),
            pendulum_dof=np.array([int(j.dofadr[0]) for j in pend]),
            encoder_adr=sensor_adr("encoder", 7),
            velocity_adr=sensor_adr("velocity", 7),
            torque_adr=sensor_adr("torque", 7),
            tilt_adr=np.array(
                [model.sensor_adr[model.sensor(n).id] for n in ("tilt_alpha", "tilt_beta")]
            ),
            flange_site=model.site(names.FLANGE_SITE).id,
            elbow_site=model.site(names.ELBOW_SITE).id,
            pendulum_body=model.body(names.PENDULUM_BODY).id,
            obstacle_body=obstacle_body,
            obstacle_mocap=int(model.body_mocapid[obstacle_body]),
            obstacle_geom=model.geom(names.OBSTACLE_GEOM).id,
            arm_geoms=np.array([model.geom(f"{names.ARM_GEOM_PREFIX}{i}").id for i in range(1, 8)]),
            obstacle_mocaps=np.array(
                [int(model.body_mocapid[model.body(b).id]) for b in names.OBSTACLE_BODIES]
            ),
            obstacle_geoms=np.array([model.geom(g).id for g in names.OBSTACLE_GEOMS]),
            q_min_rad=np.array([float(j.range[0]) for j in arm]),
            q_max_rad=np.array([float(j.range[1]) for j in arm]),
        )


# Joint velocity and torque limits (DESIGN.md section 5), not expressible in MJCF joint ranges.
JOINT_VELOCITY_LIMITS_RAD_S = np.radians([85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0])
JOINT_TORQUE_LIMITS_NM = np.array([320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0])


def home_qpos(model: mujoco.MjModel) -> np.ndarray:
    """Full qpos of the `home` keyframe (arm + pendulum angles)."""
    return np.array(model.key(names.HOME_KEY).qpos, dtype=float)
