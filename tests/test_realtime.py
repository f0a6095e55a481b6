"""`realtime.paused_gc`: the collector is off inside, restored after; loops make no garbage cycles.
`realtime.pinned_to_cpu`: the process on one CPU inside, its CPU set restored after; bad CPUs refused."""

from __future__ import annotations

import gc
import os

import pytest

from nullspace_balance.config import load_config
from nullspace_balance.errors import ConfigError
from nullspace_balance.realtime import allowed_cpus, paused_gc, pinned_to_cpu
from nullspace_balance.scenarios.base import RunRequest
from nullspace_balance.scenarios.catalogue import get_scenario


def test_paused_inside_and_restored_after_even_on_error() -> None:
    assert gc.isenabled()
    with paused_gc():
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 0  # what existed before the loop is not scanned
        with paused_gc():  # an inner pause leaves the outer one as it was
            assert not gc.isenabled()
        assert not gc.isenabled()
    assert gc.isenabled() and gc.get_freeze_count() == 0
    with pytest.raises(RuntimeError), paused_gc():
        raise RuntimeError("boom")
    assert gc.isenabled() and gc.get_freeze_count() == 0
    with paused_gc(enabled=False):
        assert gc.isenabled()


def test_config_switch_defaults_on_and_can_be_turned_off() -> None:
    assert load_config().performance.pause_gc_in_loop is True
    assert (
        load_config(overrides=["performance.pause_gc_in_loop=false"]).performance.pause_gc_in_loop
        is False
    )


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="the platform cannot pin")
def test_pinned_inside_and_restored_after_even_on_error() -> None:
    before = allowed_cpus()
    cpu = before[-1]
    with pinned_to_cpu(cpu):
        assert allowed_cpus() == [cpu]
    assert allowed_cpus() == before
    with pytest.raises(RuntimeError), pinned_to_cpu(cpu):
        raise RuntimeError("boom")
    assert allowed_cpus() == before
    with pinned_to_cpu(-1):
        assert allowed_cpus() == before


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="the platform cannot pin")
def test_a_cpu_not_the_process_s_is_refused_before_anything_changes() -> None:
    before = allowed_cpus()
    missing = max(before) + 1
    refused = rf"loop_cpu {missing}: not one of .* -1 \(not pinned\)"
    with pytest.raises(ConfigError, match=refused), pinned_to_cpu(missing):
        pass
    assert allowed_cpus() == before


def test_loop_cpu_defaults_off_and_is_validated() -> None:
    assert load_config().performance.loop_cpu == -1
    assert load_config(overrides=["performance.loop_cpu=0"]).performance.loop_cpu == 0
    with pytest.raises(ConfigError, match="loop_cpu"):
        load_config(overrides=["performance.loop_cpu=-2"])


@pytest.mark.acceptance
@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="the platform cannot pin")
def test_a_pinned_closed_loop_runs_on_its_cpu_and_gives_it_back() -> None:
    """`[performance] loop_cpu` pins the scenario's loop: the same metrics, the CPU set after."""
    from nullspace_balance.scenarios import closed_loop

    before = allowed_cpus()
    seen: list[list[int]] = []
    scenario = get_scenario("stabilize")
    results = []
    for cpu in (-1, before[-1]):
        config = load_config(None, [f"performance.loop_cpu={cpu}"], extra=scenario.config_defaults)
        original = closed_loop.pinned_to_cpu

        def spy(c: int, original=original):  # type: ignore[no-untyped-def]
            seen.append([c])
            return original(c)

        closed_loop.pinned_to_cpu = spy  # type: ignore[assignment]
        try:
            results.append(scenario.run(RunRequest(config, 0, 0.3)).metrics)
        finally:
            closed_loop.pinned_to_cpu = original  # type: ignore[assignment]
    assert seen == [[-1], [before[-1]]]
    assert allowed_cpus() == before
    timing = ("real_time_factor", "control_step_us_median")
    same = [
        {k: repr(v) for k, v in r.items() if k not in timing and "wall" not in k} for r in results
    ]
    assert same[0] == same[1]  # (repr: NaN metrics of a run this short compare equal)


@pytest.mark.acceptance
def test_a_closed_loop_makes_no_reference_cycles_per_step() -> None:
    """With the collector off, the garbage cycles a run leaves do not grow with its length: a
    paused collector costs a bounded loop no memory."""
    scenario = get_scenario("stabilize")
    config = load_config(None, [], extra=scenario.config_defaults)
    found = []
    for duration_s in (1.0, 1.0, 3.0):  # the first run loads what a process loads once
        gc.collect()
        gc.disable()
        try:
            result = scenario.run(RunRequest(config, 0, duration_s))
            del result
        finally:
            gc.enable()
        found.append(gc.collect())
    assert found[2] == found[1], found  # 3 s of steps left no more cycles than 1 s


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="the platform cannot pin")
def test_a_run_on_a_cpu_it_cannot_use_is_refused_before_it_starts() -> None:
    """`check_design` (the CLI's, the sweep's and the report's check before a run) refuses it."""
    from nullspace_balance.controller.loop import check_design

    missing = max(allowed_cpus()) + 1
    with pytest.raises(ConfigError, match=f"performance.loop_cpu {missing}: not one of"):
        check_design(load_config(overrides=[f"performance.loop_cpu={missing}"]))
    check_design(load_config(overrides=[f"performance.loop_cpu={allowed_cpus()[0]}"]))
