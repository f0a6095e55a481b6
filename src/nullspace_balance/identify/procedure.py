"""`identify_robot`: the whole identification of paper sec. 2.3 and DESIGN.md section 13 over any
`RobotInterface`, and the one TOML file it writes.

1. the arm's dynamics from its joint torque sensors (:mod:`.dynamics`: base parameters, a
   physically consistent per-link set, friction, torque-sensor offsets, a validation trajectory);
2. the Cartesian dynamics at the position interface (:mod:`.experiment`: circles, eq. 5-6, the
   eq. 7 compensator judged on the balancing band).

The file holds `[robot] name`, `[nominal_model]` (per-link mass, COM, inertia about the COM; joint
friction; sensor offsets), `[compensation]` (eq. 7) and the `[joint_control]` it was identified on
(and, for a simulated robot, its `[plant]`, so that a run meets the robot that was identified);
`run --config FILE` and `load_config(FILE)` accept it as it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from nullspace_balance.config import Config
from nullspace_balance.errors import IdentificationError
from nullspace_balance.identify.dynamics import DynamicsIdentification, identify_dynamics
from nullspace_balance.identify.experiment import (
    CartesianIdentification,
    FlangeTruth,
    compensation_table,
    identification_metrics,
    identify_cartesian,
)
from nullspace_balance.identify.regressor import ArmRegressor
from nullspace_balance.model.build import build_nominal_model, robot_spec
from nullspace_balance.robot import RobotInterface

__all__ = ["IdentificationResult", "dynamics_metrics", "identify_robot"]


@dataclass(frozen=True, eq=False)
class IdentificationResult:
    """What `identify_robot` found; `write_toml` writes it as one `run --config` file."""

    robot_name: str
    dynamics: DynamicsIdentification
    cartesian: CartesianIdentification
    joint_control: dict[str, Any]  # the joint controller the Cartesian dynamics belong to
    plant: dict[str, Any] | None = None  # a simulated robot's [plant], so runs meet the same one

    def nominal_model_table(self) -> dict[str, Any]:
        """`[nominal_model]`: identified link parameters, friction (>= 0) and sensor offsets."""
        d = self.dynamics
        table: dict[str, Any] = {
            "link_mass_kg": [float(m) for m in d.link_mass_kg()],
            "link_com_m": d.link_com_m(),
            "link_inertia_kg_m2": d.link_inertia_kg_m2(),
            "joint_friction_viscous_nm_s_rad": [],
            "joint_friction_coulomb_nm": [],
            "torque_offset_nm": [float(o) for o in d.torque_offset_nm],
        }
        if d.friction is not None:
            table["joint_friction_viscous_nm_s_rad"] = [
                max(0.0, v) for v in d.friction.viscous_nm_s_rad
            ]
            table["joint_friction_coulomb_nm"] = [max(0.0, c) for c in d.friction.coulomb_nm]
        return table

    def toml_text(self) -> str:
        """The file's text: a header of headline figures, then the four sections."""
        d, c = self.dynamics, self.cartesian
        data = {
            "robot": {"name": self.robot_name},
            "nominal_model": self.nominal_model_table(),
            "compensation": compensation_table(c),
            "joint_control": dict(self.joint_control),
        }
        if self.plant is not None:
            data["plant"] = dict(self.plant)
        friction = (
            "not reported by the robot (no tau_commanded)"
            if d.friction is None
            else ("from tau_commanded - tau_sensed")
        )
        consistent = (
            "physically consistent"
            if not d.consistency
            else ("NOT physically consistent: " + "; ".join(d.consistency))
        )
        header = (
            "# Written by `nullspace-balance identify` (paper sec. 2.3, DESIGN.md section 13).\n"
            f"# Dynamics: {d.base.rank} base parameters, cond(Y_b) = {d.cond_base_regressor:.0f}, "
            f"fit residual {100 * d.fit_relative_residual:.2f} %; validation torque RMS "
            f"{_rms(d.validation_rms_identified_nm):.3f} Nm identified vs "
            f"{_rms(d.validation_rms_nominal_nm):.3f} Nm nominal; links {consistent}.\n"
            f"# Friction {friction}; offsets from the {d.offset_source}.\n"
            f"# Cartesian dynamics: {c.verdict}.\n"
            "# The compensator is valid for the joint controller below, on which it was identified.\n"
            + (
                "# [plant]: the simulated robot identified (simulator only; a real arm has none).\n"
                if self.plant is not None
                else ""
            )
        )
        return header + tomli_w.dumps(data)

    def write_toml(self, path: Path | str) -> Path:
        """Write :meth:`toml_text` to `path` (parent directories created); returns the path."""
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(self.toml_text())
        return out

    def metrics(self) -> dict[str, Any]:
        """metrics.json of `identify`: the Cartesian figures and, under `dynamics`, the arm's."""
        m = identification_metrics(self.cartesian)
        m["dynamics"] = dynamics_metrics(self.dynamics)
        return m


