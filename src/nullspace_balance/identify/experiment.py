"""The circular-path identification of paper sec. 2.3 on the robot (eq. 5-7, fig. 3).

From the robot's current pose (rod locked upright) horizontal circles of radius A at frequency f
are commanded through the normal redundant IK (the base subtask stack) and the robot's joint
interface, exactly as the balance controller commands its x_d: the sample sent at control instant
t_k is the target due at t_k + Ta.  Everything goes through `RobotInterface` (read, write,
wait_for_next_cycle): no reset, each circle ramps in from and back out to the same centre.  The
actual position is *measured* (encoders + forward kinematics, what a real robot knows); a simulator
may pass its truth as an optional cross-check.

Each axis is least-squares fitted with ``a cos(wt) + b sin(wt) + c`` over whole cycles after the
settling cycles (the amplitude is ramped in smoothly during settling, so no velocity jump excites a
transient).  Commanded ``x = A cos(wt)``, ``y = A sin(wt)`` are 90 deg apart; the ratio of the
measured to the commanded phasor of each axis gives one complex ``H(j 2 pi f)``, and the mean of
the two axes is the frequency response fitted with eq. 5 (:func:`fit_second_order_squared`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError

from nullspace_balance.config import Config
from nullspace_balance.controller.loop import NullspaceBalanceController
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.errors import DesignError, IdentificationError
from nullspace_balance.identify.fit import (
    IdentifiedDynamics,
    fit_second_order_squared,
    second_order_squared_response,
)
from nullspace_balance.pendulum.compensation import CompensatorSettings
from nullspace_balance.robot import JointCommand, RobotInterface

__all__ = [
    "REPORT_FREQUENCIES_HZ",
    "AmplitudeFit",
    "CartesianIdentification",
    "CircleResponse",
    "compensation_table",
    "compensator_settings",
    "config_with",
    "identification_metrics",
    "identify_cartesian",
    "measure_circles",
    "phase_lag_metrics",
]

REPORT_FREQUENCIES_HZ = (1.0, 2.0)
"""Frequencies at which the residual phase lag with/without compensation is reported."""

MIN_SETTLE_S = 1.0
"""Settling before the measured cycles: at least one cycle and at least this long (also the
ramp out after them)."""

HOLD_AFTER_CIRCLE_S = 0.3
"""Still at the centre after each circle, before the next one starts."""

MAX_RMS_RESIDUAL = 0.15
"""Above this relative RMS misfit on the verdict band eq. 5 does not describe the robot."""

MAX_AMPLITUDE_SPREAD = 0.10
"""omega_r must agree across amplitudes within this fraction (linear behaviour)."""

FlangeTruth = Callable[[], np.ndarray]
"""Optional simulator cross-check: the true horizontal flange position (world x, y) [m]."""


@dataclass(frozen=True)
class CircleResponse:
    """One circle: measured/commanded phasor ratios (x, y and their mean), optionally the truth's.

    ``phase_*_rad`` < 0 is a lag; ``compensated`` says whether eq. 7 filtered the command.
    """

    frequency_hz: float
    amplitude_m: float
    compensated: bool
    h_x: complex
    h_y: complex
    h_truth: complex | None = None

    @property
    def h(self) -> complex:
        """Mean of the two axes (the frequency response used for the fit)."""
        return 0.5 * (self.h_x + self.h_y)

    @property
    def gain_ratio(self) -> float:
        """|actual / commanded|."""
        return abs(self.h)

    @property
    def phase_rad(self) -> float:
        """Phase of actual relative to commanded (wrapped to (-pi, pi])."""
        return float(np.angle(self.h))

    @property
    def phase_lag_deg(self) -> float:
        """Lag (positive when the robot lags) [deg]."""
        return -math.degrees(self.phase_rad)


@dataclass(frozen=True)
class AmplitudeFit:
    """Eq. 5 fitted to the circles of one amplitude."""

    amplitude_m: float
    dynamics: IdentifiedDynamics


@dataclass(frozen=True)
class CartesianIdentification:
    """Everything the circles measured and fitted (eq. 5), and the compensated check (eq. 7)."""

    responses: tuple[CircleResponse, ...]  # uncompensated, all amplitudes
    per_amplitude: tuple[AmplitudeFit, ...]
    pooled: IdentifiedDynamics  # fit of the amplitude-averaged response
    compensated: tuple[CircleResponse, ...]  # same circles with eq. 7 on (empty if not acceptable)
    omega_ratio: float
    sample_time_s: float
    joint_bandwidth_hz: float
    velocity_feedforward: bool
    acceptable: bool
    verdict: str  # why the fit is (not) usable for the compensator
    band_hz: tuple[float, float] = (1.0, 4.0)  # the verdict's band
    band_phase_lag_deg: float = math.nan  # mean measured lag over the band's frequencies
    band_rms_residual: float = math.nan  # eq. 5 misfit on the band

    @property
    def omega_spread_fraction(self) -> float:
        """(max - min) / pooled omega_r over the amplitudes."""
        w = [a.dynamics.omega_r_rad_s for a in self.per_amplitude]
        return (max(w) - min(w)) / self.pooled.omega_r_rad_s

    @property
    def frequencies_hz(self) -> np.ndarray:
        """The distinct circle frequencies, ascending."""
        return np.unique([r.frequency_hz for r in self.responses])

    def phase_lag_deg(self, frequency_hz: float, compensated: bool) -> float:
        """Measured lag at `frequency_hz` (mean over amplitudes measured), NaN if not measured."""
        rows = self.compensated if compensated else self.responses
        lags = [r.phase_lag_deg for r in rows if math.isclose(r.frequency_hz, frequency_hz)]
        return float(np.mean(lags)) if lags else math.nan


def phase_lag_metrics(result: CartesianIdentification) -> dict[str, float]:
    """Measured phase lag at each report frequency without / with eq. 7, and the reduction."""
    metrics: dict[str, float] = {}
    for f in REPORT_FREQUENCIES_HZ:
        tag = f"{f:g}hz"
        without = result.phase_lag_deg(f, compensated=False)
        with_ = result.phase_lag_deg(f, compensated=True)
        metrics[f"phase_lag_deg_{tag}_without"] = without
        metrics[f"phase_lag_deg_{tag}_with"] = with_
        metrics[f"phase_lag_reduction_fraction_{tag}"] = 1.0 - abs(with_) / without
    return metrics


def config_with(config: Config, **sections: dict[str, Any]) -> Config:
    """A validated copy of `config` with some keys of some sections replaced."""
    data = config.to_dict()
    for section, values in sections.items():
        data[section] = {**data[section], **values}
    return Config.model_validate(data)


def compensator_settings(
    dynamics: IdentifiedDynamics, sample_time_s: float, omega_ratio: float
) -> CompensatorSettings:
    """Eq. 7 settings from identified eq. 5 parameters (omega_e = omega_ratio omega_r, xi_e = xi_r)."""
    return CompensatorSettings(
        omega_r_rad_s=dynamics.omega_r_rad_s,
        xi_r=dynamics.xi_r,
        sample_time_s=sample_time_s,
        omega_ratio=omega_ratio,
    )


def _smoothstep(s: float) -> float:
    """h = 3 s^2 - 2 s^3 on [0, 1], constant outside."""
    if s <= 0.0:
        return 0.0
    if s >= 1.0:
        return 1.0
    return s * s * (3.0 - 2.0 * s)


def _phasors(t_s: np.ndarray, xy_m: np.ndarray, omega_rad_s: float) -> np.ndarray:
    """Least-squares phasors X (x = Re(X e^{jwt}) + c) of both columns of `xy_m`."""
    basis = np.column_stack(
        [np.cos(omega_rad_s * t_s), np.sin(omega_rad_s * t_s), np.ones_like(t_s)]
    )
    coef, *_ = np.linalg.lstsq(basis, xy_m, rcond=None)
    return np.asarray(coef[0] - 1j * coef[1])


class _CircleRig:
    """Circles on a robot, one after the other around the first circle's centre (rod locked)."""

    def __init__(
        self, robot: RobotInterface, config: Config, truth: FlangeTruth | None = None
    ) -> None:
        if not config.pendulum.locked:
            raise IdentificationError(
                "pendulum.locked: identification needs the rod locked (true), got false"
            )
        self.config = config
        self.robot = robot
        self.truth = truth
        self._center_xy_m: np.ndarray | None = None

    def run(
        self, frequency_hz: float, amplitude_m: float, cycles: int, comp: CompensatorSettings | None
    ) -> CircleResponse:
        """Command one circle and measure its phasors (see module docstring)."""
        robot, T = self.robot, self.config.control.sample_time_s
        compensation: dict[str, Any] = {"enabled": comp is not None}
        if comp is not None:
            compensation.update(
                omega_r_rad_s=comp.omega_r_rad_s, xi_r=comp.xi_r, omega_ratio=comp.omega_ratio
            )
        controller = NullspaceBalanceController(
            config_with(self.config, compensation=compensation), robot.description
        )
        ik = controller.ik
        frame = robot.read()
        controller.reset(frame)
        controller.install(StackRequest())  # the base stack every scenario starts from
        if self._center_xy_m is None:
            self._center_xy_m = ik.flange_position(ik.q_cmd_rad)[:2].copy()
        p0 = self._center_xy_m
        w = 2.0 * math.pi * frequency_hz
        settle_cycles = max(1, math.ceil(MIN_SETTLE_S * frequency_hz))
        t_settle = settle_cycles / frequency_hz
        t_end = (settle_cycles + cycles) / frequency_hz
        n_steps = math.ceil((t_end + t_settle + HOLD_AFTER_CIRCLE_S) / T) + 1
        t0 = frame.t_s
        t_log, meas, true = [], [], []
        for _ in range(n_steps):
            frame = robot.read()
            t_now = frame.t_s - t0
            if t_settle - 1e-9 <= t_now <= t_end + 1e-9:
                t_log.append(t_now)
                meas.append(ik.flange_position(frame.q_rad)[:2] - p0)
                if self.truth is not None:
                    true.append(self.truth() - p0)
            t = t_now + T  # the target is due at the end of this period (as x_d of eq. 4)
            h = _smoothstep(t / t_settle) * (1.0 - _smoothstep((t - t_end) / t_settle))
            c, s = math.cos(w * t), math.sin(w * t)
            x_target = p0 + amplitude_m * h * np.array([c, s])
            step, _ = controller.follow(frame, x_target)
            ik.q_cmd_rad = ik.q_cmd_rad + step.dq_rad
            robot.write(JointCommand(ik.q_cmd_rad.copy()))
            robot.wait_for_next_cycle()
        t_arr = np.asarray(t_log)
        ph = _phasors(t_arr, np.asarray(meas), w)
        commanded = np.array([amplitude_m, -1j * amplitude_m])  # x = A cos, y = A sin
        h_true = None
        if true:
            h_true = complex(0.5 * np.sum(_phasors(t_arr, np.asarray(true), w) / commanded))
        return CircleResponse(
            frequency_hz=float(frequency_hz),
            amplitude_m=float(amplitude_m),
            compensated=comp is not None,
            h_x=complex(ph[0] / commanded[0]),
            h_y=complex(ph[1] / commanded[1]),
            h_truth=h_true,
        )


