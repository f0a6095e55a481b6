"""The run executor: the one place that knows how to run many closed-loop runs (issue 12, item 6).

A `Task` is what one run needs (scenario name, config overrides, seed, duration, and free
runner-specific parameters); a *runner* is a module-level function `Task -> metrics` (picklable by
reference) that does the run. `run_tasks` executes a list of tasks and returns one frozen
`TaskResult` per task, in the tasks' order:

- `local` backend (default): a pool of worker processes, one per core, started with the "spawn"
  context (MuJoCo and the BLAS threads are not fork-safe); each worker runs one task at a time;
- a task that raises is recorded as `failed` with its error text, and the others go on; a worker
  that dies is replaced;
- a task running longer than `timeout_s` is ended (its worker is terminated and replaced) and
  recorded as `timeout`;
- Ctrl-C (a KeyboardInterrupt in the caller, e.g. the CLI's RunInterrupted on SIGINT/SIGTERM)
  terminates the workers; by default `run_tasks` then returns what finished and the tasks that did
  not are `cancelled` (`interrupted(results)` says so); with `reraise_interrupt=True` it re-raises
  the interrupt (what finished went to `on_result`), so the caller's exit status says how it
  ended. Workers ignore SIGINT, so the terminal's Ctrl-C reaches only the parent;
- a rich progress bar with the ETA on stderr (`progress=False`: silent).

Deterministic: a result depends only on its task (the runner must seed everything from it, and
keep wall-clock figures out of its metrics: the executor records the wall time beside them).

Backends: `local` (above) and `dask`: the same tasks and runners on a Dask `distributed` cluster
(the optional extra `[sweep]`): the scheduler at `scheduler` (e.g. `tcp://10.0.0.5:8786`; its
workers need this package installed, the runner is sent by reference), else a `LocalCluster` of
`workers` single-threaded processes started and stopped here. At most one task per worker thread
is in flight, so a task's clock starts when it is submitted; a task over `timeout_s` is recorded as
`timeout` and its worker restarted by its nanny (a worker without a nanny keeps the thread busy
until the run returns: the slot is given up). Adding a backend: a function with the signature of
`_run_local` registered in `_BACKENDS`.
"""

from __future__ import annotations

import contextlib
import functools
import math
import multiprocessing
import multiprocessing.connection
import os
import signal
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from nullspace_balance.errors import ConfigError

TaskStatus = Literal["ok", "failed", "timeout", "cancelled"]
STARTUP_ALLOWANCE_S = 120.0  # a new worker's imports do not count against a task's timeout


@dataclass(frozen=True)
class Task:
    """One run: `scenario` with `overrides` (`section.key=value`), `seed`, `duration_s` (None:
    the scenario's default) and `params` (runner-specific, e.g. a fault class). `name` labels it."""

    scenario: str
    overrides: tuple[str, ...] = ()
    seed: int = 0
    duration_s: float | None = None
    params: tuple[tuple[str, Any], ...] = ()
    name: str = ""

    def param(self, key: str, default: Any = None) -> Any:
        """The value of `params[key]` (`default` when absent)."""
        return dict(self.params).get(key, default)

    @property
    def label(self) -> str:
        """`name`, else scenario and seed."""
        return self.name or f"{self.scenario}/seed{self.seed}"


@dataclass(frozen=True)
class TaskResult:
    """What one task gave: its metrics (empty unless `ok`), status, error text and wall time."""

    task: Task
    status: TaskStatus
    metrics: Mapping[str, Any] = field(default_factory=dict)
    error: str = ""
    wall_time_s: float = 0.0

    @property
    def ok(self) -> bool:
        """True when the runner returned."""
        return self.status == "ok"


Runner = Callable[[Task], Mapping[str, Any]]
Backend = Callable[
    [Sequence[Task], Runner, int, float, Callable[[int, TaskResult], None]], dict[int, TaskResult]
]


