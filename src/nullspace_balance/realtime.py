"""Python's cyclic garbage collector out of a timed loop (`[performance] pause_gc_in_loop`).

A control step allocates a few dozen short-lived objects that reference counting frees; every ~700
allocations the cyclic collector still scans the young generation, which costs a step 10-50 us at
random (the p99 of the step) and the median ~10 % (`benchmarks/bench_peers.py`). A scenario's loop
creates no reference cycles per step (the garbage found after a run with the collector off does not
grow with the run's length: tests/test_realtime.py), so pausing it for a bounded loop costs no
memory: everything from before the loop is frozen (not scanned during it), the collector is
disabled, and on exit both are undone (the collector then runs when it would have). Live loops,
which run for hours, keep the collector on.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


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
