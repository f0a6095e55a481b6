"""Assemble the MuJoCo scene from the validated configuration and the robot's spec.

The scene template `scene.xml` holds what every arm shares (floor, obstacles, the pendulum lock); the
arm is pasted from `robots/<name>/arm.xml` (`spec.py`), the rod (length, mass from the configuration)
is mounted at its flange, and one motor, encoder, velocity and link-side torque sensor per joint is
generated from the spec. No model file is edited by hand.
"""

from __future__ import annotations

import math
import string
from dataclasses import dataclass
from importlib import resources

import mujoco
import numpy as np

from nullspace_balance.config import Config, NominalModelConfig
from nullspace_balance.errors import ConfigError
from nullspace_balance.model import names
from nullspace_balance.model.spec import RobotSpec, load_robot_spec

OBSTACLE_PARK_POSITION_M = (5.0, 5.0, 0.5)
START_UPRIGHT_TOLERANCE_DEG = (
    10.0  # robot.initial_q_rad: the flange's z axis within this of world z
)
# Mechanical stops of the rod's two hinges: a fallen rod rests against them. Without them the rod
# can fall through 90 deg about one hinge, where the other hinge's axis lies along the rod and sees
# only the rod's axial inertia (m r^2 / 2, ~1e-6 kg m^2): a gimbal lock that diverges the physics
# (found by the fault campaign on the Panda). Far beyond the fall threshold: inactive while balancing.
PENDULUM_HINGE_STOP_DEG = 80.0
START_LIMIT_MARGIN_RAD = 0.2  # robot.initial_q_rad: at least this far inside every joint range

_PENDULUM = string.Template(
    """
                      <joint name="pendulum_alpha" axis="1 0 0" range="-${hinge_stop_rad} ${hinge_stop_rad}"/>
                      <joint name="pendulum_beta" axis="0 1 0" range="-${hinge_stop_rad} ${hinge_stop_rad}"/>
                      <inertial pos="0 0 ${half_length_m}" mass="${rod_mass_kg}"
                                diaginertia="${rod_transverse_inertia_kg_m2} ${rod_transverse_inertia_kg_m2} ${rod_axial_inertia_kg_m2}"/>
                      <geom name="pendulum_geom" type="cylinder" fromto="0 0 0 0 0 ${rod_length_m}" size="${rod_radius_m}"
                            contype="0" conaffinity="0" rgba="0.8 0.2 0.2 1"/>
                      <site name="pendulum_tip" pos="0 0 ${rod_length_m}" size="0.012" rgba="0.8 0.2 0.2 1"/>
                """
)


def robot_spec(config: Config) -> RobotSpec:
    """The spec of the configured arm (`robot.name`)."""
    return load_robot_spec(config.robot.name)


def _template() -> string.Template:
    text = resources.files("nullspace_balance.model").joinpath("scene.xml").read_text()
    return string.Template(text)


def _numbers(values: np.ndarray) -> str:
    return " ".join(repr(float(v)) for v in values)


