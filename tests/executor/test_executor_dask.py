"""The executor's Dask backend: a failing task is recorded with the local backend's error text, a
hanging one ends at the per-task timeout and the others run (issue 12 items 1, 4)."""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import pytest

from nullspace_balance.errors import ConfigError
from nullspace_balance.executor import Task, check_scheduler, run_tasks

distributed = pytest.importorskip("distributed")


def arithmetic(task: Task) -> Mapping[str, Any]:
    """A runner whose result is a function of the task only; `fail` raises, `sleep_s` hangs."""
    if task.param("fail"):
        raise ValueError(f"bad task {task.seed}")
    if task.param("sleep_s"):
        time.sleep(float(task.param("sleep_s")))
    return {"square": task.seed**2}


def test_dask_records_failures_and_timeouts_like_the_local_pool() -> None:
    tasks = [
        Task("t", seed=1, params=(("fail", True),)),
        Task("t", seed=2, params=(("sleep_s", 4.0),)),
        *(Task("t", seed=k) for k in range(3, 7)),
    ]
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        t0 = time.perf_counter()
        on_dask = run_tasks(
            tasks,
            arithmetic,
            backend="dask",
            scheduler=cluster.scheduler_address,
            timeout_s=1.5,
            progress=False,
        )
        assert time.perf_counter() - t0 < 3.5  # the hung task was not waited for
    assert [r.status for r in on_dask] == ["failed", "timeout", "ok", "ok", "ok", "ok"]
    assert "ValueError: bad task 1" in on_dask[0].error
    assert "timeout of 1.5 s" in on_dask[1].error
    assert [r.metrics["square"] for r in on_dask[2:]] == [9, 16, 25, 36]
    local = run_tasks(tasks[:1], arithmetic, workers=1, progress=False)
    assert local[0].error.split(" (")[0] == on_dask[0].error.split(" (")[0]


def test_an_unreachable_scheduler_is_refused_naming_it() -> None:
    with pytest.raises(ConfigError, match=r"scheduler 'tcp://127\.0\.0\.1:9'"):
        check_scheduler("tcp://127.0.0.1:9", timeout_s=1.0)
    with pytest.raises(ConfigError, match="only the dask backend"):
        run_tasks([Task("t")], arithmetic, scheduler="tcp://127.0.0.1:9", progress=False)
