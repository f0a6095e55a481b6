"""The run folder of `run` and `identify` (`--out DIR`).

- Checked before anything runs (`check_output_dir`): a file in the way, a folder that cannot be
  created or written, an output name taken by a directory -> `OutputError` naming path and problem.
- Outputs of an earlier run are replaced, never mixed: once every check has passed, the files the
  earlier run listed in its `run.json` and the package's own output names (`PACKAGE_FILES`,
  `PACKAGE_PATTERNS`) are deleted; nothing else in DIR is touched.
- `run.json` says what produced the folder (command, scenario, seed, duration, version, command
  line, sha256 of the effective config TOML, start/end UTC, status, exit code, the files written);
  it is written at the start (status "running") and rewritten when the run ends.
- Logs stream to `timeseries.csv` (then `timeseries.2.csv`, ... for further closed-loop runs of the
  same scenario, e.g. a baseline), flushed at least every `LOG_FLUSH_INTERVAL_S`.
- Wall-clock figures go to `timing.json`, so `metrics.json` is the same bytes for the same seed.
- `SignalGuard`: SIGINT / SIGTERM raise `RunInterrupted` in the main thread, never in the middle of a
  log append or of the output writing (deferred to the end of such a block).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import hashlib
import json
import math
import os
import signal
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from importlib import metadata
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from nullspace_balance.errors import OutputError, RunInterrupted
from nullspace_balance.log import CsvLogStream, TimeSeries, TimeSeriesLog, clean_metrics

PACKAGE_FILES = (
    "run.json",
    "metrics.json",
    "timing.json",
    "config.toml",
    "compensation.toml",
    "identified.toml",
    "traceback.txt",
    "faults.json",  # the fault campaign's table (scenarios/faults.py) ...
    "faults.md",
)
PACKAGE_PATTERNS = (
    "timeseries*.csv",
    "figures/*.png",
    "cases/*/timeseries.csv",
)  # ... its case logs
LOG_FLUSH_INTERVAL_S = 0.5

# exit codes of the command line (README "Exit codes")
EXIT_OK = 0
EXIT_INTERNAL_ERROR = 1
EXIT_BAD_INPUT = 2
EXIT_CRITERION_FAILED = 3

# a run "lost its main task" when, after the rod settled, the flange left the balancing target by
# more than this (the default stabilize keeps it within 0.1 mm over 20 seeds, the interaction
# scenarios within 0.2 mm: 10 mm is 50x the worst normal run, far below a lost task, e.g. 84 m)
MAIN_TASK_LOST_POSITION_MM = 10.0
MAIN_TASK_LOST_ORIENTATION_DEG = 1.0  # normal runs: < 0.01 deg


def package_version() -> str:
    """The installed distribution's version, else the source tree's `__version__`."""
    try:
        return metadata.version("nullspace_balance")
    except metadata.PackageNotFoundError:
        from nullspace_balance import __version__

        return __version__


def utc_now_iso() -> str:
    """Now, UTC, ISO 8601 with seconds."""
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def config_sha256(config_toml: str) -> str:
    """sha256 of the effective configuration as written to `config.toml`."""
    return hashlib.sha256(config_toml.encode()).hexdigest()


# --------------------------------------------------------------------------------------------------
# checks before the run


def check_output_dir(path: Path, option: str = "--out") -> None:
    """Refuse (OutputError) an output folder that cannot be used; create it if missing."""
    existing = next((p for p in (path, *path.parents) if p.exists() or p.is_symlink()), None)
    if existing is not None and not existing.is_dir():
        if existing == path:
            raise OutputError(f"{option} {path}: exists and is not a directory")
        raise OutputError(f"{option} {path}: a file is in the way: {existing} is not a directory")
    if existing is not None and not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {path}: not writable: no permission to write in {existing}")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{option} {path}: cannot create it ({exc.strerror or exc})") from None
    for name in (*PACKAGE_FILES, "timeseries.csv"):
        if (path / name).is_dir():
            raise OutputError(
                f"{option} {path}: {path / name} is a directory, an output file's name"
            )
    figures = path / "figures"
    if figures.exists() and not figures.is_dir():
        raise OutputError(f"{option} {path}: a file is in the way: {figures} is not a directory")
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{option} {path}: not writable ({exc.strerror or exc})") from None


def _earlier_outputs(path: Path) -> list[Path]:
    """Files an earlier run wrote into `path`: its manifest and the package's output names."""
    found: set[Path] = set()
    with contextlib.suppress(OSError, ValueError, TypeError, AttributeError):
        listed = json.loads((path / "run.json").read_text()).get("files", [])
        for name in listed:
            p = Path(str(name))
            if not p.is_absolute() and ".." not in p.parts:
                found.add(path / p)
    found.update(path / name for name in PACKAGE_FILES)
    for pattern in PACKAGE_PATTERNS:
        found.update(path.glob(pattern))
    return sorted(p for p in found if p.is_file() or p.is_symlink())


