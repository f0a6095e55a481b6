"""Issue 5 on the plant: circle identification (eq. 5), the written compensator TOML, eq. 7's effect."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from nullspace_balance.cli import app
from nullspace_balance.config import EXACT_PLANT_OVERRIDES, Config, load_config
from nullspace_balance.controller.loop import compensator_settings_from_config
from nullspace_balance.identify.experiment import (
    CartesianIdentification,
    CircleResponse,
    _band_figures,
    _verdict,
    compensation_table,
    identification_metrics,
    identify_cartesian,
)
from nullspace_balance.identify.fit import IdentifiedDynamics, second_order_squared_response
from nullspace_balance.sim.plant import SimulatedRobot

pytestmark = pytest.mark.acceptance  # closed-loop runs in the simulator

# the position-tracking joint loop of the study (no velocity feed-forward), at 6 Hz
JOINT = [
    "joint_control.velocity_feedforward=false",
    "joint_control.damping_ratio=0.7",
    "joint_control.bandwidth_hz=6.0",
]
FREQS_HZ = (0.5, 1.0, 2.0, 3.0)
# a short dynamics excitation (one 2 s period) where only the circles are under test
SHORT_DYNAMICS = [
    "identify.dynamics_base_frequency_hz=0.5",
    "identify.dynamics_ramp_s=0.3",
    "identify.rest_s=0.2",
    "identify.dynamics_candidates=2",
]


@pytest.fixture(scope="module")
def config() -> Config:
    return load_config(overrides=[*EXACT_PLANT_OVERRIDES, "pendulum.locked=true", *JOINT])


def _identify(config: Config, seed: int, **kwargs: object) -> CartesianIdentification:
    """Circles on a simulated robot through its RobotInterface, with its truth as cross-check."""
    robot = SimulatedRobot(config, seed=seed)
    return identify_cartesian(
        robot,
        config,
        truth=lambda: robot.truth().p_world_flange_m[:2],
        **kwargs,  # type: ignore[arg-type]
    )


@pytest.fixture(scope="module")
def result(config: Config) -> CartesianIdentification:
    return _identify(
        config,
        4,
        frequencies_hz=FREQS_HZ,
        amplitudes_m=(0.01, 0.02),
        cycles=1,
        check_frequencies_hz=(1.0, 2.0),
    )


def test_omega_r_consistent_across_amplitudes(result: CartesianIdentification) -> None:
    assert result.acceptable, result.verdict
    w = [a.dynamics.omega_r_rad_s for a in result.per_amplitude]
    assert len(w) == 2
    assert (max(w) - min(w)) / result.pooled.omega_r_rad_s < 0.10
    assert result.pooled.rms_residual < 0.05


def test_omega_r_is_plausible_for_the_joint_loop(config: Config) -> None:
    """Low-frequency lag of eq. 5 (b1 = 4 xi_r / omega_r) = that of the joint PD loop, 2 zeta /
    omega_n (the IK interface adds neither lag nor lead); omega_r a few times omega_n."""
    res = _identify(
        config,
        1,
        frequencies_hz=FREQS_HZ,
        amplitudes_m=(0.01,),
        cycles=1,
        check_compensation=False,
    )
    jc = config.joint_control
    omega_n = 2.0 * math.pi * jc.bandwidth_hz
    b1_expected = 2.0 * jc.damping_ratio / omega_n
    p = res.pooled
    assert 4.0 * p.xi_r / p.omega_r_rad_s == pytest.approx(b1_expected, rel=0.15)
    assert 1.5 * omega_n < p.omega_r_rad_s < 3.0 * omega_n


def test_measurement_agrees_with_truth(result: CartesianIdentification) -> None:
    """Encoders + kinematics see the same phase as the simulator's truth (noise is small)."""
    for r in result.responses:
        assert r.h_truth is not None
        assert (
            abs(
                math.degrees(
                    math.remainder(
                        math.atan2(r.h.imag, r.h.real) - math.atan2(r.h_truth.imag, r.h_truth.real),
                        2 * math.pi,
                    )
                )
            )
            < 0.3
        )
        assert abs(abs(r.h) - abs(r.h_truth)) < 0.01


def test_compensation_halves_the_measured_phase_lag(result: CartesianIdentification) -> None:
    for f in (1.0, 2.0):
        without = result.phase_lag_deg(f, compensated=False)
        with_ = result.phase_lag_deg(f, compensated=True)
        assert without > 5.0  # there is a lag to compensate at this bandwidth
        assert abs(with_) <= 0.5 * without, (f, without, with_)
    m = identification_metrics(result)
    assert m["phase_lag_reduction_fraction_1hz"] >= 0.5
    assert m["phase_lag_reduction_fraction_2hz"] >= 0.5