def measure_circles(
    robot: RobotInterface,
    config: Config,
    frequencies_hz: Sequence[float],
    amplitudes_m: Sequence[float],
    *,
    cycles: int,
    compensation: CompensatorSettings | None = None,
    truth: FlangeTruth | None = None,
) -> tuple[CircleResponse, ...]:
    """Frequency response of the robot (optionally with eq. 7 on the command), rod locked."""
    rig = _CircleRig(robot, config, truth)
    return tuple(
        rig.run(f, a, cycles, compensation) for a in amplitudes_m for f in sorted(frequencies_hz)
    )


def _pooled(responses: Sequence[CircleResponse]) -> tuple[np.ndarray, np.ndarray]:
    freqs = np.unique([r.frequency_hz for r in responses])
    h = np.array([np.mean([r.h for r in responses if r.frequency_hz == f]) for f in freqs])
    return freqs, h


def _fit(responses: Sequence[CircleResponse]) -> IdentifiedDynamics:
    freqs, h = _pooled(responses)
    return fit_second_order_squared(freqs, np.abs(h), np.unwrap(np.angle(h)))


@dataclass(frozen=True)
class _Band:
    lag_deg: float
    rms_residual: float


def _band_figures(
    pooled: IdentifiedDynamics, responses: Sequence[CircleResponse], band_hz: tuple[float, float]
) -> _Band | None:
    """Mean measured lag and eq. 5's relative misfit over the circle frequencies in the band."""
    freqs, h = _pooled(responses)
    inside = (freqs >= band_hz[0] - 1e-9) & (freqs <= band_hz[1] + 1e-9)
    if not np.any(inside):
        return None
    phase = np.unwrap(np.angle(h))
    phase = phase - 2.0 * np.pi * np.round(phase[0] / (2.0 * np.pi))
    model = second_order_squared_response(freqs[inside], pooled.omega_r_rad_s, pooled.xi_r)
    misfit = np.abs(model / h[inside] - 1.0)
    return _Band(
        lag_deg=float(-np.degrees(np.mean(phase[inside]))),
        rms_residual=float(np.sqrt(np.mean(misfit**2))),
    )


