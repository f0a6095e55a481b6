"""The redundant IK of the paper (eq. 11-28), one concept a module.

kinematics  FK and world-frame Jacobians on the controller's own model (eq. 8-10)
main_task   the 5-row main task (eq. 21-22); its rows are a `LinearCondition` too
subtasks    nullspace subtasks (eq. 19-28): `rows(ctx) -> LinearCondition | None`
bounds      joint-step bounds (eq. 18)
linear      `LinearCondition` (eq. 13), `IkStep`, `IkMode`
problem     the QP of one step as data: `IkProblem`, `build_ik_problem` (eq. 14-20)
backends    one QP solver a module (daqp, quadprog, via_qpsolvers)
solve       the HARD -> SOFT -> HOLD policy (`IkSolver`)
stepper     one step from a configuration, preallocated per stack shape (`IkStepper`)
pseudoinverse  the eq. 11 baseline: damped J^+ + nullspace projection, clipped (`ik.method`)
hierarchy   strict priorities: levels solved in sequence (`ik.priorities = "strict"`)
"""