def test_compensation_table_loads_and_enables_the_compensator(
    result: CartesianIdentification, tmp_path: Path
) -> None:
    import tomli_w

    path = tmp_path / "compensation.toml"
    path.write_text(tomli_w.dumps({"compensation": compensation_table(result)}))
    settings = compensator_settings_from_config(load_config(path))
    assert settings is not None
    assert settings.omega_r_rad_s == pytest.approx(result.pooled.omega_r_rad_s)
    assert settings.xi_r == pytest.approx(result.pooled.xi_r)
    assert settings.omega_e_rad_s == pytest.approx(1.23 * result.pooled.omega_r_rad_s)


def test_feedforward_robot_has_no_lag_and_gets_no_compensator() -> None:
    """With velocity feed-forward the interface has (almost) no lag: eq. 5 has nothing to
    compensate, and the file says only enabled = false."""
    cfg = load_config(overrides=[*EXACT_PLANT_OVERRIDES, "pendulum.locked=true"])
    assert cfg.joint_control.velocity_feedforward
    res = _identify(cfg, 0, frequencies_hz=(0.5, 1.0, 2.0), amplitudes_m=(0.01,), cycles=1)
    assert res.phase_lag_deg(1.0, compensated=False) < 1.0
    assert not res.acceptable
    assert res.compensated == ()
    assert compensation_table(res) == {"enabled": False}


def _synthetic(freqs_hz: tuple[float, ...], omega_r: float, xi_r: float) -> list[CircleResponse]:
    h = second_order_squared_response(np.array(freqs_hz), omega_r, xi_r)
    return [
        CircleResponse(f, 0.01, False, complex(v), complex(v))
        for f, v in zip(freqs_hz, h, strict=True)
    ]


def test_verdict_is_decided_on_the_balancing_band_not_at_the_lowest_frequency() -> None:
    """Eq. 5 with a several-degree lag at 1-4 Hz and a 0.08 deg *lead* at 0.25 Hz (what a real
    PD loop with a little feed-forward shows) is accepted; a robot that leads on the band is not."""
    freqs = (0.25, 0.5, 1.0, 2.0, 3.0, 4.0)
    omega_r, xi_r = 60.0, 0.9
    rows = _synthetic(freqs, omega_r, xi_r)
    lead = complex(np.exp(1j * math.radians(0.08)))
    rows[0] = CircleResponse(0.25, 0.01, False, lead, lead)
    pooled = IdentifiedDynamics(omega_r, xi_r, 0.01)
    band = _band_figures(pooled, rows, (1.0, 4.0))
    assert band is not None
    assert band.lag_deg > 5.0  # the lag balancing suffers
    assert band.rms_residual < 1e-9  # eq. 5 is exact on the band
    ok, why = _verdict(pooled, 0.0, 0.006, band, (1.0, 4.0))
    assert ok, why
    leading = [
        CircleResponse(r.frequency_hz, 0.01, False, r.h.conjugate(), r.h.conjugate()) for r in rows
    ]
    band_lead = _band_figures(pooled, leading, (1.0, 4.0))
    ok, why = _verdict(pooled, 0.0, 0.006, band_lead, (1.0, 4.0))
    assert not ok and "leads" in why


def test_cli_identify_writes_a_config_that_run_accepts(tmp_path: Path) -> None:
    out = tmp_path / "id"
    args = [
        "identify",
        "--out",
        str(out),
        "--seed",
        "2",
        "--set",
        "identify.frequencies_hz=[0.5, 1.0, 2.0]",
        "--set",
        "identify.cycles=1",
        "--set",
        "identify.amplitudes_m=[0.01]",
        *[x for s in JOINT for x in ("--set", s)],
        *("--set", "plant.profile=ideal"),
        *[x for s in SHORT_DYNAMICS for x in ("--set", s)],
    ]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["compensator_enabled"] is True
    assert metrics["phase_lag_reduction_fraction_1hz"] >= 0.5
    assert (out / "figures" / "fig3.png").stat().st_size > 10_000
    assert load_config(out / "identified.toml").compensation.enabled


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--set", "identify.cycles=0"], "identify.cycles"),
        (["--set", "identify.frequencies_hz=[1.0]"], "identify.frequencies_hz"),
        (["--set", "pendulum.locked=false"], "pendulum.locked"),
        (["--set", "identify.nosuch=1"], "unknown key"),
        (["--seed", "-1"], "--seed"),
    ],
)
def test_cli_identify_refuses_bad_input(tmp_path: Path, args: list[str], needle: str) -> None:
    out = tmp_path / "never"
    res = CliRunner().invoke(app, ["identify", "--out", str(out), *args])
    assert res.exit_code == 2
    assert needle in res.output
    assert not out.exists()
