"""Validated configuration: one pydantic model, defaults shipped as `defaults.toml` in the package.

Layers, later wins: shipped defaults -> `--config FILE.toml` -> repeatable `--set section.key=value`.
Every refusal is a `ConfigError` whose message names the field and what is accepted.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from nullspace_balance.errors import ConfigError
from nullspace_balance.model.spec import available_robots, load_robot_spec

# strict: a bool is not a number, a number is not a bool, a string is not read as either
_FROZEN = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=True)

PositiveFloat = Annotated[float, Field(gt=0.0)]
NonNegativeFloat = Annotated[float, Field(ge=0.0)]


class PendulumConfig(BaseModel):
    """The rod on the flange (paper sec. 2.1, 4)."""

    model_config = _FROZEN
    length_m: Annotated[float, Field(ge=0.05, le=3.0)]
    mass_kg: Annotated[float, Field(gt=0.0, le=5.0)]
    radius_m: Annotated[float, Field(gt=0.0, le=0.05)]
    initial_alpha_deg: Annotated[float, Field(ge=-30.0, le=30.0)]
    initial_beta_deg: Annotated[float, Field(ge=-30.0, le=30.0)]
    locked: bool


class SimConfig(BaseModel):
    """The MuJoCo plant."""

    model_config = _FROZEN
    timestep_s: Annotated[float, Field(ge=1e-4, le=0.005)]
    gravity_m_s2: Annotated[float, Field(gt=0.0, le=30.0)]


class PerformanceConfig(BaseModel):
    """Which implementation runs the hot paths (`kernels.py`): numpy, or the numba kernels;
    whether the closed loops pause Python's cyclic garbage collector (`realtime.paused_gc`), and
    the CPU their process is pinned to while they run (`realtime.pinned_to_cpu`; -1: none)."""

    model_config = _FROZEN
    kernels: Literal["auto", "python", "numba"]
    pause_gc_in_loop: bool
    loop_cpu: Annotated[int, Field(ge=-1, le=4095)]


class SensorsConfig(BaseModel):
    """Sensor models of the simulated robot (noise is seeded)."""

    model_config = _FROZEN
    tilt_noise_deg: Annotated[float, Field(ge=0.0, le=5.0)]
    tilt_offset_deg: Annotated[float, Field(ge=-10.0, le=10.0)]
    tilt_delay_s: Annotated[float, Field(ge=0.0, le=0.1)]
    encoder_noise_rad: Annotated[float, Field(ge=0.0, le=0.01)]
    velocity_noise_rad_s: Annotated[float, Field(ge=0.0, le=0.1)]
    torque_noise_nm: Annotated[float, Field(ge=0.0, le=10.0)]


class JointControlConfig(BaseModel):
    """Computed torque + PD at the physics rate: the paper's simplified feedback linearisation."""

    model_config = _FROZEN
    bandwidth_hz: Annotated[float, Field(gt=0.0, le=100.0)]
    damping_ratio: Annotated[float, Field(gt=0.0, le=5.0)]
    velocity_feedforward: bool
    integral_time_s: Annotated[float, Field(ge=0.0, le=10.0)]
    integral_limit_rad: Annotated[float, Field(ge=0.0, le=1.0)]
    mass_error_fraction: Annotated[float, Field(ge=-0.5, le=0.5)]


class ControlConfig(BaseModel):
    """Balance controller: LQR (eq. 4) and Kalman observer (sec. 2.2) at Ta."""

    model_config = _FROZEN
    sample_time_s: Annotated[float, Field(ge=1e-3, le=0.05)]
    lqr_q_diag: Annotated[list[NonNegativeFloat], Field(min_length=4, max_length=4)]
    lqr_q_u: PositiveFloat
    observer_angle_noise_deg: PositiveFloat
    observer_position_noise_m: PositiveFloat
    observer_acceleration_noise_m_s2: PositiveFloat
    observer_angle_acceleration_noise_rad_s2: PositiveFloat
    max_acceleration_m_s2: Annotated[float, Field(gt=0.0, le=100.0)]
    fall_threshold_deg: Annotated[float, Field(gt=0.0, le=90.0)]
    reflex_torque_nm: Annotated[float, Field(ge=0.0, le=1000.0)]