# --------------------------------------------------------------------------------------------------
# signals


class _Deferred:
    def __init__(self, guard: SignalGuard) -> None:
        self._guard = guard

    def __enter__(self) -> None:
        self._guard._depth += 1

    def __exit__(self, kind: object, *rest: object) -> None:
        g = self._guard
        g._depth -= 1
        if g._depth == 0 and kind is None and g.received is not None and not g._raised:
            g._raised = True
            raise g.received


class SignalGuard:
    """While entered: the first SIGINT or SIGTERM raises `RunInterrupted` in the main thread; inside
    `deferred()` it waits for the block's end. Later signals are recorded only (the outputs of what
    ran are being written). Outside the main thread it installs nothing."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.received: RunInterrupted | None = None
        self._raised = False
        self._depth = 0
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> SignalGuard:
        with contextlib.suppress(ValueError):  # not the main thread
            for s in self.SIGNALS:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous.clear()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.received is None:
            self.received = RunInterrupted(signum, signal.Signals(signum).name)
        if self._depth == 0 and not self._raised:
            self._raised = True
            raise self.received

    def deferred(self) -> contextlib.AbstractContextManager[None]:
        """A block no signal cuts in half: the interruption is raised at its end."""
        return _Deferred(self)


# --------------------------------------------------------------------------------------------------
# metrics: deterministic vs wall clock, and the run's own criterion


def _is_wall_clock(key: str) -> bool:
    return (
        key == "real_time_factor"
        or key.startswith("control_step_us")
        or "wall" in key
        or key.endswith("_us_median")
    )


def split_timing(metrics: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(metrics without wall-clock figures, the wall-clock figures), nesting kept."""
    kept: dict[str, Any] = {}
    timing: dict[str, Any] = {}
    for key, value in metrics.items():
        if isinstance(value, Mapping):
            k, t = split_timing(value)
            kept[key] = k
            if t:
                timing[key] = t
        elif _is_wall_clock(key):
            timing[key] = value
        else:
            kept[key] = value
    return kept, timing


def _finite(value: object) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(float(value)) else None


def failed_criterion(metrics: Mapping[str, Any]) -> str | None:
    """Why a completed run failed its own criterion (exit 3), or None.

    A fault campaign (`cases`, `cases_passed`) fails when a case did not react as expected; any
    other run when the rod fell, the supervisor stopped, or the main task was lost (flange
    position error after settling > MAIN_TASK_LOST_POSITION_MM, or orientation error >
    MAIN_TASK_LOST_ORIENTATION_DEG)."""
    if "cases" in metrics and "cases_passed" in metrics:
        failed = int(metrics["cases"]) - int(metrics["cases_passed"])
        return (
            f"{failed} of {metrics['cases']} fault cases did not react as expected"
            if failed
            else None
        )
    if metrics.get("fell") is True:
        return "the rod fell"
    stop = metrics.get("stop_reason")
    if isinstance(stop, str) and stop != "none":
        return f"supervisor stop: {stop}"
    pos = _finite(metrics.get("main_task_position_error_max_mm"))
    if pos is not None and pos > MAIN_TASK_LOST_POSITION_MM:
        return (
            f"main task lost: flange position error {pos:.4g} mm after settling "
            f"(> {MAIN_TASK_LOST_POSITION_MM:g} mm)"
        )
    ori = _finite(metrics.get("main_task_orientation_error_max_deg"))
    if ori is not None and ori > MAIN_TASK_LOST_ORIENTATION_DEG:
        return (
            f"main task lost: flange orientation error {ori:.4g} deg after settling "
            f"(> {MAIN_TASK_LOST_ORIENTATION_DEG:g} deg)"
        )
    return None


