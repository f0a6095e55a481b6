"""Issue 11: SIGINT and SIGTERM end `run` and `live` cleanly. The command runs in a subprocess, the
signal comes once it is under way; what ran is read back: the streamed log, metrics with
`interrupted: true`, the figures, run.json; for `live` the session summary."""

from __future__ import annotations

import csv
import itertools
import json
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest


def _rows(path: Path) -> int:
    if not path.is_file():
        return 0
    return max(0, len(path.read_text().splitlines()) - 1)


@pytest.mark.acceptance
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_ends_run_with_log_metrics_and_figures_of_what_ran(
    tmp_path: Path,
    sig: signal.Signals,
    code: int,
    start_cli: Callable[[list[str]], subprocess.Popen[str]],
) -> None:
    out = tmp_path / "o"
    proc = start_cli(["run", "stabilize", "--duration", "60", "--out", str(out)])
    try:
        # the log streams while the run goes: rows arrive on disk before the run ends
        deadline = time.monotonic() + 90.0
        while _rows(out / "timeseries.csv") < 150 and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.1)
        streamed = _rows(out / "timeseries.csv")
        assert streamed >= 150  # about 1 s simulated, on disk while running
        run = json.loads((out / "run.json").read_text())
        assert run["status"] == "running" and run["exit_code"] is None
        assert run["command_line"] == [
            "cli.py",
            "run",
            "stabilize",
            "--duration",
            "60",
            "--out",
            str(out),
        ]
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, stderr
    assert "Traceback" not in stdout + stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"interrupted by {sig.name}" in lines[0], stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["interrupted"] is True and metrics["signal"] == sig.name
    assert metrics["fell"] is False and metrics["settling_time_s"] < 2.0
    with (out / "timeseries.csv").open() as fh:
        table = list(csv.DictReader(fh))
    # complete: every step up to the signal, no torn last row, in step with the metrics
    assert len(table) == metrics["samples_logged"] >= streamed
    assert all(len(row) == len(table[0]) and None not in row.values() for row in table)
    t = [float(row["t_s"]) for row in table]
    assert all(abs(b - a - 0.006) < 1e-9 for a, b in itertools.pairwise(t))
    assert abs(t[-1] - metrics["simulated_time_s"]) < 1e-9
    assert (out / "figures" / "fig5_tilt.png").stat().st_size > 1000
    assert (out / "figures" / "fig6_tcp.png").stat().st_size > 1000
    run = json.loads((out / "run.json").read_text())
    assert (run["status"], run["exit_code"]) == ("interrupted", code)
    assert run["logs"] == {"timeseries.csv": len(table)}
    assert "real_time_factor" in json.loads((out / "timing.json").read_text())


@pytest.mark.acceptance
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_ends_live_with_the_session_summary(
    sig: signal.Signals, code: int, start_cli: Callable[[list[str]], subprocess.Popen[str]]
) -> None:
    proc = start_cli(["live", "--no-viewer", "--panel", "--port", "0"])
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()  # the panel's URL, printed once the server listens
        assert first.startswith("control panel: http://127.0.0.1:") and "?token=" in first
        time.sleep(1.5)  # a few hundred control steps
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, stderr
    assert "Traceback" not in stdout + stderr
    assert "control_steps" in stdout and "overruns" in stdout and "real_time_factor" in stdout
    rows = {
        cells[1].strip(): cells[2].strip()
        for ln in stdout.splitlines()
        if len(cells := ln.split("│")) == 4
    }
    assert rows["interrupted_by"] == sig.name
    steps = int(rows["control_steps"])
    assert steps > 50
    assert f"interrupted by {sig.name}" in stderr
