"""Two-plane balance controller in closed loop with linear and nonlinear plane plants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from nullspace_balance.errors import DesignError
from nullspace_balance.pendulum.balance import BalanceController, BalanceSettings
from nullspace_balance.pendulum.lqr import zoh_discretize
from nullspace_balance.pendulum.model import RodParameters, alpha_plane, beta_plane
from nullspace_balance.pendulum.observer import NoiseParameters
from nullspace_balance.pendulum.tilt import tilt_in_world

T_S = 0.006
ROD = RodParameters(length_m=0.5, mass_kg=0.11)
ANGLE_STD = 2e-3
POS_STD = 2e-4


class LinearPlant:
    """Exact ZOH of the continuous planes (simulator sign convention): states per plane."""

    def __init__(self, tilt0_rad: tuple[float, float], ee0_xy_m: np.ndarray) -> None:
        self.Aa, self.Ba = zoh_discretize(alpha_plane(ROD).A, alpha_plane(ROD).B, T_S)
        self.Ab, self.Bb = zoh_discretize(beta_plane(ROD).A, beta_plane(ROD).B, T_S)
        # absolute positions in the state (r, not r - r0): the plant knows no r0
        self.xa = np.array([tilt0_rad[0], 0.0, ee0_xy_m[1], 0.0])
        self.xb = np.array([tilt0_rad[1], 0.0, ee0_xy_m[0], 0.0])

    def tilt(self) -> np.ndarray:
        return np.array([self.xa[0], self.xb[0]])

    def ee(self) -> np.ndarray:
        return np.array([self.xb[2], self.xa[2]])

    def apply(self, u_xy: np.ndarray) -> None:
        self.xa = self.Aa @ self.xa + self.Ba[:, 0] * u_xy[1]
        self.xb = self.Ab @ self.xb + self.Bb[:, 0] * u_xy[0]


class NonlinearPlant(LinearPlant):
    """Rigid rod per plane: J th'' = m g l sin th + s m l cos th u, r'' = u (sin/cos kept)."""

    def apply(self, u_xy: np.ndarray) -> None:
        m, l_m, g = ROD.mass_kg, ROD.com_distance_m, ROD.gravity_m_s2
        J = ROD.pivot_inertia_kg_m2

        def rhs(_t: float, z: np.ndarray) -> list[float]:
            a, ad, _ry, ryd, b, bd, _rx, rxd = z
            return [
                ad,
                (m * g * l_m * math.sin(a) + m * l_m * math.cos(a) * u_xy[1]) / J,
                ryd,
                u_xy[1],
                bd,
                (m * g * l_m * math.sin(b) - m * l_m * math.cos(b) * u_xy[0]) / J,
                rxd,
                u_xy[0],
            ]

        z = solve_ivp(rhs, (0.0, T_S), np.r_[self.xa, self.xb], rtol=1e-9, atol=1e-11).y[:, -1]
        self.xa, self.xb = z[:4], z[4:]


def _run(
    ctrl: BalanceController,
    plant: LinearPlant,
    duration_s: float,
    rng: np.random.Generator,
    r0_step: tuple[float, np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    log: dict[str, list[np.ndarray]] = {"t": [], "tilt": [], "ee": [], "x_d": [], "u": []}
    for i in range(round(duration_s / T_S)):
        t = i * T_S
        if r0_step is not None and abs(t - r0_step[0]) < 0.5 * T_S:
            ctrl.set_equilibrium(r0_step[1])
        tilt_meas = plant.tilt() + rng.normal(0.0, ANGLE_STD, 2)
        ee_meas = plant.ee() + rng.normal(0.0, POS_STD, 2)
        cmd = ctrl.step(tilt_meas, ee_meas)
        plant.apply(cmd.u_xy_m_s2)
        log["t"].append(np.array(t + T_S))
        log["tilt"].append(plant.tilt())
        log["ee"].append(plant.ee())
        log["x_d"].append(cmd.x_d_xy_m)
        log["u"].append(cmd.u_xy_m_s2)
    return {k: np.array(v) for k, v in log.items()}


def _settings(**kw: object) -> BalanceSettings:
    noise = NoiseParameters(angle_std_rad=ANGLE_STD, position_std_m=POS_STD)
    return BalanceSettings(rod=ROD, sample_time_s=T_S, noise=noise, **kw)  # type: ignore[arg-type]


R0 = np.array([0.55, -0.10])
TILT0 = (math.radians(5.0), math.radians(-3.0))


def test_linear_closed_loop_settles_from_5_deg() -> None:
    ctrl = BalanceController(_settings(r0_xy_m=R0))
    plant = LinearPlant(TILT0, R0)
    log = _run(ctrl, plant, 4.0, np.random.default_rng(0))
    after = log["t"] >= 2.5
    assert np.max(np.abs(np.degrees(log["tilt"][after]))) < 0.5
    assert np.max(np.abs(log["ee"][-1] - R0)) < 0.01  # back near r0
    assert np.max(np.abs(log["ee"] - R0)) < 0.15  # bounded TCP excursion
    # the desired trajectory is exactly what the (ideal, eq. 2) arm does
    # (x_d starts at the first, noisy, position measurement: a constant offset)
    offset = log["x_d"] - log["ee"]
    np.testing.assert_allclose(offset, np.broadcast_to(offset[0], offset.shape), atol=1e-9)
    assert np.max(np.abs(offset[0])) < 5 * POS_STD
    assert ctrl.non_finite_count == 0 and ctrl.clip_count == 0


def test_equilibrium_step_is_followed() -> None:
    ctrl = BalanceController(_settings(r0_xy_m=R0))
    plant = LinearPlant(TILT0, R0)
    target = R0 + np.array([0.1, -0.1])
    log = _run(ctrl, plant, 6.0, np.random.default_rng(1), r0_step=(2.5, target))
    np.testing.assert_allclose(ctrl.r0_xy_m, target)
    late = log["t"] >= 5.5
    assert np.max(np.abs(log["ee"][late] - target)) < 0.01
    assert np.max(np.abs(np.degrees(log["tilt"][late]))) < 0.5
    assert np.max(np.abs(np.degrees(log["tilt"]))) < 10.0


def test_nonlinear_rod_is_stabilised_from_5_deg() -> None:
    ctrl = BalanceController(_settings(r0_xy_m=R0))
    plant = NonlinearPlant(TILT0, R0)
    log = _run(ctrl, plant, 3.0, np.random.default_rng(2))
    after = log["t"] >= 2.5
    assert np.max(np.abs(np.degrees(log["tilt"][after]))) < 0.5
    assert np.max(np.abs(log["ee"][-1] - R0)) < 0.02


def test_paper_signs_in_simulator_plant_diverge() -> None:
    """The sign trap: eq. 1 taken literally with the simulator's hinges (DESIGN.md sec. 6)."""
    ctrl = BalanceController(_settings(r0_xy_m=R0, paper_signs=True))
    plant = LinearPlant(TILT0, R0)
    log = _run(ctrl, plant, 0.6, np.random.default_rng(3))
    fell = np.max(np.abs(np.degrees(log["tilt"])), axis=1) > 30.0
    assert np.any(fell)
    assert log["t"][np.argmax(fell)] < 0.6