def interrupted(results: Sequence[TaskResult]) -> bool:
    """True when a run of `run_tasks` was stopped by Ctrl-C before every task ran."""
    return any(r.status == "cancelled" for r in results)


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def run_tasks(
    tasks: Sequence[Task],
    runner: Runner,
    *,
    workers: int | None = None,
    progress: bool = True,
    timeout_s: float | None = None,
    backend: str = "local",
    description: str = "runs",
    on_result: Callable[[TaskResult], None] | None = None,
    reraise_interrupt: bool = False,
    scheduler: str | None = None,
) -> list[TaskResult]:
    """Run every task with `runner`; one result per task, in order (see the module docstring).

    `workers`: processes (None or 0: one per core, never more than tasks); `timeout_s`: per task
    (None: no limit); `on_result`: called in this process as each task finishes (e.g. to stream
    results to a table); `scheduler`: the Dask scheduler's address (`dask` backend only; None: a
    LocalCluster of `workers` processes)."""
    if backend not in _BACKENDS:
        raise ConfigError(f"backend '{backend}': unknown; accepted: {', '.join(_BACKENDS)}")
    if scheduler is not None and backend != "dask":
        raise ConfigError(f"scheduler '{scheduler}': only the dask backend has one (got {backend})")
    if workers is not None and workers < 0:
        raise ConfigError(f"workers {workers}: must be >= 0 (0 = one per core)")
    if timeout_s is not None and not (math.isfinite(timeout_s) and timeout_s > 0.0):
        raise ConfigError(f"timeout_s {timeout_s}: must be a positive number of seconds or None")
    n_workers = max(1, min(workers or default_workers(), len(tasks) or 1))
    limit_s = math.inf if timeout_s is None else float(timeout_s)
    done: dict[int, TaskResult] = {}
    if not tasks:
        return []
    bar = _Progress(description, len(tasks), enabled=progress)

    def finished(index: int, result: TaskResult) -> None:
        done[index] = result
        bar.advance(result)
        if on_result is not None:
            on_result(result)

    with bar:
        try:
            run: Backend = _BACKENDS[backend]
            if backend == "dask":
                run = functools.partial(_run_dask, scheduler=scheduler, in_flight=workers or 0)
            run(tasks, runner, n_workers, limit_s, finished)
        except KeyboardInterrupt:
            bar.note(f"interrupted: {len(done)} of {len(tasks)} runs finished and are kept")
            if reraise_interrupt:
                raise
    return [
        done.get(i, TaskResult(task, "cancelled", error="interrupted before it ran"))
        for i, task in enumerate(tasks)
    ]


# --- the local backend: spawned worker processes -------------------------------------------------


def _execute(runner: Runner, task: Task) -> tuple[TaskStatus, dict[str, Any], str, float]:
    """Run one task in this process; an exception becomes a `failed` result with its traceback's
    last line and the exception text."""
    t0 = time.perf_counter()
    try:
        metrics = dict(runner(task))
    except Exception as exc:  # the task failed: record it, the others go on
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" ({tb[-1].filename}:{tb[-1].lineno})" if tb else ""
        return "failed", {}, f"{type(exc).__name__}: {exc}{where}", time.perf_counter() - t0
    return "ok", metrics, "", time.perf_counter() - t0


