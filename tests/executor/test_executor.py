"""The run executor: failures and timeouts are recorded and the rest go on, results come back in
task order, and a task's result depends only on the task (issue 12 item 6, issue 11 item 7)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest

from nullspace_balance.errors import ConfigError
from nullspace_balance.executor import Task, interrupted, run_tasks


def arithmetic(task: Task) -> Mapping[str, Any]:
    """A runner whose result is a function of the task only; `fail` raises, `sleep_s` hangs."""
    if task.param("fail"):
        raise ValueError(f"bad task {task.seed}")
    if task.param("sleep_s"):
        time.sleep(float(task.param("sleep_s")))
    if task.param("die"):
        os._exit(7)
    return {"square": task.seed**2, "pid_differs": os.getpid() != task.param("parent_pid")}


def test_a_failing_task_is_recorded_and_the_others_run() -> None:
    tasks = [Task("t", seed=k, params=(("fail", k == 1),)) for k in range(4)]
    results = run_tasks(tasks, arithmetic, workers=2, progress=False)
    assert [r.status for r in results] == ["ok", "failed", "ok", "ok"]
    assert [r.task.seed for r in results] == [0, 1, 2, 3]  # the tasks' order
    assert "ValueError: bad task 1" in results[1].error and results[1].metrics == {}
    assert [r.metrics["square"] for r in results if r.ok] == [0, 4, 9]
    assert not interrupted(results)


def test_a_hanging_task_is_ended_by_the_timeout_and_its_worker_replaced() -> None:
    tasks = [
        Task("t", seed=0, params=(("sleep_s", 60.0),)),
        Task("t", seed=3, params=(("parent_pid", os.getpid()),)),
        Task("t", seed=5),
    ]
    t0 = time.perf_counter()
    results = run_tasks(tasks, arithmetic, workers=1, progress=False, timeout_s=3.0)
    assert time.perf_counter() - t0 < 40.0  # not the 60 s of the hanging task
    assert results[0].status == "timeout" and "timeout of 3 s" in results[0].error
    # one worker: the tasks after the hung one ran in its replacement, in another process
    assert [r.status for r in results[1:]] == ["ok", "ok"]
    assert results[1].metrics == {"square": 9, "pid_differs": True}


def test_a_worker_that_dies_fails_its_task_only() -> None:
    tasks = [Task("t", seed=0, params=(("die", True),)), Task("t", seed=2)]
    results = run_tasks(tasks, arithmetic, workers=1, progress=False, timeout_s=30.0)
    assert results[0].status == "failed" and "exit code 7" in results[0].error
    assert results[1].ok and results[1].metrics["square"] == 4


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ConfigError, match="backend 'spark'"):
        run_tasks([Task("t")], arithmetic, backend="spark")
    with pytest.raises(ConfigError, match="timeout_s"):
        run_tasks([Task("t")], arithmetic, timeout_s=0.0)
    assert run_tasks([], arithmetic) == []


def test_ctrl_c_stops_the_workers_and_keeps_what_finished(tmp_path: Path) -> None:
    script = tmp_path / "campaign.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import signal
            import sys
            # a job started in the background inherits SIGINT ignored: Ctrl-C as at a terminal
            signal.signal(signal.SIGINT, signal.default_int_handler)
            sys.path.insert(0, {str(Path(__file__).parent)!r})
            from test_executor import arithmetic
            from nullspace_balance.executor import Task, run_tasks

            if __name__ == "__main__":
                tasks = [Task("t", seed=k, params=(("sleep_s", 0.0 if k < 2 else 60.0),))
                         for k in range(5)]
                results = run_tasks(tasks, arithmetic, workers=2, progress=False,
                                    on_result=lambda r: print("done", r.task.seed, flush=True))
                print("statuses", " ".join(r.status for r in results), flush=True)
            """
        )
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, text=True, env=env
    )
    assert proc.stdout is not None
    seen = [proc.stdout.readline().strip() for _ in range(2)]
    assert sorted(seen) == ["done 0", "done 1"]
    time.sleep(0.5)  # the two 60 s tasks are running now
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    assert time.perf_counter() - t0 < 20.0
    assert "statuses ok ok cancelled cancelled cancelled" in out
    assert proc.returncode == 0
