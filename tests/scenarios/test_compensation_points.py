"""The compensation study assembled from its bandwidth points (each a task of the run executor):
the rows in descending bandwidth, ending at the first where neither variant settles (as the study
did when it ran them in sequence), the lowest settling bandwidth, and a point that failed named."""

from __future__ import annotations

import math
from typing import Any

import pytest

from nullspace_balance.config import load_config
from nullspace_balance.errors import SimulationError
from nullspace_balance.executor import Task, TaskResult
from nullspace_balance.scenarios.compensation import (
    BandwidthRow,
    StabilizeOutcome,
    bandwidth_tasks,
    study_from_results,
)


def _run(settled: bool) -> StabilizeOutcome:
    return StabilizeOutcome(
        fell=not settled,
        settling_time_s=1.0 if settled else math.inf,
        tilt_rms_deg_last_5s=0.05,
        tcp_max_excursion_m=0.07,
        settled=settled,
    )


def _result(bw: float, without: bool, with_: bool | None) -> TaskResult:
    row = BandwidthRow(bw, None, _run(without), None if with_ is None else _run(with_))  # type: ignore[arg-type]
    task = Task("compensation", params=(("bandwidth_hz", bw),), name=f"compensation/bw_{bw:g}_hz")
    return TaskResult(task, "ok", {"row": row})


def test_rows_end_where_neither_settles_and_the_lowest_bandwidths_follow() -> None:
    # (bandwidth, settles without, settles with eq. 7), given out of order as a pool returns them
    points: list[tuple[float, bool, Any]] = [
        (3.0, False, True),
        (10.0, True, True),
        (6.0, True, True),
        (2.0, False, False),  # neither: the study ends here
        (1.0, False, True),  # below it: dropped, as the sequential study never ran it
        (4.0, False, True),
    ]
    results = [_result(*p) for p in points]
    study = study_from_results(results, 5.0)
    assert [r.bandwidth_hz for r in study.rows] == [10.0, 6.0, 4.0, 3.0, 2.0]
    assert study.lowest_settling_bandwidth_hz(compensated=False) == 6.0
    assert study.lowest_settling_bandwidth_hz(compensated=True) == 3.0
    every = study_from_results(results, 5.0, stop_when_both_fail=False)
    assert [r.bandwidth_hz for r in every.rows] == [10.0, 6.0, 4.0, 3.0, 2.0, 1.0]
    assert every.lowest_settling_bandwidth_hz(compensated=True) == 3.0  # contiguous from the top


def test_a_failed_point_is_named() -> None:
    ok = _result(6.0, True, True)
    bad = TaskResult(
        Task("compensation", params=(("bandwidth_hz", 2.5),)), "timeout", error="ended"
    )
    with pytest.raises(SimulationError, match=r"bandwidth 2.5 Hz timeout: ended"):
        study_from_results([ok, bad], 5.0)


def test_one_task_per_bandwidth_carrying_the_configuration() -> None:
    config = load_config()
    tasks = bandwidth_tasks(config, [2.5, 10.0, 2.5, 6.0], seed=4, duration_s=3.0, prefix="x")
    assert [t.param("bandwidth_hz") for t in tasks] == [10.0, 6.0, 2.5]
    assert [t.name for t in tasks] == ["x/bw_10_hz", "x/bw_6_hz", "x/bw_2.5_hz"]
    assert all(t.seed == 4 and t.duration_s == 3.0 for t in tasks)
    assert tasks[0].param("config") == config.to_dict()