def _verdict(
    pooled: IdentifiedDynamics,
    spread: float,
    sample_time_s: float,
    band: _Band | None,
    band_hz: tuple[float, float],
) -> tuple[bool, str]:
    """Eq. 5 judged where balancing needs it (identify.verdict_band_hz, default 1-4 Hz): a lead
    at 0.25 Hz, e.g. a 0.08 deg one, does not veto compensating a several-degree lag at 1-4 Hz."""
    name = f"{band_hz[0]:g}-{band_hz[1]:g} Hz"
    if band is None:
        return False, f"no circle frequency in the verdict band {name} (identify.frequencies_hz)"
    if band.lag_deg <= 0.0:
        return False, (
            f"no lag: the robot leads by {-band.lag_deg:.2f} deg on average over {name} "
            "(eq. 5 has none to compensate)"
        )
    if band.rms_residual > MAX_RMS_RESIDUAL:
        return False, (
            f"eq. 5 does not fit on {name} (relative rms residual {band.rms_residual:.3f} > "
            f"{MAX_RMS_RESIDUAL}); no lag of the assumed form to compensate"
        )
    if spread > MAX_AMPLITUDE_SPREAD:
        return False, f"omega_r differs by {100 * spread:.1f} % across amplitudes: not linear"
    if not 0.05 <= pooled.xi_r <= 5.0:
        return False, f"xi_r = {pooled.xi_r:.3g} at the edge of the model (a degenerate fit)"
    if pooled.omega_r_rad_s * sample_time_s >= 0.5 * math.pi:
        return False, (
            f"omega_r = {pooled.omega_r_rad_s:.0f} rad/s is too fast for Ta = {sample_time_s} s: "
            "the robot is effectively lag-free at the control rate"
        )
    return True, f"eq. 5 fits on {name} (lag {band.lag_deg:.1f} deg); compensator enabled"


