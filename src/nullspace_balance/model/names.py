"""The one place for the names of joints, sites, sensors and bodies in the MJCF model."""

from typing import Final

ARM_JOINTS: Final[tuple[str, ...]] = tuple(f"joint{i}" for i in range(1, 8))
ARM_LINKS: Final[tuple[str, ...]] = tuple(f"link{i}" for i in range(1, 8))
ARM_ACTUATORS: Final[tuple[str, ...]] = tuple(f"motor{i}" for i in range(1, 8))
PENDULUM_JOINTS: Final[tuple[str, str]] = ("pendulum_alpha", "pendulum_beta")
PENDULUM_BODY: Final[str] = "pendulum_rod"
PENDULUM_TIP_SITE: Final[str] = "pendulum_tip"
FLANGE_SITE: Final[str] = "flange"
ELBOW_SITE: Final[str] = "elbow"
OBSTACLE_BODY: Final[str] = "obstacle"
OBSTACLE_GEOM: Final[str] = "obstacle_geom"
# every tracked obstacle: mocap spheres, parked far away until a tracker moves them
OBSTACLE_BODIES: Final[tuple[str, ...]] = ("obstacle", "obstacle2", "obstacle3")
OBSTACLE_GEOMS: Final[tuple[str, ...]] = ("obstacle_geom", "obstacle2_geom", "obstacle3_geom")
HOME_KEY: Final[str] = "home"
ARM_GEOM_PREFIX: Final[str] = "collision_link"
N_ARM_JOINTS: Final[int] = 7