def scene_xml(config: Config, *, obstacle_radius_m: float = 0.05, plant_rod: bool = False) -> str:
    """The MJCF text of the scene for `config`; `plant_rod`: the rod as simulated (`[plant]`'s rod
    errors applied to the design `[pendulum]`), not as designed."""
    spec = robot_spec(config)
    rod = config.pendulum
    mass = config.plant.rod_mass_kg(rod.mass_kg) if plant_rod else rod.mass_kg
    length = config.plant.rod_length_m(rod.length_m) if plant_rod else rod.length_m
    pendulum = _PENDULUM.substitute(
        half_length_m=repr(length / 2.0),
        rod_mass_kg=repr(mass),
        rod_transverse_inertia_kg_m2=repr(mass * length**2 / 12.0),
        rod_axial_inertia_kg_m2=repr(mass * rod.radius_m**2 / 2.0),
        rod_length_m=repr(length),
        rod_radius_m=repr(rod.radius_m),
        hinge_stop_rad=repr(math.radians(PENDULUM_HINGE_STOP_DEG)),
    )
    arm = string.Template(spec.arm_xml).substitute(pendulum=pendulum)
    actuators = "\n".join(
        f'    <motor name="{names.MOTOR_PREFIX}{i}" joint="{joint}" ctrlrange="{-tau!r} {tau!r}"/>'
        for i, (joint, tau) in enumerate(zip(spec.joints, spec.tau_max_nm.tolist(), strict=True), 1)
    )
    sensors = "\n".join(
        f'    <{kind} name="{prefix}{i}" joint="{joint}"/>'
        for kind, prefix in (
            ("jointpos", names.ENCODER_PREFIX),
            ("jointvel", names.VELOCITY_PREFIX),
            ("jointactuatorfrc", names.TORQUE_PREFIX),
        )
        for i, joint in enumerate(spec.joints, 1)
    )
    return _template().substitute(
        robot_name=spec.name,
        timestep_s=repr(config.sim.timestep_s),
        gravity_m_s2=repr(config.sim.gravity_m_s2),
        arm=arm,
        home_qpos=_numbers(spec.home_q_rad),
        initial_alpha_rad=repr(0.0 if rod.locked else math.radians(rod.initial_alpha_deg)),
        initial_beta_rad=repr(0.0 if rod.locked else math.radians(rod.initial_beta_deg)),
        obstacle_x_m=repr(OBSTACLE_PARK_POSITION_M[0]),
        obstacle_y_m=repr(OBSTACLE_PARK_POSITION_M[1]),
        obstacle_z_m=repr(OBSTACLE_PARK_POSITION_M[2]),
        obstacle_radius_m=repr(obstacle_radius_m),
        lock_active="true" if rod.locked else "false",
        lock_timeconst_s=repr(2.0 * config.sim.timestep_s),
        actuators=actuators,
        sensors=sensors,
    )


def build_model(
    config: Config,
    *,
    mass_scale: float = 1.0,
    rod_as_pivot_load: bool = False,
    plant_rod: bool = False,
) -> mujoco.MjModel:
    """Compile the scene with the arm's published parameters.

    `mass_scale` != 1 gives a deliberately wrong model (link masses). `rod_as_pivot_load` moves the
    rod's mass to the pivot with no inertia: the load a free two-hinge joint actually passes to the
    flange (a force, never a moment). A nominal model for inverse dynamics must use it; a rigid rod
    would feed forward moments of m a h on the wrist that the hinges never transmit.
    `plant_rod`: the simulated rod (the plant's model), see `scene_xml`.
    """
    model = mujoco.MjModel.from_xml_string(scene_xml(config, plant_rod=plant_rod))
    if rod_as_pivot_load:
        rod = model.body(names.PENDULUM_BODY).id
        model.body_ipos[rod] = 0.0
        model.body_inertia[rod] = 1e-9
    if mass_scale != 1.0:
        for link in robot_spec(config).links:
            body_id = model.body(link).id
            model.body_mass[body_id] *= mass_scale
            model.body_inertia[body_id] *= mass_scale
    return model


def build_nominal_model(
    config: Config, *, mass_scale: float = 1.0, identified: bool = True
) -> mujoco.MjModel:
    """The controller's dynamic model of the robot: the published link parameters, replaced by the
    identified ones of `[nominal_model]` where given (unless `identified` is False: the robot's own
    joint controller knows only the published ones), with the rod as what it passes to the flange
    (a pure force at the pivot while its hinges are free, a rigid payload while it is locked)."""
    model = build_model(config, mass_scale=mass_scale, rod_as_pivot_load=not config.pendulum.locked)
    if identified:
        apply_link_parameters(model, robot_spec(config), config.nominal_model)
    return model