class IkConfig(BaseModel):
    """Redundant IK (eq. 12-22)."""

    model_config = _FROZEN
    solver: Literal["daqp", "quadprog", "proxsuite", "osqp"]
    main_task_gain: Annotated[float, Field(gt=0.0, le=1.0)]
    damping: Annotated[float, Field(gt=0.0, le=1.0)]
    soft_main_task_weight: Annotated[float, Field(gt=0.0, le=1e8)]
    position_margin_rad: Annotated[float, Field(ge=0.0, le=0.5)]
    velocity_scale: Annotated[float, Field(gt=0.0, le=1.0)]
    method: Literal["qp", "pseudoinverse"]
    pseudoinverse_damping: Annotated[float, Field(ge=0.0, le=1.0)]
    priorities: Literal["weighted", "strict"]

    @model_validator(mode="after")
    def _strict_needs_qp(self) -> IkConfig:
        if self.priorities == "strict" and self.method != "qp":
            raise ValueError(
                "ik.priorities = 'strict' needs ik.method = 'qp' (the pseudo-inverse baseline of "
                "eq. 11 has one weighted nullspace step); accepted: method 'qp' with 'strict', "
                "or priorities 'weighted'"
            )
        return self


class CompensationConfig(BaseModel):
    """Compensation of the robot's Cartesian dynamics (eq. 5-7)."""

    model_config = _FROZEN
    enabled: bool
    omega_r_rad_s: Annotated[float, Field(gt=0.0, le=1e4)]
    xi_r: Annotated[float, Field(gt=0.0, le=5.0)]
    omega_ratio: Annotated[float, Field(gt=0.0, le=10.0)]
    study_bandwidths_hz: Annotated[
        list[Annotated[float, Field(gt=0.0, le=100.0)]], Field(min_length=1, max_length=50)
    ]
    study_settling_limit_s: Annotated[float, Field(gt=0.0, le=3600.0)]
    study_workers: Annotated[int, Field(ge=0, le=1024)]


class IdentifyConfig(BaseModel):
    """The circular-path identification of sec. 2.3."""

    model_config = _FROZEN
    frequencies_hz: Annotated[list[Annotated[float, Field(gt=0.0, le=50.0)]], Field(min_length=3)]
    amplitudes_m: Annotated[list[Annotated[float, Field(gt=0.0, le=0.2)]], Field(min_length=1)]
    cycles: Annotated[int, Field(ge=1, le=100)]
    verdict_band_hz: Annotated[
        list[Annotated[float, Field(gt=0.0, le=50.0)]], Field(min_length=2, max_length=2)
    ]
    rest_s: Annotated[float, Field(ge=0.05, le=10.0)]
    dynamics_base_frequency_hz: Annotated[float, Field(ge=0.02, le=5.0)]
    dynamics_harmonics: Annotated[int, Field(ge=1, le=20)]
    dynamics_periods: Annotated[int, Field(ge=1, le=20)]
    dynamics_ramp_s: Annotated[float, Field(ge=0.05, le=10.0)]
    dynamics_amplitude_rad: Annotated[float, Field(gt=0.0, le=2.0)]
    dynamics_limit_margin_rad: Annotated[float, Field(ge=0.0, le=1.0)]
    dynamics_velocity_fraction: Annotated[float, Field(gt=0.0, le=1.0)]
    dynamics_candidates: Annotated[int, Field(ge=1, le=1000)]
    dynamics_seed: Annotated[int, Field(ge=0)]
    dynamics_filter_hz: Annotated[float, Field(gt=0.0, le=500.0)]
    dynamics_torque_period_mean: bool
    dynamics_prior_fraction: Annotated[float, Field(gt=0.0, le=10.0)]
    friction_velocity_eps_rad_s: Annotated[float, Field(gt=0.0, le=1.0)]

    @model_validator(mode="after")
    def _band_ascending(self) -> IdentifyConfig:
        lo, hi = self.verdict_band_hz
        if not lo < hi:
            raise ValueError(
                f"identify.verdict_band_hz: [low, high] with low < high, got {[lo, hi]}"
            )
        return self


