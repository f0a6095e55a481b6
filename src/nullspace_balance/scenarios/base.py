"""Scenario registry and the values a scenario returns."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from matplotlib.figure import Figure

from nullspace_balance.config import Config
from nullspace_balance.log import TimeSeries, TimeSeriesLog

if TYPE_CHECKING:
    from nullspace_balance.sim.plant import PlantTruth, SimulatedRobot


class RunRecorder(Protocol):
    """Where a run's logs go as they grow (the run folder of `nullspace_balance.runs`)."""

    def new_log(self) -> TimeSeriesLog:
        """A log that streams to the next log file of the run."""
        ...


class FrameRecorder(Protocol):
    """What films a run (`scenarios.video.VideoRecorder`): told when a closed-loop run begins, after
    each control step, and when it ends."""

    def begin(self, robot: SimulatedRobot) -> None: ...

    def observe(
        self, robot: SimulatedRobot, truth: PlantTruth, control_period_s: float
    ) -> None: ...

    def end(self, robot: SimulatedRobot) -> None: ...


@dataclass(frozen=True, eq=False)
class RunRequest:
    """What the user asked for: validated configuration, seed, duration; from the command line,
    the recorder the run's logs stream to (None: in memory only); where a scenario that writes
    more than metrics, log and figures puts its files (`out_dir`, e.g. the fault campaign's case
    logs; None: nowhere), and whether a long scenario shows a progress bar."""

    config: Config
    seed: int
    duration_s: float
    recorder: RunRecorder | None = None
    out_dir: Path | None = None
    progress: bool = False
    video: FrameRecorder | None = None  # `run --video`: films the first closed-loop run

    def new_log(self) -> TimeSeriesLog:
        """The log of one closed-loop run: streamed to disk when there is a recorder."""
        return TimeSeriesLog() if self.recorder is None else self.recorder.new_log()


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
    # refuses (ConfigError) a configuration this scenario cannot run, before anything runs
    check: Callable[[Config], None] = lambda config: None
