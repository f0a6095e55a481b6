"""Tests of the joint-step bounds (paper eq. 18), one per branch, plus invariants."""

from __future__ import annotations

import numpy as np
import pytest

from nullspace_balance.errors import IkInputError
from nullspace_balance.ik.bounds import joint_step_bounds
from nullspace_balance.ik.linear import IkMode
from nullspace_balance.ik.solve import IkSolver

T_S = 0.006
Q_MIN = np.array([-1.0])
Q_MAX = np.array([1.0])
QD_MAX = np.array([2.0])  # v = 0.012 rad per step
V = 2.0 * T_S
MARGIN = 0.1  # soft range [-0.9, 0.9]


def one(q: float, **kwargs: float) -> tuple[float, float]:
    lo, hi = joint_step_bounds(np.array([q]), Q_MIN, Q_MAX, QD_MAX, T_S, MARGIN, **kwargs)
    assert lo.shape == hi.shape == (1,)
    return float(lo[0]), float(hi[0])


def test_middle_of_range_gives_velocity_bounds() -> None:
    assert one(0.0) == pytest.approx((-V, V))


def test_velocity_scale_scales_the_velocity_part() -> None:
    assert one(0.0, velocity_scale=0.25) == pytest.approx((-0.25 * V, 0.25 * V))
    assert one(0.0, velocity_scale=0.0) == (0.0, 0.0)


def test_close_to_lower_soft_limit_position_part_active() -> None:
    lo, hi = one(-0.895)
    assert lo == pytest.approx(-0.9 - (-0.895))  # stops exactly at the soft limit
    assert hi == pytest.approx(V)


def test_close_to_upper_soft_limit_position_part_active() -> None:
    lo, hi = one(0.893)
    assert lo == pytest.approx(-V)
    assert hi == pytest.approx(0.9 - 0.893)


def test_on_the_soft_limit_cannot_move_out() -> None:
    assert one(-0.9) == pytest.approx((0.0, V))
    assert one(0.9) == pytest.approx((-V, 0.0))


def test_slightly_beyond_lower_soft_limit_is_brought_back_exactly() -> None:
    d = 0.002  # < recovery_fraction * v = 0.006
    lo, hi = one(-0.9 - d)
    assert lo == pytest.approx(d)  # forced back onto the soft limit, not beyond
    assert hi == pytest.approx(V)


def test_far_beyond_lower_soft_limit_is_brought_back_rate_limited() -> None:
    lo, hi = one(-0.95)  # inside the margin, 0.05 > 0.5 v
    assert lo == pytest.approx(0.5 * V)
    assert hi == pytest.approx(V)
    lo, hi = one(-1.3)  # beyond the hard limit
    assert (lo, hi) == pytest.approx((0.5 * V, V))


def test_beyond_upper_soft_limit_mirrors() -> None:
    assert one(0.9 + 0.002) == pytest.approx((-V, -0.002))
    assert one(1.2) == pytest.approx((-V, -0.5 * V))


def test_recovery_fraction_zero_only_forbids_moving_out() -> None:
    assert one(-0.95, recovery_fraction=0.0) == pytest.approx((0.0, V))
    assert one(0.95, recovery_fraction=0.0) == pytest.approx((-V, 0.0))
    assert one(0.95, recovery_fraction=1.0) == pytest.approx((-V, -V))


def test_narrow_soft_range_beyond_limit_stays_consistent() -> None:
    # soft range [-0.001, 0.001]: position part on the far side is smaller than v
    lo, hi = joint_step_bounds(
        np.array([-0.01]), Q_MIN, Q_MAX, QD_MAX, T_S, position_margin_rad=0.999
    )
    assert lo[0] == pytest.approx(0.5 * V)
    assert hi[0] == pytest.approx(0.011)  # up to the upper soft limit, not past it
    assert lo[0] <= hi[0]


def test_invariants_on_random_states() -> None:
    rng = np.random.default_rng(0)
    n = 7
    q_min = -rng.uniform(1.0, 3.0, n)
    q_max = rng.uniform(1.0, 3.0, n)
    qd_max = rng.uniform(0.5, 3.0, n)
    margin = 0.05
    for _ in range(500):
        q = rng.uniform(q_min - 0.3, q_max + 0.3)
        scale = float(rng.uniform(0.0, 1.0))
        lo, hi = joint_step_bounds(q, q_min, q_max, qd_max, T_S, margin, scale)
        v = scale * qd_max * T_S
        assert (lo <= hi).all()
        assert (lo >= -v - 1e-15).all() and (hi <= v + 1e-15).all()
        inside = (q >= q_min) & (q <= q_max)
        for dq in (lo, hi):
            assert (q + dq <= q_max)[inside].all() and (q + dq >= q_min)[inside].all()
        below = q < q_min + margin
        above = q > q_max - margin
        assert (lo[below] >= 0.0).all()  # never further out
        assert (hi[above] <= 0.0).all()
        assert (hi[below] > 0.0).all() or scale == 0.0  # a move back is possible
        assert (lo[above] < 0.0).all() or scale == 0.0