def identify_cartesian(
    robot: RobotInterface,
    config: Config,
    *,
    frequencies_hz: Sequence[float] | None = None,
    amplitudes_m: Sequence[float] | None = None,
    cycles: int | None = None,
    check_compensation: bool = True,
    check_frequencies_hz: Sequence[float] | None = None,
    check_even_if_unacceptable: bool = False,
    truth: FlangeTruth | None = None,
) -> CartesianIdentification:
    """Sec. 2.3 on `robot` (rod locked): circles over frequencies and amplitudes (defaults:
    `config.identify`), eq. 5 fit per amplitude and pooled, the verdict on the band
    `identify.verdict_band_hz`; if the fit is usable (or `check_even_if_unacceptable` and eq. 7 can
    be built from it), the same circles (first amplitude, at `check_frequencies_hz`, default all
    plus 1 and 2 Hz) are run again with eq. 7 on the command."""
    ident = config.identify
    freqs = sorted(frequencies_hz if frequencies_hz is not None else ident.frequencies_hz)
    amps = list(amplitudes_m if amplitudes_m is not None else ident.amplitudes_m)
    n_cycles = cycles if cycles is not None else ident.cycles
    rig = _CircleRig(robot, config, truth)
    responses = tuple(rig.run(f, a, n_cycles, None) for a in amps for f in freqs)
    fits = tuple(AmplitudeFit(a, _fit([r for r in responses if r.amplitude_m == a])) for a in amps)
    pooled = _fit(responses)
    T = config.control.sample_time_s
    w = [a.dynamics.omega_r_rad_s for a in fits]
    spread = (max(w) - min(w)) / pooled.omega_r_rad_s
    band_hz = (float(ident.verdict_band_hz[0]), float(ident.verdict_band_hz[1]))
    band = _band_figures(pooled, responses, band_hz)
    ok, why = _verdict(pooled, spread, T, band, band_hz)
    compensated: tuple[CircleResponse, ...] = ()
    settings: CompensatorSettings | None = None
    if check_compensation and (ok or check_even_if_unacceptable):
        try:
            settings = compensator_settings(pooled, T, config.compensation.omega_ratio)
            # a degenerate fit (xi_r -> 10 on a very slow joint loop) is outside the
            # [compensation] keys' ranges: no eq. 7 to check then
            config_with(
                config, compensation={"omega_r_rad_s": pooled.omega_r_rad_s, "xi_r": pooled.xi_r}
            )
        except (DesignError, ValidationError):
            settings = None
    if settings is not None:
        checks = (
            sorted(set(freqs) | set(REPORT_FREQUENCIES_HZ))
            if check_frequencies_hz is None
            else sorted(check_frequencies_hz)
        )
        compensated = tuple(rig.run(f, amps[0], n_cycles, settings) for f in checks)
    return CartesianIdentification(
        responses=responses,
        per_amplitude=fits,
        pooled=pooled,
        compensated=compensated,
        omega_ratio=config.compensation.omega_ratio,
        sample_time_s=T,
        joint_bandwidth_hz=config.joint_control.bandwidth_hz,
        velocity_feedforward=config.joint_control.velocity_feedforward,
        acceptable=ok,
        verdict=why,
        band_hz=band_hz,
        band_phase_lag_deg=math.nan if band is None else band.lag_deg,
        band_rms_residual=math.nan if band is None else band.rms_residual,
    )


