"""Sensing: external joint torque (eq. 25) and robot-obstacle distance (eq. 26-28)."""
