"""Robots as data: one folder per arm under `model/robots/<name>/` (DESIGN.md sections 5 and 12).

`arm.xml` is the arm's MJCF body tree (masses, inertias, joint ranges, collision capsules, the `flange`
and `elbow` sites, and the pendulum mount `${pendulum}` at the flange); `robot.toml` holds what MJCF
cannot say: joint and link names, velocity and torque limits, the `home` configuration with the flange
up, the push point the touch scenarios use. Nothing else in the package knows an arm's names or size.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

import numpy as np

from nullspace_balance.errors import ConfigError

_PACKAGE = "nullspace_balance.model"


@dataclass(frozen=True, eq=False)
class RobotSpec:
    """One arm: its names, limits and home, as read from `robots/<name>/robot.toml`."""

    name: str
    description: str
    arm_xml: str  # the MJCF body tree with the `${pendulum}` placeholder
    joints: tuple[str, ...]
    links: tuple[str, ...]  # the body each joint moves
    collision_geoms: tuple[str, ...]
    flange_site: str
    elbow_site: str
    elbow_joint: int  # 1-based: the joint the eq. 23 frame is fixed to
    qd_max_rad_s: np.ndarray
    tau_max_nm: np.ndarray
    armature_kg_m2: np.ndarray  # reflected motor inertia, motor side of the torque sensor
    home_q_rad: np.ndarray
    push_body: str
    push_point_m: np.ndarray  # in the push body's frame

    @property
    def n_joints(self) -> int:
        """Number of arm joints."""
        return len(self.joints)


def available_robots() -> tuple[str, ...]:
    """Names of the shipped robot specs (folders under model/robots/)."""
    root = resources.files(_PACKAGE).joinpath("robots")
    return tuple(sorted(p.name for p in root.iterdir() if p.joinpath("robot.toml").is_file()))


@cache
def load_robot_spec(name: str) -> RobotSpec:
    """The spec of robot `name`; a `ConfigError` names the accepted robots otherwise."""
    if name not in available_robots():
        raise ConfigError(
            f"robot.name: unknown robot '{name}'; accepted: {', '.join(available_robots())}"
        )
    folder = resources.files(_PACKAGE).joinpath("robots", name)
    data: dict[str, Any] = tomllib.loads(folder.joinpath("robot.toml").read_text())
    spec = RobotSpec(
        name=str(data["name"]),
        description=str(data["description"]),
        arm_xml=folder.joinpath("arm.xml").read_text(),
        joints=tuple(data["joints"]),
        links=tuple(data["links"]),
        collision_geoms=tuple(data["collision_geoms"]),
        flange_site=str(data["flange_site"]),
        elbow_site=str(data["elbow_site"]),
        elbow_joint=int(data["elbow_joint"]),
        qd_max_rad_s=_frozen(data["velocity_limits_rad_s"]),
        tau_max_nm=_frozen(data["torque_limits_nm"]),
        armature_kg_m2=_frozen(data["armature_kg_m2"]),
        home_q_rad=_frozen(data["home_q_rad"]),
        push_body=str(data["push_body"]),
        push_point_m=_frozen(data["push_point_m"]),
    )
    n = spec.n_joints
    for field, values in (
        ("links", spec.links),
        ("collision_geoms", spec.collision_geoms),
        ("velocity_limits_rad_s", spec.qd_max_rad_s),
        ("torque_limits_nm", spec.tau_max_nm),
        ("armature_kg_m2", spec.armature_kg_m2),
        ("home_q_rad", spec.home_q_rad),
    ):
        if len(values) != n:
            raise ConfigError(f"robots/{name}/robot.toml: {field} needs {n} entries, one per joint")
    if not 1 <= spec.elbow_joint <= n:
        raise ConfigError(f"robots/{name}/robot.toml: elbow_joint must be in 1..{n}")
    return spec


def _frozen(values: Any) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.setflags(write=False)
    return array
