"""Shared fixture of the lab tests: a real-time `LabApp` on a free loopback port, run in a thread."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest

from nullspace_balance.config import load_config


@pytest.fixture(scope="module")
def lab() -> Iterator[object]:
    """One lab per test module (viser is imported only by the modules that use it)."""
    pytest.importorskip("viser")
    from nullspace_balance.live.lab import LabApp

    app = LabApp(load_config(), port=0, real_time=True)
    stop = threading.Event()
    thread = threading.Thread(target=app.run, kwargs={"stop": stop}, daemon=True)
    thread.start()
    yield app
    stop.set()
    thread.join(timeout=10)
    app.close()