def apply_link_parameters(
    model: mujoco.MjModel, spec: RobotSpec, params: NominalModelConfig
) -> None:
    """Write identified link masses, COMs and inertia tensors (about the COM, link axes) into
    `model` (MuJoCo stores the principal inertia and its frame: the tensor is diagonalised)."""
    for i, link in enumerate(spec.links):
        body = model.body(link).id
        if params.link_mass_kg:
            model.body_mass[body] = params.link_mass_kg[i]
        if params.link_com_m:
            model.body_ipos[body] = params.link_com_m[i]
        if params.link_inertia_kg_m2:
            ixx, iyy, izz, ixy, ixz, iyz = params.link_inertia_kg_m2[i]
            tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
            set_inertia_tensor(model, body, tensor)
    if params.link_mass_kg or params.link_com_m or params.link_inertia_kg_m2:
        data = mujoco.MjData(model)
        mujoco.mj_setConst(model, data)


def set_inertia_tensor(model: mujoco.MjModel, body_id: int, tensor_kg_m2: np.ndarray) -> None:
    """Write a body's inertia tensor (about its COM, body axes) as MuJoCo stores it: the principal
    moments in `body_inertia` and their axes as `body_iquat` (a right-handed frame)."""
    principal, axes = np.linalg.eigh(tensor_kg_m2)
    if np.linalg.det(axes) < 0.0:
        axes[:, 0] = -axes[:, 0]
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(axes).reshape(-1))
    model.body_inertia[body_id] = principal
    model.body_iquat[body_id] = quat


@dataclass(frozen=True, eq=False)
class ModelIndex:
    """Addresses of the named elements in a compiled scene (resolved once, used in the hot loop)."""

    robot: str  # the arm's spec name
    n_joints: int
    arm_qpos: np.ndarray  # (n,) qpos addresses of the arm joints
    arm_dof: np.ndarray  # (n,) dof addresses of the arm joints
    arm_bodies: np.ndarray  # (n,) the body each joint moves
    pendulum_qpos: np.ndarray  # (2,) alpha, beta
    pendulum_dof: np.ndarray  # (2,)
    encoder_adr: np.ndarray  # (n,) sensordata addresses
    velocity_adr: np.ndarray
    torque_adr: np.ndarray
    tilt_adr: np.ndarray  # (2,)
    flange_site: int
    elbow_site: int
    pendulum_body: int
    obstacle_body: int
    obstacle_mocap: int
    obstacle_geom: int
    arm_geoms: np.ndarray  # collision geoms of the arm's links
    obstacle_mocaps: np.ndarray  # mocap ids of all obstacle bodies (names.OBSTACLE_BODIES)
    obstacle_geoms: np.ndarray  # their sphere geoms
    q_min_rad: np.ndarray
    q_max_rad: np.ndarray

    @staticmethod
    def of(model: mujoco.MjModel) -> ModelIndex:
        """Resolve every name of the scene and of its robot's spec in `model`."""
        spec = load_robot_spec(scene_robot_name(model))
        n = spec.n_joints

        def sensor_adr(prefix: str, count: int) -> np.ndarray:
            return np.array(
                [model.sensor_adr[model.sensor(f"{prefix}{i}").id] for i in range(1, count + 1)]
            )

        arm = [model.joint(j) for j in spec.joints]
        pend = [model.joint(j) for j in names.PENDULUM_JOINTS]
        obstacle_body = model.body(names.OBSTACLE_BODY).id
        return ModelIndex(
            robot=spec.name,
            n_joints=n,
            arm_qpos=np.array([int(j.qposadr[0]) for j in arm]),
            arm_dof=np.array([int(j.dofadr[0]) for j in arm]),
            arm_bodies=np.array([model.body(b).id for b in spec.links]),
            pendulum_qpos=np.array([int(j.qposadr[0]) for j in pend]),
            pendulum_dof=np.array([int(j.dofadr[0]) for j in pend]),
            encoder_adr=sensor_adr(names.ENCODER_PREFIX, n),
            velocity_adr=sensor_adr(names.VELOCITY_PREFIX, n),
            torque_adr=sensor_adr(names.TORQUE_PREFIX, n),
            tilt_adr=np.array([model.sensor_adr[model.sensor(s).id] for s in names.TILT_SENSORS]),
            flange_site=model.site(spec.flange_site).id,
            elbow_site=model.site(spec.elbow_site).id,
            pendulum_body=model.body(names.PENDULUM_BODY).id,
            obstacle_body=obstacle_body,
            obstacle_mocap=int(model.body_mocapid[obstacle_body]),
            obstacle_geom=model.geom(names.OBSTACLE_GEOM).id,
            arm_geoms=np.array([model.geom(g).id for g in spec.collision_geoms]),
            obstacle_mocaps=np.array(
                [int(model.body_mocapid[model.body(b).id]) for b in names.OBSTACLE_BODIES]
            ),
            obstacle_geoms=np.array([model.geom(g).id for g in names.OBSTACLE_GEOMS]),
            q_min_rad=np.array([float(j.range[0]) for j in arm]),
            q_max_rad=np.array([float(j.range[1]) for j in arm]),
        )