def test_non_finite_measurements_never_leave_step() -> None:
    ctrl = BalanceController(_settings(r0_xy_m=R0))
    plant = LinearPlant(TILT0, R0)
    cmd = ctrl.step(np.array([math.nan, math.nan]), np.array([math.nan, 0.0]))  # before init
    assert cmd.waiting and not ctrl.initialized  # waits for a finite measurement, commands 0
    np.testing.assert_allclose(cmd.u_xy_m_s2, 0.0)
    np.testing.assert_allclose(cmd.x_d_xy_m, [R0[0], 0.0])
    ctrl.reset(R0, np.array([math.nan, 0.0]))  # a reset with NaN also waits (counted)
    assert not ctrl.initialized and ctrl.non_finite_count == 2
    with pytest.raises(DesignError, match="tilt_alpha_beta_rad"):
        ctrl.reset(R0, np.zeros(3))
    for i in range(420):
        tilt = plant.tilt()
        if i % 3 == 1:
            tilt = np.array([math.nan, tilt[1]])  # alpha sensor drops every third sample
        cmd = ctrl.step(tilt, plant.ee())
        for field in ("x_d_xy_m", "xd_dot_xy_m_s", "u_xy_m_s2", "state_alpha", "state_beta"):
            assert np.all(np.isfinite(getattr(cmd, field))), field
        if i % 3 == 1:
            assert not cmd.measurement_used[0] and cmd.measurement_used[1]
        assert ctrl.initialized and not cmd.waiting
        plant.apply(cmd.u_xy_m_s2)
    assert ctrl.non_finite_count == 142
    assert np.max(np.abs(np.degrees(plant.tilt()))) < 0.5  # balanced despite the dropouts


