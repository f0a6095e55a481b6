"""The paper's text the report quotes: $NULLSPACE_BALANCE_PAPER, else /work/shared/paper.txt."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

PAPER_CANDIDATES = (os.environ.get("NULLSPACE_BALANCE_PAPER", ""), "/work/shared/paper.txt")


@pytest.fixture(scope="session")
def paper_text() -> str:
    for candidate in PAPER_CANDIDATES:
        if candidate and Path(candidate).is_file():
            return Path(candidate).read_text(encoding="utf-8")
    pytest.skip("the paper's text is not here (set NULLSPACE_BALANCE_PAPER to its path)")