def identification_metrics(result: CartesianIdentification) -> dict[str, Any]:
    """The circles' metrics: omega_r per amplitude and pooled, xi_r, residuals, phase table."""
    p = result.pooled
    b1 = 4.0 * p.xi_r / p.omega_r_rad_s
    b2 = (4.0 * p.xi_r**2 + 2.0) / p.omega_r_rad_s**2
    metrics: dict[str, Any] = {
        "omega_r_rad_s": p.omega_r_rad_s,
        "omega_r_hz": p.frequency_r_hz,
        "xi_r": p.xi_r,
        "rms_residual": p.rms_residual,
        "verdict_band_hz": list(result.band_hz),
        "band_phase_lag_deg": result.band_phase_lag_deg,
        "band_rms_residual": result.band_rms_residual,
        "omega_e_rad_s": result.omega_ratio * p.omega_r_rad_s,
        "omega_ratio": result.omega_ratio,
        "eq6_b1_s": b1,
        "eq6_b2_s2": b2,
        "omega_r_spread_across_amplitudes_fraction": result.omega_spread_fraction,
        "compensator_enabled": result.acceptable,
        "verdict": result.verdict,
        "joint_bandwidth_hz": result.joint_bandwidth_hz,
        "velocity_feedforward": result.velocity_feedforward,
        "omega_r_per_amplitude_rad_s": {
            f"a_{a.amplitude_m:g}_m": a.dynamics.omega_r_rad_s for a in result.per_amplitude
        },
        "xi_r_per_amplitude": {
            f"a_{a.amplitude_m:g}_m": a.dynamics.xi_r for a in result.per_amplitude
        },
    }
    metrics.update(phase_lag_metrics(result))
    table: dict[str, dict[str, float | bool]] = {}
    for r in (*result.responses, *result.compensated):
        key = f"{'comp' if r.compensated else 'raw'}_f_{r.frequency_hz:g}_hz_a_{r.amplitude_m:g}_m"
        row: dict[str, float | bool] = {
            "frequency_hz": r.frequency_hz,
            "amplitude_m": r.amplitude_m,
            "compensated": r.compensated,
            "gain_ratio": r.gain_ratio,
            "phase_deg": math.degrees(r.phase_rad),
            "phase_x_deg": math.degrees(float(np.angle(r.h_x))),
            "phase_y_deg": math.degrees(float(np.angle(r.h_y))),
        }
        if r.h_truth is not None:
            row["gain_ratio_truth"] = abs(r.h_truth)
            row["phase_truth_deg"] = math.degrees(float(np.angle(r.h_truth)))
        table[key] = row
    metrics["phase_gain_table"] = table
    return metrics


def compensation_table(result: CartesianIdentification) -> dict[str, Any]:
    """The `[compensation]` keys of a `run --config` file from the fit (eq. 7); only
    `enabled = false` when the verdict refused it (a degenerate fit may lie outside the keys'
    accepted ranges)."""
    p = result.pooled
    if not result.acceptable:
        return {"enabled": False}
    return {
        "enabled": result.acceptable,
        "omega_r_rad_s": p.omega_r_rad_s,
        "xi_r": p.xi_r,
        "omega_ratio": result.omega_ratio,
    }
