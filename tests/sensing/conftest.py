"""Helpers of the sensing tests."""

from __future__ import annotations

import numpy as np
import pytest

from nullspace_balance.robot import SensorFrame


class ReplayEstimator:
    """A stand-in estimator returning a scripted raw estimate (the rest-offset learner's logic
    only)."""

    def __init__(self, values: list[np.ndarray]) -> None:
        self.values = values
        self.k = 0

    @property
    def estimate_nm(self) -> np.ndarray:
        return self.values[max(self.k - 1, 0)].copy()

    def reset(self, frame: SensorFrame) -> None:
        self.k = 1

    def update(self, frame: SensorFrame) -> np.ndarray:
        self.k += 1
        return self.values[self.k - 1].copy()


@pytest.fixture
def replay_estimator() -> type[ReplayEstimator]:
    """The scripted stand-in estimator class (wrapped by `RestOffsetEstimator` in the tests)."""
    return ReplayEstimator