def _worker_main(
    conn: multiprocessing.connection.Connection, worker_id: int
) -> None:  # pragma: no cover - runs in the child process
    """A worker: run (index, runner, task) items received on `conn` until None; send each result
    back on it (a pipe of its own: terminating one worker cannot corrupt another's channel)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    os.environ.setdefault("MPLBACKEND", "Agg")
    for name in _BLAS_THREADS:  # one task per core: BLAS threads would only oversubscribe it
        os.environ.setdefault(name, "1")  # (before the runner's import brings numpy in)
    while True:
        try:
            item = conn.recv()
        except EOFError:
            return
        if item is None:
            return
        index, runner, task = item  # unpickling imported the runner's module
        conn.send(("started", index))  # the task's timeout runs from here, not from the spawn
        status, metrics, error, wall_s = _execute(runner, task)
        try:
            conn.send((index, status, metrics, error, wall_s))
        except Exception as exc:  # e.g. metrics that cannot be pickled
            conn.send((index, "failed", {}, f"result not transferable: {exc}", wall_s))


# what Dask's nanny sets in its workers too (distributed.nanny.pre-spawn-environ)
_BLAS_THREADS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass
class _Worker:
    process: Any
    conn: multiprocessing.connection.Connection
    index: int | None = None  # the task it runs
    started_s: float = 0.0  # when it was sent; when the worker began it, once `started`
    started: bool = False


def _run_local(
    tasks: Sequence[Task],
    runner: Runner,
    n_workers: int,
    timeout_s: float,
    finished: Callable[[int, TaskResult], None],
) -> dict[int, TaskResult]:
    """Process pool with per-task timeouts; returns when every task has a result."""
    ctx = multiprocessing.get_context("spawn")
    workers: dict[int, _Worker] = {}
    next_id = 0

    def start_worker() -> None:
        nonlocal next_id
        parent_end, child_end = ctx.Pipe(duplex=True)
        process = ctx.Process(
            target=_worker_main, args=(child_end, next_id), daemon=True, name=f"run-{next_id}"
        )
        process.start()
        child_end.close()
        workers[next_id] = _Worker(process, parent_end)
        next_id += 1

    def stop_worker(worker_id: int) -> None:
        worker = workers.pop(worker_id)
        if worker.process.is_alive():
            worker.process.terminate()
            worker.process.join(5.0)
        if worker.process.is_alive():
            worker.process.kill()
        worker.process.join()
        worker.conn.close()

    def record(index: int, result: TaskResult) -> None:
        results[index] = result
        finished(index, result)

    pending = list(range(len(tasks)))[::-1]  # pop() from the end: tasks in order
    results: dict[int, TaskResult] = {}
    try:
        for _ in range(n_workers):
            start_worker()
        while len(results) < len(tasks):
            for worker in workers.values():
                if worker.index is None and pending:
                    index = pending.pop()
                    worker.conn.send((index, runner, tasks[index]))
                    worker.index, worker.started_s = index, time.perf_counter()
                    worker.started = False
            by_conn = {w.conn: wid for wid, w in workers.items() if w.index is not None}
            for conn in multiprocessing.connection.wait(list(by_conn), timeout=0.2):
                worker = workers[by_conn[conn]]  # type: ignore[index]
                try:
                    message = worker.conn.recv()
                except (EOFError, OSError):
                    continue  # it died: found below
                if message[0] == "started":
                    worker.started, worker.started_s = True, time.perf_counter()
                    continue
                index, status, metrics, error, wall_s = message
                worker.index = None
                record(index, TaskResult(tasks[index], status, metrics, error, wall_s))
            now = time.perf_counter()
            for worker_id, worker in list(workers.items()):
                if worker.index is None:
                    continue
                index = worker.index
                # before the worker began the task (it may still be importing): a startup allowance
                allowed_s = timeout_s if worker.started else timeout_s + STARTUP_ALLOWANCE_S
                if now - worker.started_s > allowed_s:
                    message = f"ended after the timeout of {timeout_s:g} s"
                    status_: TaskStatus = "timeout"
                elif not worker.process.is_alive():
                    message = f"the worker process died (exit code {worker.process.exitcode})"
                    status_ = "failed"
                else:
                    continue
                stop_worker(worker_id)
                record(
                    index, TaskResult(tasks[index], status_, {}, message, now - worker.started_s)
                )
                if pending:
                    start_worker()
    finally:
        for worker in workers.values():
            if worker.index is None and worker.process.is_alive():
                with contextlib.suppress(OSError):
                    worker.conn.send(None)
        for worker_id in list(workers):
            worker = workers[worker_id]
            if worker.index is None:
                worker.process.join(2.0)
            stop_worker(worker_id)
    return results


# --- the dask backend: a distributed cluster ------------------------------------------------------


def dask_available() -> bool:
    """True when `distributed` can be imported (the optional extra `[sweep]`)."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def check_scheduler(address: str, timeout_s: float = 5.0) -> int:
    """Connect to the Dask scheduler at `address` and return its worker threads; a ConfigError
    names the address when it cannot be reached (refused before anything runs)."""
    if not dask_available():
        raise ConfigError(
            "backend dask: the package 'distributed' is missing; install nullspace_balance[sweep]"
        )
    from distributed import Client

    try:
        with Client(address, timeout=f"{timeout_s:g}s", set_as_default=False) as client:
            return sum(client.nthreads().values())
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(
            f"scheduler '{address}': no Dask scheduler reachable there within {timeout_s:g} s "
            f"({type(exc).__name__}); give tcp://HOST:PORT of a running `dask scheduler`"
        ) from None


