"""Names of the scene's shared elements (the arm's own names are in its spec, `model/spec.py`)."""

from typing import Final

MOTOR_PREFIX: Final[str] = "motor"  # generated per joint: motor1..n
ENCODER_PREFIX: Final[str] = "encoder"
VELOCITY_PREFIX: Final[str] = "velocity"
TORQUE_PREFIX: Final[str] = "torque"
TILT_SENSORS: Final[tuple[str, str]] = ("tilt_alpha", "tilt_beta")
PENDULUM_JOINTS: Final[tuple[str, str]] = ("pendulum_alpha", "pendulum_beta")
PENDULUM_BODY: Final[str] = "pendulum_rod"
PENDULUM_TIP_SITE: Final[str] = "pendulum_tip"
OBSTACLE_BODY: Final[str] = "obstacle"
OBSTACLE_GEOM: Final[str] = "obstacle_geom"
# every tracked obstacle: mocap spheres, parked far away until a tracker moves them
OBSTACLE_BODIES: Final[tuple[str, ...]] = ("obstacle", "obstacle2", "obstacle3")
OBSTACLE_GEOMS: Final[tuple[str, ...]] = ("obstacle_geom", "obstacle2_geom", "obstacle3_geom")
HOME_KEY: Final[str] = "home"
ROBOT_TEXT: Final[str] = "robot"  # custom text in the scene naming its robot spec
