"""Shared fixtures: the default configuration and a compiled model."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import mujoco
import pytest

from nullspace_balance.config import EXACT_PLANT_OVERRIDES, Config, load_config
from nullspace_balance.model.build import build_model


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