def scene_robot_name(model: mujoco.MjModel) -> str:
    """The robot a compiled scene was built for (its `robot` custom text)."""
    text = model.text(names.ROBOT_TEXT) if hasattr(model, "text") else None
    if text is not None:  # pragma: no cover - newer bindings
        return str(text.data)
    for i in range(model.ntext):
        if model.names[model.name_textadr[i] :].split(b"\0", 1)[0].decode() == names.ROBOT_TEXT:
            adr, size = int(model.text_adr[i]), int(model.text_size[i])
            return bytes(model.text_data[adr : adr + size - 1]).decode()
    raise ConfigError("this MuJoCo model was not built by model.build (no 'robot' custom text)")


def home_qpos(model: mujoco.MjModel) -> np.ndarray:
    """Full qpos of the `home` keyframe (arm + pendulum angles)."""
    return np.array(model.key(names.HOME_KEY).qpos, dtype=float)


def start_qpos(config: Config, model: mujoco.MjModel) -> np.ndarray:
    """Full qpos a run starts from: `home`, with the arm at `robot.initial_q_rad` when given."""
    qpos = home_qpos(model)
    if config.robot.initial_q_rad:
        qpos[ModelIndex.of(model).arm_qpos] = config.robot.initial_q_rad
    return qpos


def check_start_configuration(config: Config) -> None:
    """Refuse a `robot.initial_q_rad` the balancing cannot start from (ConfigError naming why): the
    flange must point up within START_UPRIGHT_TOLERANCE_DEG and every joint must be at least
    START_LIMIT_MARGIN_RAD inside its range."""
    spec = robot_spec(config)
    q = config.robot.initial_q_rad
    if not q:
        return
    if len(q) != spec.n_joints:
        raise ConfigError(
            f"robot.initial_q_rad: {spec.n_joints} joint angles required for {spec.name}, got {len(q)}"
        )
    model = build_model(config)
    ix = ModelIndex.of(model)
    q_arr = np.array(q, dtype=float)
    lo = ix.q_min_rad + START_LIMIT_MARGIN_RAD
    hi = ix.q_max_rad - START_LIMIT_MARGIN_RAD
    outside = [i + 1 for i in range(spec.n_joints) if not lo[i] <= q_arr[i] <= hi[i]]
    if outside:
        ranges = ", ".join(f"joint{i}: [{lo[i - 1]:.3f}, {hi[i - 1]:.3f}]" for i in outside)
        raise ConfigError(
            f"robot.initial_q_rad: joints {outside} are not {START_LIMIT_MARGIN_RAD} rad inside "
            f"their limits; accepted {ranges}"
        )
    data = mujoco.MjData(model)
    data.qpos[ix.arm_qpos] = q_arr
    mujoco.mj_kinematics(model, data)
    z_axis = data.site_xmat[ix.flange_site].reshape(3, 3)[:, 2]
    tilt_deg = math.degrees(math.acos(max(-1.0, min(1.0, float(z_axis[2])))))
    if tilt_deg > START_UPRIGHT_TOLERANCE_DEG:
        raise ConfigError(
            f"robot.initial_q_rad: the flange points {tilt_deg:.1f} deg away from upright there; "
            f"accepted: within {START_UPRIGHT_TOLERANCE_DEG} deg (the rod stands on the flange)"
        )
