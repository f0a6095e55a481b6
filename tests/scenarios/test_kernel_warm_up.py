"""The numba kernels are loaded when their owners are constructed, for the argument types of the
loop's real calls: a closed loop then adds no specialisation (no load or compile inside it)."""

from __future__ import annotations

import pytest

from nullspace_balance.config import load_config
from nullspace_balance.kernels import numba_available
from nullspace_balance.scenarios.base import RunRequest
from nullspace_balance.scenarios.closed_loop import run_closed_loop


def _dispatchers() -> dict[str, object]:
    from nullspace_balance.ik import kernels as ik
    from nullspace_balance.pendulum import kernels as pendulum
    from nullspace_balance.safety import kernels as safety
    from nullspace_balance.sensing import kernels as sensing
    from nullspace_balance.sim import kernels as sim

    return {
        f"{module.__name__}.{name}": value
        for module in (sim, sensing, ik, pendulum, safety)
        for name, value in vars(module).items()
        if hasattr(value, "signatures")
    }


@pytest.mark.acceptance
@pytest.mark.skipif(not numba_available(), reason="numba is not installed")
def test_closed_loop_adds_no_kernel_specialisation() -> None:
    """Every kernel's signatures after a 0.3 s closed loop are the ones its warm-up loaded."""
    config = load_config(overrides=["performance.kernels=numba"])
    request = RunRequest(config=config, seed=0, duration_s=0.3)
    from nullspace_balance.controller.loop import NullspaceBalanceController
    from nullspace_balance.sim.plant import SimulatedRobot

    robot = SimulatedRobot(config, seed=0)  # constructing warms the kernels up
    NullspaceBalanceController(config, robot.description)
    before = {name: list(d.signatures) for name, d in _dispatchers().items()}  # type: ignore[attr-defined]
    assert before and all(before.values()), before  # every kernel was loaded
    result = run_closed_loop(request)
    assert len(result.log) == 50
    after = {name: list(d.signatures) for name, d in _dispatchers().items()}  # type: ignore[attr-defined]
    assert after == before
    # the loop's own kernel, loaded by the loop before its first step: that one specialisation
    from nullspace_balance.scenarios.loop_kernels import truth_into_row

    assert len(truth_into_row.signatures) == 1
