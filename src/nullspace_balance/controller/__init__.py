"""The control step: observer -> LQR -> IK with subtasks -> supervisor (DESIGN.md section 3)."""
