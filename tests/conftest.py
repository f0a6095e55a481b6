"""Shared fixtures: the default configuration and a compiled model."""

from __future__ import annotations

import os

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