def _run_dask(
    tasks: Sequence[Task],
    runner: Runner,
    n_workers: int,
    timeout_s: float,
    finished: Callable[[int, TaskResult], None],
    *,
    scheduler: str | None = None,
    in_flight: int = 0,
) -> dict[int, TaskResult]:
    """The tasks on a Dask cluster (see the module docstring); each runs `_execute` on a worker,
    so a failure is recorded with the same text as on the local backend. On an existing cluster
    `in_flight` caps the tasks submitted at once (0: one per worker thread of the cluster)."""
    if not dask_available():
        raise ConfigError(
            "backend dask: the package 'distributed' is missing; install nullspace_balance[sweep]"
        )
    from distributed import Client, LocalCluster

    results: dict[int, TaskResult] = {}
    with contextlib.ExitStack() as stack:
        if scheduler is None:
            with _sigint_ignored():  # inherited by the workers: Ctrl-C is the parent's to handle
                cluster = LocalCluster(
                    n_workers=n_workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=40,  # logging.ERROR
                )
            stack.enter_context(cluster)
            client = stack.enter_context(Client(cluster, set_as_default=False))
        else:
            client = stack.enter_context(Client(scheduler, timeout="10s", set_as_default=False))

        def capacity() -> int:  # a cluster's workers may come and go
            if scheduler is None:
                return n_workers
            threads = sum(client.nthreads().values())
            return max(1, min(threads, in_flight) if in_flight else threads)

        slots, lost, counted_s = capacity(), 0, time.perf_counter()
        pending = list(range(len(tasks)))[::-1]
        running: dict[Any, tuple[int, float]] = {}  # future -> (index, submitted at)
        token = os.urandom(4).hex()
        try:
            while len(results) < len(tasks):
                if scheduler is not None and time.perf_counter() - counted_s > 5.0:
                    slots, counted_s = capacity(), time.perf_counter()
                while pending and len(running) < slots - lost:
                    index = pending.pop()
                    future = client.submit(
                        _execute, runner, tasks[index], key=f"task-{index}-{token}", pure=False
                    )
                    running[future] = (index, time.perf_counter())
                if not running:
                    break  # every slot lost to hung tasks: nothing can run any more
                done = [f for f in running if f.done()]
                if not done:
                    time.sleep(0.05)
                for future in done:
                    index, started_s = running.pop(future)
                    try:
                        status, metrics, error, wall_s = future.result()
                    except Exception as exc:  # the worker died or the result did not arrive
                        status, metrics, error = "failed", {}, f"dask: {type(exc).__name__}: {exc}"
                        wall_s = time.perf_counter() - started_s
                    results[index] = TaskResult(tasks[index], status, metrics, error, wall_s)
                    finished(index, results[index])
                now = time.perf_counter()
                for future, (index, started_s) in list(running.items()):
                    if now - started_s <= timeout_s:
                        continue
                    running.pop(future)
                    if not _restart_worker_of(client, future):
                        lost += 1  # its thread stays busy until the task returns
                    future.cancel()
                    results[index] = TaskResult(
                        tasks[index],
                        "timeout",
                        {},
                        f"ended after the timeout of {timeout_s:g} s",
                        now - started_s,
                    )
                    finished(index, results[index])
        finally:
            if running:
                client.cancel(list(running), force=True)
    return results


@contextlib.contextmanager
def _sigint_ignored() -> Any:
    """SIGINT ignored while processes are started (in the main thread; elsewhere unchanged)."""
    try:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _restart_worker_of(client: Any, future: Any) -> bool:
    """Restart (through its nanny) the worker that processes `future`; False when none could be."""
    try:
        processing = client.processing()
        owners = [w for w, keys in processing.items() if future.key in keys]
        if not owners:
            return False
        client.restart_workers(owners, timeout=30)
    except Exception:  # no nanny (threads-only cluster) or the worker is gone already
        return False
    return True


_BACKENDS: Mapping[str, Backend] = {"local": _run_local, "dask": _run_dask}


# --- progress -------------------------------------------------------------------------------------


class _Progress:
    """A rich progress bar on stderr: done/total, failures, elapsed and remaining time."""

    def __init__(self, description: str, total: int, *, enabled: bool) -> None:
        self._enabled = enabled
        self._failed = 0
        self._description = description
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self._bar = Progress(
            TextColumn("{task.description}", markup=False),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[failed]}", markup=False),
            TimeElapsedColumn(),
            TextColumn("ETA", markup=False),
            TimeRemainingColumn(),
            console=Console(stderr=True),
        )
        self._id = self._bar.add_task(description, total=total, failed="")

    def __enter__(self) -> _Progress:
        if self._enabled:
            self._bar.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._enabled:
            self._bar.stop()

    def advance(self, result: TaskResult) -> None:
        if not result.ok:
            self._failed += 1
        if self._enabled:
            failed = f"{self._failed} not ok" if self._failed else ""
            self._bar.update(self._id, advance=1, failed=failed)

    def note(self, text: str) -> None:
        if self._enabled:
            self._bar.console.print(text, markup=False, highlight=False)
