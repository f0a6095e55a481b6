"""The benchmarks that carry the README's performance figures run and print what they claim to time.

Smoke runs only (a few steps, no timing asserted: figures come from the benchmarks themselves, on a
quiet machine); what is checked is that every line is there with a finite, positive median, that the
closed loops ran, and that the control step's benchmark timed the fused step.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str) -> str:
    done = subprocess.run(
        [sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=300, check=False
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def _median_us(out: str, label: str) -> float:
    match = re.search(rf"^{re.escape(label)}\s+(\S+)\s+(\S+)", out, re.MULTILINE)
    assert match, f"no line {label!r} in:\n{out}"
    return float(match.group(1))


@pytest.mark.acceptance
def test_bench_peers_prints_every_path_and_both_closed_loops() -> None:
    out = _run("benchmarks/bench_peers.py", "40")
    for kernels in ("python", "numba"):
        for path in ("IK step", "whole control step", "whole step, 6 subtasks"):
            median = _median_us(out, f"ours [{kernels}]: {path}")
            assert math.isfinite(median) and median > 0.0
        for scenario in ("stabilize", "interact"):
            match = re.search(rf"^{scenario}\s+{kernels}\s+(\S+)\s+(\S+)\s+(\S+)", out, re.M)
            assert match, out
            sim_s, rtf, step_us = map(float, match.groups())
            assert sim_s > 9.0 and rtf > 0.0 and step_us > 0.0
    assert _median_us(out, "lean reference (daqp direct)") > 0.0
    assert _median_us(out, "machine floor: fixed 20 us of arithmetic") > 0.0
    assert "path timed in 5 interleaved rounds" in out
    if "mink 1.3 solve_ik + integrate" in out:  # the [bench] extra: per round, ours and mink's
        per_round = re.findall(r"^\s+(\d) +(\d+) +(\S+) +(\S+) +(\S+)$", out, re.MULTILINE)
        assert [int(r[0]) for r in per_round] == [1, 2, 3, 4, 5], out
        assert sum(int(r[1]) for r in per_round) == 40  # the counted steps, warm-ups left out


@pytest.mark.acceptance
def test_bench_control_step_times_the_fused_step() -> None:
    out = _run("benchmarks/bench_control_step.py", "40", "--kernels", "numba")
    fused = re.search(r"numba; (\d+) steps fused\)", out)
    assert fused and int(fused.group(1)) >= 35, out
    for label in ("whole step", "whole step, staged (fused off)", "  fused kernel call"):
        assert _median_us(out, label) > 0.0
