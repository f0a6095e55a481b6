"""Shared fixtures: the default configuration and a compiled model."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import mujoco
import pytest

from nullspace_balance.config import Config, load_config
from nullspace_balance.model.build import build_model


@pytest.fixture(scope="session")
def default_config() -> Config:
    return load_config()


@pytest.fixture(scope="session")
def model(default_config: Config) -> mujoco.MjModel:
    return build_model(default_config)
