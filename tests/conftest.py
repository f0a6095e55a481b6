"""Shared fixtures: the default configuration, a compiled model, the CLI in a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import mujoco
import pytest

from nullspace_balance.config import EXACT_PLANT_OVERRIDES, Config, load_config
from nullspace_balance.kernels import numba_available
from nullspace_balance.model.build import build_model


@pytest.fixture(
    params=[
        "python",
        pytest.param(
            "numba",
            marks=pytest.mark.skipif(not numba_available(), reason="numba is not installed"),
        ),
    ]
)
def kernels(request: pytest.FixtureRequest) -> str:
    """`[performance] kernels` of an exactness test: the numpy path, and numba's where installed."""
    return str(request.param)


SRC = Path(__file__).resolve().parents[1] / "src"


def _start_cli(args: list[str]) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(SRC), "MPLBACKEND": "Agg", "COLUMNS": "200"}
    return subprocess.Popen(
        [sys.executable, "-m", "nullspace_balance.cli", *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.fixture(scope="session")
def start_cli() -> Callable[[list[str]], subprocess.Popen[str]]:
    """Starts `nullspace-balance ARGS` in a subprocess as a user would (this checkout's source first)."""
    return _start_cli


@pytest.fixture(scope="session")
def default_config() -> Config:
    return load_config()


@pytest.fixture(scope="session")
def exact_config() -> Config:
    """The default configuration on the exact plant (the robot equals its model)."""
    return load_config(overrides=EXACT_PLANT_OVERRIDES)


@pytest.fixture(scope="session")
def model(default_config: Config) -> mujoco.MjModel:
    return build_model(default_config)