def test_non_finite_q_gives_nan_bounds_and_solver_holds() -> None:
    n = 7
    q = np.zeros(n)
    q[2] = np.nan
    lo, hi = joint_step_bounds(q, -np.ones(n), np.ones(n), np.ones(n), T_S)
    assert np.isnan(lo[2]) and np.isnan(hi[2])
    assert np.isfinite(np.delete(lo, 2)).all() and np.isfinite(np.delete(hi, 2)).all()
    rng = np.random.default_rng(1)
    step = IkSolver(n, 5).solve(rng.standard_normal((5, n)), np.zeros(5), [], lo, hi)
    assert step.mode is IkMode.HOLD and "dq_min_rad" in step.solver_status
    assert np.isfinite(step.dq_rad).all()


def test_bounds_feed_the_solver() -> None:
    rng = np.random.default_rng(2)
    n = 7
    q = rng.uniform(-1.0, 1.0, n)
    lo, hi = joint_step_bounds(q, -2.0 * np.ones(n), 2.0 * np.ones(n), 1.5 * np.ones(n), T_S)
    J = rng.standard_normal((5, n))
    step = IkSolver(n, 5).solve(J, 1e-3 * rng.standard_normal(5), [], lo, hi)
    assert step.mode is IkMode.HARD
    assert (step.dq_rad >= lo).all() and (step.dq_rad <= hi).all()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"q_rad": np.zeros(2)}, "q_min_rad must have shape"),
        ({"q_rad": np.zeros((1, 1))}, "q_rad must have shape"),
        ({"qd_max_rad_s": np.array([0.0])}, "qd_max_rad_s"),
        ({"qd_max_rad_s": np.array([np.nan])}, "qd_max_rad_s"),
        ({"q_min_rad": np.array([np.nan])}, "finite"),
        ({"sample_time_s": 0.0}, "sample_time_s"),
        ({"position_margin_rad": -0.1}, "position_margin_rad"),
        ({"position_margin_rad": 1.0}, "joints \\[0\\]"),
        ({"q_min_rad": np.array([2.0])}, "joints \\[0\\]"),
        ({"velocity_scale": 1.5}, "velocity_scale"),
        ({"recovery_fraction": -0.1}, "recovery_fraction"),
        ({"q_rad": ["x"]}, "q_rad is not a float array"),
    ],
)
def test_invalid_configuration_is_refused(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {
        "q_rad": np.zeros(1),
        "q_min_rad": Q_MIN,
        "q_max_rad": Q_MAX,
        "qd_max_rad_s": QD_MAX,
        "sample_time_s": T_S,
        "position_margin_rad": MARGIN,
    }
    args.update(kwargs)
    with pytest.raises(IkInputError, match=match):
        joint_step_bounds(**args)  # type: ignore[arg-type]


def test_branch_free_bounds_equal_the_piecewise_definition() -> None:
    """Eq. 18 with the recovery rule written out case by case (the module docstring) equals the
    implementation's min / max form exactly, also at and beyond the soft limits and for NaN."""
    rng = np.random.default_rng(5)
    n = 7
    q_min, q_max = -rng.uniform(1.0, 3.0, n), rng.uniform(1.0, 3.0, n)
    qd_max = rng.uniform(1.0, 2.0, n)
    T, margin, scale, recovery = 0.006, 0.05, 0.8, 0.5
    v = scale * qd_max * T
    for _ in range(3000):
        q = rng.uniform(q_min - 0.2, q_max + 0.2)
        near = rng.random(n) < 0.5
        q = np.where(near, q_min + margin + rng.normal(0, 0.01, n), q)
        if rng.random() < 0.05:
            q[rng.integers(n)] = np.nan
        lo, hi = joint_step_bounds(q, q_min, q_max, qd_max, T, margin, scale,
                                   recovery_fraction=recovery)  # fmt: skip
        for i in range(n):
            p_lo = q_min[i] + margin - q[i]
            p_hi = q_max[i] - margin - q[i]
            if np.isnan(q[i]):
                assert np.isnan(lo[i]) and np.isnan(hi[i])
                continue
            if p_lo > 0.0:  # below the lower soft limit
                expected = (min(p_lo, recovery * v[i]), min(v[i], p_hi))
            elif p_hi < 0.0:  # above the upper soft limit
                expected = (max(-v[i], p_lo), max(p_hi, -recovery * v[i]))
            else:
                expected = (max(-v[i], p_lo), min(v[i], p_hi))
            assert (lo[i], hi[i]) == expected