# --------------------------------------------------------------------------------------------------
# the folder


class RunFolder:
    """A prepared output folder: the manifest, the streamed logs, the final outputs. Also the
    `scenarios.base.RunRecorder` of the run (logs stream here)."""

    def __init__(self, path: Path, info: Mapping[str, Any], guard: SignalGuard | None = None):
        self.path = path
        self.guard = guard
        self.started_perf_s = time.perf_counter()
        self._info = {
            **info,
            "package_version": package_version(),
            "started_utc": utc_now_iso(),
            "ended_utc": None,
            "status": "running",
            "exit_code": None,
            "message": None,
        }
        self._files: list[str] = ["run.json"]
        self._logs: list[tuple[TimeSeriesLog, CsvLogStream]] = []

    @classmethod
    def prepare(
        cls,
        path: Path,
        info: Mapping[str, Any],
        guard: SignalGuard | None = None,
        keep: Sequence[Path] = (),
    ) -> RunFolder:
        """Check `path`, delete an earlier run's outputs there (except the files in `keep`, e.g.
        this run's --config), write run.json ("running")."""
        check_output_dir(path)
        kept = {p.resolve() for p in keep}
        for old in _earlier_outputs(path):
            if old.resolve() in kept:
                continue
            try:
                old.unlink()
            except OSError as exc:
                raise OutputError(
                    f"--out {path}: cannot replace {old} of an earlier run ({exc.strerror or exc})"
                ) from None
        with contextlib.suppress(OSError):
            (path / "figures").rmdir()  # only if empty
        folder = cls(path, info, guard)
        folder.write_manifest()
        return folder

    # RunRecorder
    def new_log(self) -> TimeSeriesLog:
        """The next streamed log: timeseries.csv, timeseries.2.csv, ..."""
        k = len(self._logs) + 1
        name = "timeseries.csv" if k == 1 else f"timeseries.{k}.csv"
        stream = CsvLogStream(self.path / name, LOG_FLUSH_INTERVAL_S)
        self._files.append(name)
        critical = self.guard.deferred if self.guard is not None else contextlib.nullcontext
        log = TimeSeriesLog(stream, critical)
        self._logs.append((log, stream))
        self.write_manifest()
        return log

    def close_logs(self) -> None:
        """Flush and close every streamed log."""
        for _, stream in self._logs:
            stream.close()

    def streamed_log(self, index: int = 0) -> TimeSeries | None:
        """What the `index`-th streamed log holds (None if there is none)."""
        if index >= len(self._logs):
            return None
        return TimeSeries(self._logs[index][0].arrays())

    def streamed_rows(self) -> dict[str, int]:
        """Rows per streamed log file."""
        return {stream.path.name: stream.rows for _, stream in self._logs}

    @contextlib.contextmanager
    def writing(self) -> Iterator[None]:
        """Writing outputs: not cut by a signal (it is raised afterwards)."""
        if self.guard is None:
            yield
            return
        with self.guard.deferred():
            yield

    def record(self, name: str) -> Path:
        """List `name` among the files this run wrote; its path."""
        if name not in self._files:
            self._files.append(name)
        return self.path / name

    def write_text(self, name: str, text: str) -> None:
        """One output file, replaced atomically (a temporary file renamed)."""
        target = self.record(name)
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{target.name}.tmp")
        tmp.write_text(text)
        os.replace(tmp, target)

    def write_metrics(self, metrics: Mapping[str, Any]) -> None:
        """metrics.json (deterministic) and timing.json (wall clock)."""
        kept, timing = split_timing(metrics)
        timing["wall_time_s"] = time.perf_counter() - self.started_perf_s
        self.write_text("metrics.json", _json(kept))
        self.write_text("timing.json", _json(timing))

    def write_log(self, log: TimeSeries) -> None:
        """timeseries.csv: kept as streamed if it holds exactly `log`, else rewritten."""
        streamed = self._logs[0][1] if self._logs else None
        if (
            streamed is not None
            and streamed.rows == len(log)
            and list(self._logs[0][0].arrays()) == list(log.signals)
        ):
            first = self._logs[0][0].arrays()
            if all(np.array_equal(first[k], log[k], equal_nan=True) for k in first):
                return
        target = self.record("timeseries.csv")
        tmp = target.with_name(".timeseries.csv.tmp")
        log.write_csv(tmp)
        os.replace(tmp, target)

    def write_figures(self, figures: Mapping[str, Any]) -> None:
        """figures/NAME.png."""
        if figures:
            (self.path / "figures").mkdir(exist_ok=True)
        for name, fig in figures.items():
            fig.savefig(self.record(f"figures/{name}.png"), dpi=110)

    def traceback_path(self) -> Path:
        """Where an internal error's traceback goes."""
        return self.record("traceback.txt")

    def write_manifest(self) -> None:
        """run.json as it stands."""
        info = {**self._info, "files": sorted(self._files), "logs": self.streamed_rows()}
        tmp = self.path / ".run.json.tmp"
        tmp.write_text(_json(info))
        os.replace(tmp, self.path / "run.json")

    def set_info(self, **values: Any) -> None:
        """Add entries to run.json (written with the next `write_manifest`)."""
        self._info.update(values)

    def finish(self, status: str, exit_code: int, message: str | None = None) -> None:
        """Close the logs and write the final run.json."""
        self.close_logs()
        self._info.update(
            ended_utc=utc_now_iso(), status=status, exit_code=exit_code, message=message
        )
        self.write_manifest()