class InteractionConfig(BaseModel):
    """Nullspace subtasks and their inputs (eq. 19-28)."""

    model_config = _FROZEN
    height_hold_weight: NonNegativeFloat
    height_hold_gain: Annotated[float, Field(ge=0.0, le=1.0)]
    minimum_norm_weight: Annotated[float, Field(gt=0.0, le=1e3)]
    joint_limit_weight: NonNegativeFloat
    command_weight: NonNegativeFloat
    command_joint: Annotated[int, Field(ge=1, le=32)]
    command_position_only: bool
    touch_weight: NonNegativeFloat
    touch_gain_rad_per_nm: Annotated[float, Field(ge=0.0, le=0.1)]
    touch_deadband_nm: NonNegativeFloat
    touch_smoothing_s: Annotated[float, Field(ge=0.0, le=2.0)]
    touch_estimator: Literal["momentum", "inverse_dynamics"]
    momentum_observer_gain_1_s: Annotated[float, Field(gt=0.0, le=1000.0)]
    acceleration_filter_hz: Annotated[float, Field(gt=0.0, le=500.0)]
    touch_rest_offset: Literal["auto", "on", "off"]
    touch_rest_offset_s: Annotated[float, Field(gt=0.0, le=60.0)]
    touch_rest_speed_rad_s: Annotated[float, Field(gt=0.0, le=1.0)]
    touch_rest_relearn_rad: Annotated[float, Field(ge=0.0, le=3.14)]
    avoidance_weight: NonNegativeFloat
    avoidance_influence_m: Annotated[float, Field(gt=0.0, le=1.0)]
    avoidance_rate: Annotated[float, Field(gt=0.0, le=1.0)]
    avoidance_has_priority: bool
    avoidance_priority_floor: Annotated[float, Field(ge=0.0, lt=1.0)]
    device_timeout_s: Annotated[float, Field(gt=0.0, le=10.0)]


class VideoConfig(BaseModel):
    """`run SCENARIO --video`: MuJoCo's offscreen renderer, one frame per 1/fps of simulated time."""

    model_config = _FROZEN
    fps: Annotated[int, Field(ge=1, le=120)]
    width_px: Annotated[int, Field(ge=64, le=3840, multiple_of=16)]
    height_px: Annotated[int, Field(ge=64, le=2160, multiple_of=16)]
    camera_distance_m: Annotated[float, Field(gt=0.1, le=20.0)]
    camera_azimuth_deg: Annotated[float, Field(ge=-360.0, le=360.0)]
    camera_elevation_deg: Annotated[float, Field(ge=-90.0, le=90.0)]


class LabConfig(BaseModel):
    """`nullspace-balance lab`: the browser scene (viser) of the real-time loop."""

    model_config = _FROZEN
    scene_rate_hz: Annotated[float, Field(gt=0.0, le=120.0)]
    push_force_max_n: Annotated[float, Field(gt=0.0, le=500.0)]
    teach_gain_1_s: Annotated[float, Field(gt=0.0, le=50.0)]
    teach_speed_max_m_s: Annotated[float, Field(gt=0.0, le=2.0)]
    plot_window_s: Annotated[float, Field(gt=0.0, le=600.0)]
    drop_force_n: Annotated[float, Field(gt=0.0, le=100.0)]
    drop_duration_s: Annotated[float, Field(gt=0.0, le=5.0)]


class TeachConfig(BaseModel):
    """`nullspace-balance live --device`: the keyboard and SpaceMouse teach devices (eq. 23-24)."""

    model_config = _FROZEN
    keyboard_speed_m_s: Annotated[float, Field(gt=0.0, le=1.0)]
    keyboard_angular_speed_rad_s: Annotated[float, Field(gt=0.0, le=3.0)]
    keyboard_hold_s: Annotated[float, Field(gt=0.0, le=5.0)]
    spacemouse_speed_max_m_s: Annotated[float, Field(gt=0.0, le=1.0)]
    spacemouse_angular_speed_max_rad_s: Annotated[float, Field(gt=0.0, le=3.0)]
    spacemouse_deadband: Annotated[float, Field(ge=0.0, lt=1.0)]
    spacemouse_poll_period_s: Annotated[float, Field(gt=0.0, le=0.1)]


class RobotConfig(BaseModel):
    """Which arm (a spec under model/robots/) and where it starts."""

    model_config = _FROZEN
    name: str
    initial_q_rad: Annotated[list[float], Field(max_length=32)]

    @model_validator(mode="after")
    def _known_robot(self) -> RobotConfig:
        if self.name not in available_robots():
            raise ValueError(
                f"robot.name: unknown robot '{self.name}'; accepted: {', '.join(available_robots())}"
            )
        return self


