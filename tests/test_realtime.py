"""`realtime.paused_gc`: the collector is off inside, restored after; loops make no garbage cycles."""

from __future__ import annotations

import gc

import pytest

from nullspace_balance.config import load_config
from nullspace_balance.realtime import paused_gc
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
