"""pendulum."""
