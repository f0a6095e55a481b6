"""Input devices of the interaction: teach device (6-DOF twist), position tracker, scripted inputs."""