def test_acceleration_is_clipped_and_reported() -> None:
    ctrl = BalanceController(_settings(r0_xy_m=R0, max_accel_m_s2=2.0))
    ctrl.reset(R0, np.array(TILT0))
    cmd = ctrl.step(np.array(TILT0), R0)
    assert np.all(cmd.clipped_xy)
    np.testing.assert_allclose(np.abs(cmd.u_xy_m_s2), 2.0)
    assert np.all(np.abs(cmd.u_unclipped_xy_m_s2) > 2.0)
    assert ctrl.clip_count == 1
    # alpha > 0 is corrected by u_y < 0, beta < 0 by u_x < 0 (simulator signs)
    assert cmd.u_xy_m_s2[1] < 0.0 and cmd.u_xy_m_s2[0] < 0.0
    # desired trajectory integrates the applied acceleration from the measured start
    np.testing.assert_allclose(cmd.x_d_xy_m, R0 + 0.5 * cmd.u_xy_m_s2 * T_S**2)
    np.testing.assert_allclose(cmd.xd_dot_xy_m_s, cmd.u_xy_m_s2 * T_S)


def test_set_equilibrium_shifts_the_estimate() -> None:
    ctrl = BalanceController(_settings(r0_xy_m=R0))
    ctrl.reset(R0, np.zeros(2))
    ctrl.set_equilibrium(R0 + np.array([0.1, 0.0]))
    cmd = ctrl.step(np.zeros(2), R0)
    assert cmd.state_beta[2] == pytest.approx(-0.1, abs=1e-3)  # r - r0 along x
    assert cmd.state_alpha[2] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(DesignError, match="r0_xy_m"):
        ctrl.set_equilibrium(np.array([math.nan, 0.0]))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"q_u": 0.0}, "q_u"),
        ({"Q_x": np.eye(3)}, "Q_x"),
        ({"Q_x": np.diag([100.0, 1, 0, 0])}, "LQR of plane alpha"),
        ({"sample_time_s": 0.0}, "sample_time_s"),
        ({"max_accel_m_s2": -1.0}, "max_accel_m_s2"),
        ({"r0_xy_m": np.array([0.0, math.inf])}, "r0_xy_m"),
        (
            {"noise": NoiseParameters(input_accel_std_m_s2=0.0, angle_accel_std_rad_s2=1.0)},
            "Kalman of plane alpha",
        ),
    ],
)
def test_settings_refused(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(DesignError, match=match):
        BalanceController(BalanceSettings(**kwargs))  # type: ignore[arg-type]


def test_defaults_construct() -> None:
    ctrl = BalanceController()
    assert ctrl.settings.sample_time_s == 0.006
    np.testing.assert_allclose(ctrl.lqr_alpha.k[[0, 1]], -ctrl.lqr_beta.k[[0, 1]])
    np.testing.assert_allclose(ctrl.lqr_alpha.k[[2, 3]], ctrl.lqr_beta.k[[2, 3]])


def test_compiled_step_equals_the_numpy_step(kernels: str) -> None:
    """The balance step on the `kernels` path against the numpy one, fed the same inputs (noise,
    missing tilt samples, clipped inputs, an r0 change): every field of every command agrees to
    round-off and the counters are equal."""
    rng = np.random.default_rng(4)
    settings = _settings(r0_xy_m=R0, max_accel_m_s2=1.0)
    ref, ctrl = BalanceController(settings), BalanceController(settings, kernels=kernels)
    assert (ctrl._kernel is not None) == (kernels == "numba")  # the path asked for runs
    ee0 = R0 + np.array([0.01, -0.02])
    for c in (ref, ctrl):
        c.reset(ee0, np.array([0.02, -0.01]))
    clipped = 0
    for k in range(400):
        tilt = np.array([0.05 * math.sin(0.05 * k), 0.04 * math.cos(0.07 * k)])
        tilt += rng.normal(0.0, ANGLE_STD, 2)
        if k % 37 in (5, 6):
            tilt[k % 2] = math.nan  # a missing sample: that plane predicts only
        ee = ee0 + rng.normal(0.0, POS_STD, 2)
        if k == 200:
            for c in (ref, ctrl):
                c.set_equilibrium(R0 + np.array([0.003, 0.0]))
        a, b = ref.step(tilt, ee), ctrl.step(tilt, ee)
        clipped += int(np.any(a.clipped_xy))
        for name in ("x_d_xy_m", "xd_dot_xy_m_s", "u_xy_m_s2", "u_unclipped_xy_m_s2",
                     "state_alpha", "state_beta"):  # fmt: skip
            # u = k^T x sums terms of ~1e2 m/s^2 to a few: its round-off is ~1e-14 absolute
            np.testing.assert_allclose(
                getattr(b, name), getattr(a, name), rtol=1e-10, atol=1e-12, err_msg=name
            )
        for name in ("clipped_xy", "measurement_used"):
            np.testing.assert_array_equal(getattr(b, name), getattr(a, name))
        assert (b.step_index, b.waiting) == (a.step_index, a.waiting)
        b.x_d_xy_m[:] = 1e3  # a caller's change of the command never reaches the state
    assert clipped > 10  # the clip was exercised
    for name in ("clip_count", "non_finite_count", "consecutive_predict_only"):
        assert getattr(ctrl, name) == getattr(ref, name)


@pytest.mark.parametrize("kernels", ["python", "numba"])
def test_step_reading_equals_step_of_the_rotated_reading(kernels: str) -> None:
    """`step_reading` (one compiled call) against `step(tilt_in_world(reading))` of a twin
    controller: the same commands bit for bit for fresh readings; None (nothing changed, `last`
    kept) for a stale, repeated or non-finite reading, and always on the numpy path."""
    ref = BalanceController(kernels=kernels)
    fused = BalanceController(kernels=kernels)
    rng = np.random.default_rng(3)
    R = Rotation.from_euler("xyz", [0.02, -0.03, 1.1]).as_matrix()
    for c in (ref, fused):
        c.reset(np.array([0.5, 0.1]), np.zeros(2))
    last = np.array([0.0, 0.0])
    used = 0
    for k in range(400):
        reading = rng.normal(0.0, 0.01, 2)
        fresh = k % 37 != 5
        if k % 53 == 9:
            reading = last.copy()  # a hung sensor
        if k % 71 == 20:
            reading[1] = np.nan
        p = np.array([0.5, 0.1, 0.8]) + rng.normal(0.0, 1e-3, 3)
        before = last.copy()
        got = fused.step_reading(reading, fresh, last, R.reshape(9), p)
        usable = fresh and not np.array_equal(reading, before) and np.all(np.isfinite(reading))
        if kernels == "python" or not usable:
            assert got is None
            np.testing.assert_array_equal(last, before)
            tilt = tilt_in_world(reading if usable else np.full(2, np.nan), R)
            got = fused.step(tilt, p[:2])
            last[:] = reading
        else:
            used += 1
            np.testing.assert_array_equal(last, reading)
        want = ref.step(tilt_in_world(reading if usable else np.full(2, np.nan), R), p[:2])
        for field in ("x_d_xy_m", "xd_dot_xy_m_s", "u_xy_m_s2", "u_unclipped_xy_m_s2",
                      "clipped_xy", "state_alpha", "state_beta", "measurement_used"):  # fmt: skip
            np.testing.assert_array_equal(getattr(got, field), getattr(want, field), err_msg=field)
        assert got.step_index == want.step_index
    assert (used > 300) == (kernels == "numba")
