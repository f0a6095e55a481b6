"""A timed loop's habits: Python's cyclic garbage collector paused (`[performance] pause_gc_in_loop`)
and the process pinned to one CPU (`[performance] loop_cpu`).

A control step allocates a few dozen short-lived objects that reference counting frees; every ~700
allocations the cyclic collector still scans the young generation, which costs a step 10-50 us at
random (the p99 of the step) and the median ~10 % (`benchmarks/bench_peers.py`). A scenario's loop
creates no reference cycles per step (the garbage found after a run with the collector off does not
grow with the run's length: tests/test_realtime.py), so pausing it for a bounded loop costs no
memory: everything from before the loop is frozen (not scanned during it), the collector is
disabled, and on exit both are undone (the collector then runs when it would have). Live loops,
which run for hours, keep the collector on.

A process that the scheduler moves to the other core finds its caches cold there. On this 2-core VM,
pinning mostly removes the bad replays: over 17 replays of 1000 whole steps each way (thread CPU
clock, the machine's fast phase), the p99 was 22.8-31.9 us pinned against 22.9-56.7 us free (their
medians 28.2 and 29.8). Real-time control does the same (a control thread on its own core);
`benchmarks/bench_peers.py` pins itself. A sweep's workers leave it off, or they would share one
core.
"""

from __future__ import annotations

import gc
import os
from collections.abc import Iterator
from contextlib import contextmanager

from nullspace_balance.errors import ConfigError


@contextmanager
def paused_gc(enabled: bool = True) -> Iterator[None]:
    """Within the block: the cyclic collector off (`enabled`; else nothing changes). It is
    restored on exit, exceptions included; an outer pause is left as it was."""
    if not enabled or not gc.isenabled():
        yield
        return
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        gc.enable()


def allowed_cpus() -> list[int]:
    """The CPUs this process may run on (empty where the platform cannot pin a process)."""
    getaffinity = getattr(os, "sched_getaffinity", None)
    return sorted(getaffinity(0)) if getaffinity is not None else []


def check_cpu(cpu: int) -> list[int]:
    """Raise a ConfigError unless `cpu` is -1 or one of this process's CPUs (on a platform that
    can pin a process); returns the process's CPUs."""
    allowed = allowed_cpus()
    if cpu == -1:
        return allowed
    if not allowed:
        raise ConfigError(
            f"performance.loop_cpu {cpu}: this platform cannot pin a process "
            "(no os.sched_setaffinity); -1 (not pinned) is accepted"
        )
    if cpu not in allowed:
        raise ConfigError(
            f"performance.loop_cpu {cpu}: not one of this process's CPUs {allowed}; one of "
            "those or -1 (not pinned) is accepted"
        )
    return allowed


@contextmanager
def pinned_to_cpu(cpu: int) -> Iterator[None]:
    """Within the block: this process runs on CPU `cpu` only (-1: nothing changes). The previous
    CPU set is restored on exit, exceptions included. A CPU that is not one of the process's, or
    a platform without `os.sched_setaffinity`, is refused with a ConfigError before anything
    changes (`check_cpu`)."""
    allowed = check_cpu(cpu)
    if cpu == -1:
        yield
        return
    before = set(allowed)
    os.sched_setaffinity(0, {cpu})
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)
