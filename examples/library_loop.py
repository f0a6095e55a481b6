"""Use nullspace_balance as a library: the control loop written out, as it would run on hardware.

    python examples/library_loop.py [seconds]

Replace `SimulatedRobot` by your own class with the same four members (`description`, `read`,
`write`, `wait_for_next_cycle`: see `nullspace_balance.robot.RobotInterface`) to drive a real
arm; nothing else changes.
"""

from __future__ import annotations

import sys

import numpy as np

from nullspace_balance.config import load_config
from nullspace_balance.controller.loop import NullspaceBalanceController
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.sim.plant import SimulatedRobot


def main(seconds: float) -> float:
    """Balance for `seconds`; return the largest |tilt| [deg] seen by the sensor in the last second."""
    config = load_config(overrides=["pendulum.initial_alpha_deg=4", "pendulum.initial_beta_deg=-2"])
    robot = SimulatedRobot(config, seed=1)  # any RobotInterface
    controller = NullspaceBalanceController(config, robot.description)
    controller.reset(robot.read())
    controller.install(StackRequest())  # eq. 20 stack: add your own subtasks
    tilt_deg: list[float] = []
    for _ in range(round(seconds / config.control.sample_time_s)):
        frame = robot.read()  # encoders, torques, inclination, timestamp
        step = controller.step(frame)  # observer -> LQR -> IK -> supervisor
        if step.stopped:
            print(f"stopped: {step.stop_reason.value}")
            break
        robot.write(step.command)  # joint targets for the end of this 6 ms period
        robot.wait_for_next_cycle()
        tilt_deg.append(float(np.degrees(np.max(np.abs(frame.tilt_rad)))))
    last = tilt_deg[-round(1.0 / config.control.sample_time_s) :]
    print(
        f"max |tilt| over the last second: {max(last):.3f} deg; IK modes {controller.mode_counts}"
    )
    return max(last)


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 5.0)
