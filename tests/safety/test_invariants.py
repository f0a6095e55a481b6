"""The campaign's invariant checker on synthetic logs: each kind of violation is counted, at the
step it happens, and a clean log has none."""

from __future__ import annotations

import numpy as np

from nullspace_balance.robot import RobotDescription
from nullspace_balance.safety.invariants import check_invariants

TA = 0.006
N = 50


def _description() -> RobotDescription:
    return RobotDescription(
        name="two_joint",
        joint_names=("a", "b"),
        q_min_rad=np.array([-1.0, -2.0]),
        q_max_rad=np.array([1.0, 2.0]),
        qd_max_rad_s=np.array([1.0, 1.0]),
        tau_max_nm=np.array([10.0, 10.0]),
        sample_time_s=TA,
    )


def _clean() -> dict[str, np.ndarray]:
    t = TA * np.arange(1, N + 1)
    q = np.column_stack([0.5 * np.sin(t), 0.1 * t])  # well inside the ranges and speeds
    qd = np.column_stack([0.5 * np.cos(t), np.full(N, 0.1)])
    return {"t_s": t, "q_cmd_rad": q.copy(), "q_rad": q, "qd_rad_s": qd}


def _check(log: dict[str, np.ndarray], **kw: object):  # type: ignore[no-untyped-def]
    return check_invariants(
        log["t_s"], log["q_cmd_rad"], log["q_rad"], log["qd_rad_s"], _description(), **kw
    )


def test_a_clean_log_has_no_violation() -> None:
    report = _check(_clean(), obstacle_distance_m=np.full(N, 0.1), expected_samples=N)
    assert report.total == 0 and report.first_violation_t_s is None and report.samples == N


def test_a_nan_command_is_counted() -> None:
    log = _clean()
    log["q_cmd_rad"][10, 1] = np.nan
    log["q_cmd_rad"][11, 0] = np.inf
    report = _check(log)
    assert report.non_finite_commands == 2
    assert report.first_violation_t_s == log["t_s"][10]


def test_position_and_velocity_limit_violations_are_counted() -> None:
    log = _clean()
    log["q_rad"][5, 0] = 1.0 + 1e-6  # the true joint beyond q_max
    log["q_cmd_rad"][7, 1] = -2.0 - 1e-6  # a command beyond q_min (also a step too fast)
    log["qd_rad_s"][20, 1] = -1.01  # the true joint faster than qd_max
    report = _check(log)
    assert report.position_limit == 2
    # step 7 (from 6 to 7) and step 8 (back) are faster than qd_max * Ta; plus sample 20
    assert report.velocity_limit == 3
    assert report.first_violation_t_s == log["t_s"][5]
    # a command step exactly at the speed limit is allowed, just above it is not
    log = _clean()
    log["q_cmd_rad"][:, 0] = TA * 1.0 * np.arange(N)
    assert _check(log).velocity_limit == 0
    log["q_cmd_rad"][30:, 0] += 1e-6
    assert _check(log).velocity_limit == 1


def test_a_collision_is_counted_touching_included() -> None:
    log = _clean()
    distance = np.full(N, 0.05)
    distance[30:33] = [0.0, -0.01, np.nan]  # touching, penetrating, unknown
    report = _check(log, obstacle_distance_m=distance)
    assert report.collisions == 3 and report.total == 3
    assert report.first_violation_t_s == log["t_s"][30]


def test_lost_samples_gaps_and_a_short_log_are_counted() -> None:
    log = _clean()
    keep = np.ones(N, dtype=bool)
    keep[[12, 13, 40]] = False  # three periods without a sample
    gappy = {k: v[keep] for k, v in log.items()}
    assert _check(gappy).lost_samples == 3
    assert _check(gappy, expected_samples=N).lost_samples == 3  # gaps inside: not counted twice
    short = {k: v[:-4] for k, v in log.items()}
    assert _check(short, expected_samples=N).lost_samples == 4
    repeated = _clean()
    repeated["t_s"][25] = repeated["t_s"][24]  # a duplicated stamp is a lost sample too
    assert _check(repeated).lost_samples >= 1
