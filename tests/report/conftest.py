"""The paper's text the report quotes: $NULLSPACE_BALANCE_PAPER, else shared/paper.txt beside the checkout."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

PAPER_CANDIDATES = (
    os.environ.get("NULLSPACE_BALANCE_PAPER", ""),
    str(
        Path(__file__).resolve().parents[3] / "shared" / "paper.txt"
    ),  # shared/ beside the checkout
    "/work/shared/paper.txt",
)


def _paper() -> str | None:
    for candidate in PAPER_CANDIDATES:
        if candidate and Path(candidate).is_file():
            return Path(candidate).read_text(encoding="utf-8")
    return None


@pytest.fixture(scope="session")
def paper_text() -> str:
    text = _paper()
    if text is None:
        pytest.skip("the paper's text is not here (set NULLSPACE_BALANCE_PAPER to its path)")
    return text


@pytest.fixture(scope="session")
def paper_text_if_here() -> str | None:
    """The paper's text, or None (the test then checks everything else)."""
    return _paper()