def _rms(per_joint: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.asarray(per_joint) ** 2)))


def dynamics_metrics(d: DynamicsIdentification) -> dict[str, Any]:
    """Headline figures of the dynamics identification (plain numbers, units in the names)."""
    ident = d.base.describe()
    out: dict[str, Any] = {
        "n_parameters": int(d.pi_nominal.size),
        "n_base_parameters": d.base.rank,
        "cond_base_regressor": d.cond_base_regressor,
        "cond_design": d.cond_design,
        "fit_relative_residual": d.fit_relative_residual,
        "fit_rms_residual_nm": d.fit_rms_residual_nm.tolist(),
        "validation_rms_identified_nm": d.validation_rms_identified_nm.tolist(),
        "validation_rms_nominal_nm": d.validation_rms_nominal_nm.tolist(),
        "validation_rms_identified_all_nm": _rms(d.validation_rms_identified_nm),
        "validation_rms_nominal_all_nm": _rms(d.validation_rms_nominal_nm),
        "validation_rms_ratio": d.validation_rms_ratio,
        "torque_offset_nm": d.torque_offset_nm.tolist(),
        "torque_offset_source": d.offset_source,
        "rest_offset_check_nm": d.rest_offset_nm.tolist(),
        "physically_consistent": not d.consistency,
        "consistency_violations": list(d.consistency),
        "linear_estimate_violations": list(d.unconstrained_violations),
        "link_mass_kg": d.link_mass_kg(),
        "identifiable_alone": ident["identifiable_alone"],
        "identifiable_in_combination": ident["identifiable_in_combination"],
        "not_identifiable": ident["not_identifiable"],
        "base_parameters": d.base.combinations(),
    }
    if d.friction is not None:
        out["friction_viscous_nm_s_rad"] = list(d.friction.viscous_nm_s_rad)
        out["friction_coulomb_nm"] = list(d.friction.coulomb_nm)
        out["motor_armature_kg_m2"] = list(d.friction.armature_kg_m2)
        out["friction_rms_residual_nm"] = list(d.friction.rms_residual_nm)
    return out


def identify_robot(
    robot: RobotInterface,
    config: Config,
    *,
    truth: FlangeTruth | None = None,
    frequencies_hz: tuple[float, ...] | None = None,
    amplitudes_m: tuple[float, ...] | None = None,
    cycles: int | None = None,
    check_compensation: bool = True,
) -> IdentificationResult:
    """Identify `robot` (rod locked, `config.pendulum.locked`): dynamics from the torque sensors
    on an exciting trajectory and a validation trajectory, then the circles of eq. 5-7. Uses only
    read / write / wait_for_next_cycle and the description; the nominal model is the
    controller's (`build_nominal_model(config)`). `truth` is an optional simulator cross-check of
    the flange position; the frequency/amplitude/cycle overrides default to `config.identify`;
    `check_compensation` re-runs the circles with eq. 7 on when the verdict accepts it."""
    if not config.pendulum.locked:
        raise IdentificationError(
            "pendulum.locked: identification needs the rod locked (true), got false"
        )
    spec = robot_spec(config)
    if robot.description.name != spec.name:
        raise IdentificationError(
            f"robot.name: the config describes '{spec.name}' but the robot reports "
            f"'{robot.description.name}'"
        )
    regressor = ArmRegressor(build_nominal_model(config), spec.joints, spec.links)
    offsets = config.nominal_model.torque_offset_nm
    dynamics = identify_dynamics(
        robot, config, regressor, nominal_offset_nm=offsets if offsets else None
    )
    cartesian = identify_cartesian(
        robot,
        config,
        frequencies_hz=frequencies_hz,
        amplitudes_m=amplitudes_m,
        cycles=cycles,
        check_compensation=check_compensation,
        truth=truth,
    )
    if not all(math.isfinite(v) for v in dynamics.torque_offset_nm):
        raise IdentificationError("the torque data gave non-finite offsets: check the sensors")
    return IdentificationResult(
        robot_name=spec.name,
        dynamics=dynamics,
        cartesian=cartesian,
        joint_control=config.joint_control.model_dump(),
    )
