"""The verdict criteria: each check on either side of its threshold, bounds scaled from a reference
metric, missing or non-finite values, the verdict of several checks; and the fig. 6 deviation
metrics on logs whose answer is known."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from nullspace_balance.log import TimeSeries
from nullspace_balance.report.experiments import (
    EXPERIMENTS,
    Check,
    metric_value,
    tcp_offset_metrics,
    verdict_of,
)


def _nested(path: str, value: Any, into: dict[str, Any] | None = None) -> dict[str, Any]:
    out = {} if into is None else into
    node = out
    *parents, leaf = path.split(".")
    for p in parents:
        node = node.setdefault(p, {})
    node[leaf] = value
    return out


@pytest.mark.parametrize(
    ("op", "below", "at", "above"),
    [
        ("<", True, False, False),
        ("<=", True, True, False),
        (">", False, False, True),
        (">=", False, True, True),
        ("==", False, True, False),
    ],
)
def test_a_check_on_either_side_of_its_threshold(
    op: Any, below: bool, at: bool, above: bool
) -> None:
    check = Check("a.b", op, 2.0)
    for value, expected in ((2.0 - 1e-9, below), (2.0, at), (2.0 + 1e-9, above)):
        outcome = check.evaluate(_nested("a.b", value))
        assert outcome.passed is expected, (op, value)
        assert outcome.bound == 2.0 and outcome.value == value


def test_a_bound_scaled_from_a_reference_metric() -> None:
    check = Check("during", "<=", 0.05, "baseline", 1.5)  # during <= 1.5 x baseline + 0.05
    assert check.describe() == "during <= 1.5 x baseline + 0.05"
    assert check.evaluate({"during": 0.199, "baseline": 0.1}).passed
    assert not check.evaluate({"during": 0.201, "baseline": 0.1}).passed
    assert check.evaluate({"during": 0.2, "baseline": 0.1}).bound == pytest.approx(0.2)
    lower = Check("with", "<", 0.0, "without")
    assert lower.evaluate({"with": 2.5, "without": 6.0}).passed
    assert not lower.evaluate({"with": 6.0, "without": 6.0}).passed


def test_missing_non_finite_and_wrong_type_values_fail() -> None:
    check = Check("x", ">=", 0.0)
    for metrics in (
        {},
        {"x": None},
        {"x": math.nan},
        {"x": math.inf * -1},
        {"x": "0.5"},
        {"x": True},
    ):
        outcome = check.evaluate(metrics)
        assert not outcome.passed and outcome.note, metrics
    assert not Check("x", ">=", 0.0, "ref").evaluate({"x": 1.0}).passed  # no reference value
    flag = Check("fell", "==", False)
    assert flag.evaluate({"fell": False}).passed
    assert not flag.evaluate({"fell": True}).passed
    assert not flag.evaluate({"fell": 0}).passed  # a number is not a true/false metric


def test_the_verdict_of_several_checks() -> None:
    checks = [Check("a", "<=", 1.0), Check("b", "<=", 1.0)]

    def verdict(a: float, b: float) -> str:
        return verdict_of([c.evaluate({"a": a, "b": b}) for c in checks])

    assert verdict(0.5, 0.5) == "holds"
    assert verdict(0.5, 1.5) == "partly"
    assert verdict(1.5, 1.5) == "does not hold"
    assert verdict_of([]) == "does not hold"  # no criterion is no evidence


def _metrics_at_the_bound(check: Check, side: float) -> dict[str, Any]:
    """Metrics that put `check`'s value just inside (side = +1) or just outside (-1) its bound."""
    if isinstance(check.offset, bool):
        return _nested(check.metric, check.offset if side > 0 else not check.offset)
    metrics: dict[str, Any] = {}
    bound = float(check.offset)
    if check.reference is not None:
        _nested(check.reference, 3.0, metrics)
        bound += check.scale * 3.0
    eps = 1e-6 * max(1.0, abs(bound))
    step = {"<": -eps, "<=": -eps, ">": eps, ">=": eps}
    if check.op == "==":
        value = bound if side > 0 else bound + 1.0
    else:
        value = bound + side * step[check.op]
    return _nested(check.metric, value, metrics)


CHECKS = [(e.name, i, c) for e in EXPERIMENTS for i, c in enumerate(e.checks)]


@pytest.mark.parametrize(("name", "index", "check"), CHECKS, ids=[f"{n}-{i}" for n, i, _ in CHECKS])
def test_every_catalogue_check_decides_on_its_threshold(
    name: str, index: int, check: Check
) -> None:
    assert check.evaluate(_metrics_at_the_bound(check, +1.0)).passed
    assert not check.evaluate(_metrics_at_the_bound(check, -1.0)).passed


def test_every_experiment_has_a_criterion_and_headline_metrics() -> None:
    names = [e.name for e in EXPERIMENTS]
    assert len(set(names)) == len(names)
    for e in EXPERIMENTS:
        assert e.checks and e.headline, e.name


def _offset_log(dev_xy_m: np.ndarray, t_s: np.ndarray) -> TimeSeries:
    r0 = np.tile([0.5, -0.2], (len(t_s), 1))
    p = np.column_stack([r0 + dev_xy_m, np.full(len(t_s), 1.0)])
    return TimeSeries({"t_s": t_s, "p_world_flange_m": p, "r0_xy_m": r0})


def test_tcp_offset_metrics_of_a_settled_and_of_a_growing_deviation() -> None:
    t = np.arange(1, 2001) * 0.01  # 20 s
    settled = np.column_stack([0.07 * (1 - np.exp(-t / 1.0)), 0.07 * (1 - np.exp(-t / 1.0))])
    m = tcp_offset_metrics(_offset_log(settled, t))
    assert m["tcp_deviation_last_quarter_mean_m"] == pytest.approx(0.07 * math.sqrt(2), rel=1e-4)
    assert m["tcp_deviation_growth_m"] < 1e-4
    assert m["tcp_deviation_second_half_max_m"] == pytest.approx(0.07 * math.sqrt(2), rel=1e-4)
    growing = np.column_stack([0.01 * t, np.zeros_like(t)])  # 1 cm/s
    g = tcp_offset_metrics(_offset_log(growing, t))
    # mean over 15-20 s minus mean over 10-15 s: 5 s at 1 cm/s
    assert g["tcp_deviation_growth_m"] == pytest.approx(0.05, rel=1e-2)
    assert g["tcp_deviation_second_half_max_m"] == pytest.approx(0.2, rel=1e-3)


def test_metric_paths() -> None:
    metrics = {"qp": {"clipped_steps": 0}, "fell": False}
    assert metric_value(metrics, "qp.clipped_steps") == 0
    assert metric_value(metrics, "fell") is False
    assert metric_value(metrics, "qp.missing") is None
    assert metric_value(metrics, "fell.x") is None
