"""Scenario registry and the values a scenario returns."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from matplotlib.figure import Figure

from nullspace_balance.config import Config
from nullspace_balance.log import TimeSeries


@dataclass(frozen=True, eq=False)
class RunRequest:
    """What the user asked for: validated configuration, seed, duration."""

    config: Config
    seed: int
    duration_s: float


@dataclass(frozen=True, eq=False)
class ScenarioResult:
    """Metrics (plain numbers with units in their names), the time series and the figures."""

    metrics: Mapping[str, Any]
    log: TimeSeries
    figures: Mapping[str, Figure] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Scenario:
    """A reproducible experiment of the paper."""

    name: str
    description: str
    default_duration_s: float
    run: Callable[[RunRequest], ScenarioResult]
    config_defaults: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    min_duration_s: float = 0.0  # shorter runs would end before the scenario's scripted events