class PlantConfig(BaseModel):
    """How the simulated robot differs from the controller's model (the simulator only; DESIGN.md
    sec. 13). `profile = "ideal"` ignores the robot's imperfections (link parameters, friction,
    sensor offsets): the arm equals its model. The rod errors are the experiment's, applied in both
    profiles (a rod that is not the one the controller was designed for; 0 by default)."""

    model_config = _FROZEN
    profile: Literal["realistic", "ideal"]
    model_error_seed: Annotated[int, Field(ge=0)]
    link_mass_error_percent: Annotated[float, Field(ge=0.0, le=50.0)]
    joint_friction_viscous_nm_s_rad: Annotated[float, Field(ge=0.0, le=50.0)]
    joint_friction_coulomb_nm: Annotated[float, Field(ge=0.0, le=50.0)]
    torque_sensor_offset_nm: Annotated[float, Field(ge=0.0, le=20.0)]
    rod_length_error_percent: Annotated[float, Field(ge=-50.0, le=50.0)]
    rod_mass_error_percent: Annotated[float, Field(ge=-50.0, le=50.0)]

    @property
    def realistic(self) -> bool:
        """True when the imperfections apply."""
        return self.profile == "realistic"

    def rod_length_m(self, design_length_m: float) -> float:
        """The simulated rod's length for a design length `pendulum.length_m`."""
        return design_length_m * (1.0 + self.rod_length_error_percent / 100.0)

    def rod_mass_kg(self, design_mass_kg: float) -> float:
        """The simulated rod's mass for a design mass `pendulum.mass_kg`."""
        return design_mass_kg * (1.0 + self.rod_mass_error_percent / 100.0)


class FaultsConfig(BaseModel):
    """The fault campaign (`run faults`): which classes, how many seeds, how it runs."""

    model_config = _FROZEN
    classes: Annotated[list[str], Field(max_length=100)]
    seeds: Annotated[int, Field(ge=1, le=100)]
    workers: Annotated[int, Field(ge=0, le=1024)]
    case_timeout_s: Annotated[float, Field(gt=0.0, le=86400.0)]
    bisection_rounds: Annotated[int, Field(ge=0, le=20)]


Vector3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Inertia6 = Annotated[list[float], Field(min_length=6, max_length=6)]


class NominalModelConfig(BaseModel):
    """The controller's dynamic model of the arm where it differs from the published one (written by
    `nullspace-balance identify`). An empty list keeps the spec's values (zero for friction/offset)."""

    model_config = _FROZEN
    link_mass_kg: list[PositiveFloat]
    link_com_m: list[Vector3]
    link_inertia_kg_m2: list[Inertia6]
    joint_friction_viscous_nm_s_rad: list[NonNegativeFloat]
    joint_friction_coulomb_nm: list[NonNegativeFloat]
    torque_offset_nm: list[float]


class Config(BaseModel):
    """Every parameter of a run."""

    model_config = _FROZEN
    robot: RobotConfig
    plant: PlantConfig
    nominal_model: NominalModelConfig
    pendulum: PendulumConfig
    sim: SimConfig
    performance: PerformanceConfig
    sensors: SensorsConfig
    joint_control: JointControlConfig
    control: ControlConfig
    ik: IkConfig
    compensation: CompensationConfig
    identify: IdentifyConfig
    interaction: InteractionConfig
    faults: FaultsConfig
    video: VideoConfig
    lab: LabConfig
    teach: TeachConfig

    @model_validator(mode="after")
    def _control_period_is_whole_physics_steps(self) -> Config:
        ratio = self.control.sample_time_s / self.sim.timestep_s
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"control.sample_time_s ({self.control.sample_time_s}) must be a whole multiple of "
                f"sim.timestep_s ({self.sim.timestep_s})"
            )
        return self

    @model_validator(mode="after")
    def _per_joint_lists_match_the_robot(self) -> Config:
        n = load_robot_spec(self.robot.name).n_joints
        nominal = self.nominal_model
        per_joint = {
            "robot.initial_q_rad": self.robot.initial_q_rad,
            **{f"nominal_model.{k}": v for k, v in nominal.model_dump().items()},
        }
        for key, values in per_joint.items():
            if values and len(values) != n:
                raise ValueError(
                    f"{key}: {n} entries required for {self.robot.name} (one per joint), "
                    f"got {len(values)}; or [] for the default"
                )
        if not 1 <= self.interaction.command_joint <= n:
            raise ValueError(f"interaction.command_joint: accepted 1..{n}")
        return self

    @property
    def physics_steps_per_control_step(self) -> int:
        """Number of physics steps in one control period Ta."""
        return round(self.control.sample_time_s / self.sim.timestep_s)

    def to_dict(self) -> dict[str, Any]:
        """Plain dictionary (TOML-serialisable)."""
        return self.model_dump()


# The exact plant of equation-level tests: the simulated robot equals the controller's model, its
# joint loop feeds the setpoint velocity forward (no lag), so nothing is compensated.
EXACT_PLANT_OVERRIDES: tuple[str, ...] = (
    "plant.profile=ideal",
    "joint_control.velocity_feedforward=true",
    "joint_control.damping_ratio=1.0",
    "compensation.enabled=false",
)


def default_config_dict() -> dict[str, Any]:
    """The shipped defaults as a nested dictionary."""
    text = resources.files("nullspace_balance").joinpath("defaults.toml").read_text()
    return tomllib.loads(text)


