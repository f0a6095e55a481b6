"""nullspace_balance: a redundant arm balances an inverted pendulum while a person moves its nullspace.

Implements "Interactive Redundant Robotics: Control of the Inverted Pendulum with Nullspace Motion" (DLR)
on a MuJoCo plant of a torque-sensing 7-DOF arm.
"""

from nullspace_balance.errors import NullspaceBalanceError

__all__ = ["NullspaceBalanceError"]
__version__ = "0.1.0"
