"""The built-in scenarios, by name (an immutable catalogue, no registration side effects)."""

from __future__ import annotations

from collections.abc import Mapping

from nullspace_balance.errors import ConfigError
from nullspace_balance.scenarios.base import Scenario
from nullspace_balance.scenarios.baseline import BASELINE
from nullspace_balance.scenarios.compensation import COMPENSATION
from nullspace_balance.scenarios.faults import FAULTS
from nullspace_balance.scenarios.hold import HOLD
from nullspace_balance.scenarios.interaction import AVOID, COMMAND, INTERACT, TOUCH
from nullspace_balance.scenarios.stabilize import EQUILIBRIUM, STABILIZE


def scenarios() -> Mapping[str, Scenario]:
    """All built-in scenarios by name, in presentation order."""
    return {
        s.name: s
        for s in (
            STABILIZE,
            EQUILIBRIUM,
            COMMAND,
            TOUCH,
            AVOID,
            INTERACT,
            HOLD,
            COMPENSATION,
            FAULTS,
            BASELINE,
        )
    }


def get_scenario(name: str) -> Scenario:
    """The scenario called `name`; a ConfigError lists the accepted names otherwise."""
    table = scenarios()
    if name not in table:
        raise ConfigError(f"unknown scenario '{name}'; accepted: {', '.join(table)}")
    return table[name]