def _merge(base: dict[str, Any], override: Mapping[str, Any], origin: str) -> dict[str, Any]:
    merged = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
    for section, values in override.items():
        if section not in merged:
            raise ConfigError(
                f"{origin}: unknown section '{section}'; accepted: {', '.join(sorted(base))}"
            )
        if not isinstance(values, Mapping):
            raise ConfigError(f"{origin}: '{section}' must be a table of keys")
        for key, value in values.items():
            if key not in merged[section]:
                raise ConfigError(
                    f"{origin}: unknown key '{section}.{key}'; accepted: "
                    f"{', '.join(sorted(merged[section]))}"
                )
            merged[section][key] = value
    return merged


def parse_set_option(item: str) -> tuple[str, str, Any]:
    """Parse one `section.key=value`; the value is read as a TOML value, else as a plain string."""
    if "=" not in item or "." not in item.split("=", 1)[0]:
        raise ConfigError(f"--set '{item}': expected section.key=value, e.g. pendulum.length_m=0.6")
    path, raw = item.split("=", 1)
    section, key = path.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return section, key, value


_TYPE_WORDS = {
    "float_type": "a number",
    "int_type": "a whole number",
    "bool_type": "true or false",
    "string_type": "a string",
    "list_type": "a list [ ... ]",
    "tuple_type": "a list [ ... ]",
    "dict_type": "a table",
    "model_type": "a table",
}


def _toml_kind(value: object) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a float"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a table"
    return f"a {type(value).__name__}"


def _show(value: object) -> str:
    text = str(value).lower() if isinstance(value, bool) else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def refuse_repeated_keys(overrides: Sequence[str]) -> None:
    """The command line's `--set` items name each key once (ConfigError otherwise); the library's
    `load_config(overrides=...)` layers them, later wins."""
    seen: dict[tuple[str, str], str] = {}
    for item in overrides:
        section, key, _ = parse_set_option(item)
        if (section.strip(), key.strip()) in seen:
            raise ConfigError(
                f"--set {item}: {section}.{key} is already set by "
                f"--set {seen[section.strip(), key.strip()]}; give each key once"
            )
        seen[section.strip(), key.strip()] = item


def _describe(error: ValidationError) -> str:
    first = error.errors()[0]
    field = ".".join(str(p) for p in first["loc"]) or "config"
    got = first.get("input")
    kind = str(first["type"])
    if kind in _TYPE_WORDS:  # strict types: say what the field takes and what it got
        return f"{field}: {_TYPE_WORDS[kind]} accepted, got {_toml_kind(got)} {_show(got)}"
    if isinstance(got, float) and not math.isfinite(got):
        return f"{field}: {got} is not accepted; {first['msg'].lower()} (finite numbers only)"
    if first["type"] == "missing":
        return f"{field}: missing"
    if not first["loc"] or kind == "value_error":  # our validators name the field themselves
        return str(first["msg"]).removeprefix("Value error, ")
    return f"{field}: {first['msg']} (got {got!r})"


def load_config(
    config_file: Path | None = None,
    overrides: Sequence[str] = (),
    extra: Mapping[str, Mapping[str, Any]] | None = None,
) -> Config:
    """Build the validated configuration: shipped defaults, then `config_file`, then `overrides`.

    `extra` (applied before `overrides`) lets a scenario set its own defaults, e.g. a locked rod.
    Every refusal is a ConfigError of one printable line (control characters of the input escaped).
    """
    try:
        return _load_config(config_file, overrides, extra)
    except ConfigError as exc:
        text = str(exc)
        if text.isprintable():
            raise
        raise ConfigError("".join(c if c.isprintable() else repr(c)[1:-1] for c in text)) from None


def _load_config(
    config_file: Path | None,
    overrides: Sequence[str],
    extra: Mapping[str, Mapping[str, Any]] | None,
) -> Config:
    data = default_config_dict()
    if extra:
        data = _merge(data, extra, "scenario defaults")
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise ConfigError(f"--config {path}: not a file; give the path of a TOML file")
        try:
            user = tomllib.loads(path.read_text(encoding="utf-8"))
        except UnicodeDecodeError:
            raise ConfigError(f"--config {path}: not a text file (TOML is UTF-8 text)") from None
        except OSError as exc:
            raise ConfigError(f"--config {path}: cannot read it ({exc.strerror or exc})") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"--config {path}: not valid TOML ({exc})") from None
        data = _merge(data, user, str(path))
    for item in overrides:
        section, key, value = parse_set_option(item)
        data = _merge(data, {section: {key: value}}, f"--set {item}")
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_describe(exc)) from None
