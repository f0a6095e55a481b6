"""Live interactive mode: the closed loop in real time in the MuJoCo desktop viewer."""
