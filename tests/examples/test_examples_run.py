"""The examples stay runnable and true to what they print."""

from __future__ import annotations

import runpy
from pathlib import Path

import pytest

pytestmark = pytest.mark.acceptance  # closed-loop runs in the simulator

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def test_library_loop_balances() -> None:
    module = runpy.run_path(str(EXAMPLES / "library_loop.py"))
    assert module["main"](4.0) < 0.5  # measured tilt (incl. 0.05 deg sensor noise) after settling