def _json(data: Mapping[str, Any]) -> str:
    return json.dumps(clean_metrics(data), indent=2, sort_keys=True) + "\n"


def write_traceback(text: str, folder: RunFolder | None) -> Path:
    """The traceback into the run folder, else into a temporary file; returns where."""
    if folder is not None:
        with contextlib.suppress(OSError):
            path = folder.traceback_path()
            path.write_text(text)
            return path
    fd, name = tempfile.mkstemp(prefix="nullspace_balance-traceback-", suffix=".txt")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    return Path(name)


def command_line(argv: Sequence[str]) -> list[str]:
    """The command line as typed (program name shortened to its file name)."""
    return [Path(argv[0]).name, *argv[1:]] if argv else []


def interrupted_outputs(
    folder: RunFolder, fall_threshold_deg: float, interruption: RunInterrupted
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Metrics, log and figures of what ran before `interruption`: the first streamed log (the
    scenario's main closed-loop run); its balancing metrics and fig. 5/6 when it has the signals."""
    log = folder.streamed_log(0)
    metrics: dict[str, Any] = {
        "interrupted": True,
        "signal": interruption.signal_name,
        "samples_logged": len(log) if log is not None else 0,
    }
    figures: dict[str, Any] = {}
    if log is None or len(log) == 0:
        return metrics, figures
    names = set(log.signals)
    if "t_s" in names:
        metrics["simulated_time_s"] = float(log["t_s"][-1])
    needed = {
        "t_s",
        "tilt_true_deg",
        "tilt_measured_deg",
        "p_world_flange_m",
        "x_d_xy_m",
        "r0_xy_m",
        "ik_mode",
        "orientation_error_deg",
        "height_change_m",
        "step_time_us",
    }
    if needed <= names:
        from nullspace_balance.plots.balancing import tcp_trajectory_figure, tilt_figure
        from nullspace_balance.scenarios.closed_loop import ClosedLoopResult, balancing_metrics

        stopped = "stopped" in names and bool(np.any(log["stopped"] > 0.5))
        partial = ClosedLoopResult(
            log=log,
            mode_counts={},
            # the controller's reason is not in the log; the `stopped` column says whether it stopped
            stop_reason="not recorded (interrupted)" if stopped else "none",
            wall_time_s=time.perf_counter() - folder.started_perf_s,
            simulated_time_s=float(log["t_s"][-1]),
        )
        metrics.update(balancing_metrics(partial, fall_threshold_deg))
        metrics["interrupted"] = True
        title = f"interrupted by {interruption.signal_name}"
        figures = {
            "fig5_tilt": tilt_figure(log, f"Inclination angles ({title})"),
            "fig6_tcp": tcp_trajectory_figure(log, f"TCP trajectory ({title})"),
        }
    return metrics, figures
