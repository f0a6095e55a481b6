"""The frame of the arm's plane that the interaction scripts are written in."""

from __future__ import annotations

import numpy as np
import pytest

from nullspace_balance.errors import ConfigError
from nullspace_balance.scenarios.arm_plane import plane_frame


def test_plane_frame_is_a_rotation_with_the_normal_of_the_three_points() -> None:
    rng = np.random.default_rng(5)
    for _ in range(50):
        s, e, w = rng.normal(size=(3, 3))
        R = plane_frame(s, e, w)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        normal = R[:, 1]
        assert normal @ (e - s) == pytest.approx(0.0, abs=1e-12)
        assert normal @ (w - s) == pytest.approx(0.0, abs=1e-12)
        assert normal @ np.cross(e - s, w - s) > 0.0  # its sign: (e - s) x (w - s)
        assert R[2, 0] == pytest.approx(0.0, abs=1e-12)  # in-plane horizontal
        assert R[2, 2] >= 0.0  # in-plane up


def test_a_vertical_plane_through_the_x_axis_gives_the_world_axes_exactly() -> None:
    R = plane_frame(
        np.array([0.0, 0.0, 0.36]), np.array([0.12, 0.0, 0.76]), np.array([0.5, 0.0, 0.9])
    )
    np.testing.assert_array_equal(R, np.eye(3))


def test_a_straight_arm_has_no_plane() -> None:
    with pytest.raises(ConfigError, match=r"robot\.initial_q_rad"):
        plane_frame(np.zeros(3), np.array([0.0, 0.0, 0.3]), np.array([0.0, 0.0, 0.7]))
