"""Inertial parameters, joint friction and torque-sensor offsets from the joint torque sensors.

The base-parameter least-squares method (DESIGN.md section 13), over any `RobotInterface`:

1. rest: the arm holds its start pose for `identify.rest_s`;
2. excitation: a finite Fourier series per joint around the start pose (within the joint limits
   minus a margin and a fraction of the velocity limits; of `identify.dynamics_candidates` seeded
   designs the one with the best-conditioned base regressor is run), commanded every control period
   through ``write(JointCommand)``; q, qd, tau_sensed (and tau_commanded when the robot reports it)
   are read back;
3. offline: zero-phase low-pass (scipy.signal.filtfilt) of q, qd and the torques, accelerations by
   differentiating the filtered velocity, the regressor at the middle of each period (the torques
   are period means), least squares for the base parameters and one constant offset per joint;
4. the full per-link set by the weighted minimum-norm correction of the nominal parameters that
   reproduces the identified base parameters; physical consistency is checked and reported;
5. friction per joint from tau_commanded - tau_sensed = f_v qd + f_c tanh(qd / eps) + I_a qdd
   - offset (I_a: the motor's reflected inertia, also on the motor side of the sensor); its
   constant is the sensor offset, free of the gravity terms, and replaces the least squares'
   constant columns when the robot reports tau_commanded.

The rod must be locked: it is then a rigid payload of the nominal model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize
import scipy.signal

from nullspace_balance.config import Config, IdentifyConfig
from nullspace_balance.errors import IdentificationError
from nullspace_balance.identify.regressor import (
    LINK_PARAMETER_NAMES,
    ArmRegressor,
    BaseParameters,
    base_parameters,
    com_inertia_from_parameters,
    consistency_violations,
)
from nullspace_balance.robot import JointCommand, RobotDescription, RobotInterface

__all__ = [
    "DynamicsIdentification",
    "ExcitationTrajectory",
    "FrictionEstimate",
    "Recording",
    "design_excitation",
    "fit_dynamics",
    "identify_dynamics",
    "predict_sensed_torque",
    "record_trajectory",
]

_STRUCTURAL_SAMPLES = 60
"""Random states used to find the structural base parameters (rank is exact on these)."""

_EDGE_S = 0.2
"""Dropped at both ends of a recording: the filter's edge handling and the first frame's torque."""

_DESIGN_SAMPLES = 120
"""Trajectory samples on which a candidate excitation's condition number is evaluated."""


def _window(t_s: np.ndarray, ramp_s: float, duration_s: float) -> np.ndarray:
    """Quintic smoothstep in over [0, ramp], 1, out over [duration - ramp, duration] (C2)."""
    s_in = np.clip(t_s / ramp_s, 0.0, 1.0)
    s_out = np.clip((duration_s - t_s) / ramp_s, 0.0, 1.0)

    def h(s: np.ndarray) -> np.ndarray:
        return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)

    return h(s_in) * h(s_out)


@dataclass(frozen=True, eq=False)
class ExcitationTrajectory:
    """q(t) = q0 + w(t) sum_l (a_l sin(l w0 t) + b_l cos(l w0 t) - b_l) per joint, w the ramp window."""

    q0_rad: np.ndarray  # (n,)
    base_frequency_hz: float
    a_rad: np.ndarray  # (n, L)
    b_rad: np.ndarray  # (n, L)
    ramp_s: float
    duration_s: float

    def position(self, t_s: np.ndarray | float) -> np.ndarray:
        """(N, n) joint positions at times `t_s` (held at q0 outside [0, duration])."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        tc = np.clip(t, 0.0, self.duration_s)
        L = self.a_rad.shape[1]
        phase = 2.0 * math.pi * self.base_frequency_hz * np.outer(tc, np.arange(1, L + 1))
        dev = np.sin(phase) @ self.a_rad.T + (np.cos(phase) - 1.0) @ self.b_rad.T
        return self.q0_rad + _window(tc, self.ramp_s, self.duration_s)[:, None] * dev

    def derivatives(self, t_s: np.ndarray, dt_s: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
        """(qd, qdd) by central differences (design and limit checks only)."""
        qp, q0, qm = self.position(t_s + dt_s), self.position(t_s), self.position(t_s - dt_s)
        return (qp - qm) / (2 * dt_s), (qp - 2 * q0 + qm) / dt_s**2


def _excursion_bounds(
    q0_rad: np.ndarray, description: RobotDescription, settings: IdentifyConfig
) -> np.ndarray:
    """Per joint, the largest excursion from q0 allowed by the amplitude and the limits - margin."""
    room = np.minimum(q0_rad - description.q_min_rad, description.q_max_rad - q0_rad)
    bound = np.minimum(settings.dynamics_amplitude_rad, room - settings.dynamics_limit_margin_rad)
    if np.any(bound <= 0.01):
        bad = [description.joint_names[i] for i in np.nonzero(bound <= 0.01)[0]]
        raise IdentificationError(
            f"start pose too close to the joint limits of {', '.join(bad)} for the excitation "
            f"(identify.dynamics_limit_margin_rad = {settings.dynamics_limit_margin_rad}); move "
            "the arm inward"
        )
    return bound


def _candidate(
    rng: np.random.Generator,
    q0_rad: np.ndarray,
    description: RobotDescription,
    settings: IdentifyConfig,
) -> ExcitationTrajectory:
    """One random Fourier design scaled into the position and velocity bounds."""
    n, L = q0_rad.size, settings.dynamics_harmonics
    f0 = settings.dynamics_base_frequency_hz
    duration = settings.dynamics_periods / f0 + 2.0 * settings.dynamics_ramp_s
    harmonic = np.arange(1, L + 1)
    a = rng.normal(size=(n, L)) / harmonic
    b = rng.normal(size=(n, L)) / harmonic
    traj = ExcitationTrajectory(q0_rad, f0, a, b, settings.dynamics_ramp_s, duration)
    t = np.linspace(0.0, duration, 800)
    dev = np.abs(traj.position(t) - q0_rad).max(axis=0)
    qd, _ = traj.derivatives(t)
    vel = np.abs(qd).max(axis=0)
    pos_bound = _excursion_bounds(q0_rad, description, settings)
    vel_bound = settings.dynamics_velocity_fraction * description.qd_max_rad_s
    scale = np.minimum(pos_bound / dev, vel_bound / vel)
    return ExcitationTrajectory(
        q0_rad, f0, a * scale[:, None], b * scale[:, None], settings.dynamics_ramp_s, duration
    )


def design_excitation(
    regressor: ArmRegressor,
    base: BaseParameters,
    q0_rad: np.ndarray,
    description: RobotDescription,
    settings: IdentifyConfig,
    seed: int,
) -> tuple[ExcitationTrajectory, float]:
    """The best-conditioned of `settings.dynamics_candidates` seeded designs and its cond(Y_b)."""
    rng = np.random.default_rng(seed)
    best: tuple[float, ExcitationTrajectory] | None = None
    for _ in range(settings.dynamics_candidates):
        traj = _candidate(rng, q0_rad, description, settings)
        t = np.linspace(0.0, traj.duration_s, _DESIGN_SAMPLES)
        qd, qdd = traj.derivatives(t)
        Y, _ = regressor.regressor(traj.position(t), qd, qdd)
        c = float(np.linalg.cond(base.reduce(Y).reshape(-1, base.rank)))
        if best is None or c < best[0]:
            best = (c, traj)
    if best is None:
        raise IdentificationError("identify.dynamics_candidates must be at least 1")
    return best[1], best[0]


@dataclass(frozen=True, eq=False)
class Recording:
    """What the robot reported along one trajectory, one row per control period."""

    t_s: np.ndarray  # (N,)
    q_rad: np.ndarray  # (N, n)
    qd_rad_s: np.ndarray
    tau_sensed_nm: np.ndarray
    tau_commanded_nm: np.ndarray | None  # None: the robot does not report its motor torque
    n_rest: int  # the first n_rest rows: still at the start pose


def record_trajectory(
    robot: RobotInterface, trajectory: ExcitationTrajectory, rest_s: float
) -> Recording:
    """Hold the start pose for `rest_s`, then command `trajectory` (target due at the end of each
    period, as every command of the RobotInterface); read every period."""
    T = robot.description.sample_time_s
    n_rest = max(1, round(rest_s / T))
    n_move = math.ceil(trajectory.duration_s / T) + 1
    rows: list[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]] = []
    frame = robot.read()
    t_start = frame.t_s + n_rest * T
    for _ in range(n_rest + n_move):
        tau_c = getattr(frame, "tau_commanded_nm", None)
        rows.append(
            (
                frame.t_s,
                np.array(frame.q_rad, dtype=float),
                np.array(frame.qd_rad_s, dtype=float),
                np.array(frame.tau_sensed_nm, dtype=float),
                None if tau_c is None else np.array(tau_c, dtype=float),
            )
        )
        target = trajectory.position(frame.t_s + T - t_start)[0]
        robot.write(JointCommand(target))
        robot.wait_for_next_cycle()
        frame = robot.read()
    has_cmd = all(r[4] is not None for r in rows)
    return Recording(
        t_s=np.array([r[0] for r in rows]),
        q_rad=np.array([r[1] for r in rows]),
        qd_rad_s=np.array([r[2] for r in rows]),
        tau_sensed_nm=np.array([r[3] for r in rows]),
        tau_commanded_nm=np.array([r[4] for r in rows]) if has_cmd else None,
        n_rest=n_rest,
    )


@dataclass(frozen=True, eq=False)
class _Processed:
    """Filtered, differentiated, period-aligned samples of one recording."""

    q_rad: np.ndarray
    qd_rad_s: np.ndarray
    qdd_rad_s2: np.ndarray
    tau_sensed_nm: np.ndarray
    friction_columns: np.ndarray | None  # (N, n, 2): [qd, tanh(qd / eps)] filtered like tau
    tau_motor_minus_sensed_nm: np.ndarray | None


def _process(rec: Recording, settings: IdentifyConfig, sample_time_s: float) -> _Processed:
    fs = 1.0 / sample_time_s
    if not 0.0 < settings.dynamics_filter_hz < 0.5 * fs:
        raise IdentificationError(
            f"identify.dynamics_filter_hz = {settings.dynamics_filter_hz}: must be below the "
            f"Nyquist frequency {0.5 * fs:g} Hz of the control rate"
        )
    b, a = scipy.signal.butter(4, settings.dynamics_filter_hz / (0.5 * fs))

    def lp(x: np.ndarray) -> np.ndarray:
        return np.asarray(scipy.signal.filtfilt(b, a, x, axis=0))

    q, qd = lp(rec.q_rad), lp(rec.qd_rad_s)
    qdd = np.gradient(qd, sample_time_s, axis=0)
    tau = lp(rec.tau_sensed_nm)
    eps = settings.friction_velocity_eps_rad_s
    fr_cols = np.stack([rec.qd_rad_s, np.tanh(rec.qd_rad_s / eps)], axis=-1)
    fr_cols = lp(fr_cols)
    dtau = None if rec.tau_commanded_nm is None else lp(rec.tau_commanded_nm - rec.tau_sensed_nm)
    if settings.dynamics_torque_period_mean:
        # row k's torques are the mean over (t_{k-1}, t_k]: pair them with the state at mid-period
        def mid(x: np.ndarray) -> np.ndarray:
            return 0.5 * (x[1:] + x[:-1])

        q, qd, qdd, fr_cols = mid(q), mid(qd), mid(qdd), mid(fr_cols)
        tau = tau[1:]
        dtau = None if dtau is None else dtau[1:]
    edge = max(3, round(_EDGE_S / sample_time_s))
    cut = slice(edge, -edge)  # the ends of np.gradient and the filter's edge handling
    return _Processed(
        q[cut],
        qd[cut],
        qdd[cut],
        tau[cut],
        None if dtau is None else fr_cols[cut],
        None if dtau is None else dtau[cut],
    )


@dataclass(frozen=True)
class FrictionEstimate:
    """Per joint, what lies between the motor and the link-side sensor: tau_motor - tau_link =
    viscous qd + coulomb tanh(qd / eps) + armature qdd (the rotor's reflected inertia) + constant."""

    viscous_nm_s_rad: tuple[float, ...]
    coulomb_nm: tuple[float, ...]
    armature_kg_m2: tuple[float, ...]
    constant_nm: tuple[float, ...]  # = -(torque-sensor offset) when the motor side has none
    rms_residual_nm: tuple[float, ...]


@dataclass(frozen=True, eq=False)
class DynamicsIdentification:
    """Result of :func:`identify_dynamics` (all arrays per link or per joint, nominal joint order)."""

    joint_names: tuple[str, ...]
    link_names: tuple[str, ...]
    parameter_names: tuple[str, ...]
    pi_nominal: np.ndarray  # (10 n_links,)
    pi_identified: np.ndarray  # minimum-norm correction of pi_nominal reproducing beta
    base: BaseParameters
    beta_identified: np.ndarray
    torque_offset_nm: np.ndarray  # (n,) torque-sensor offsets (see offset_source)
    offset_source: str  # "motor side" (constant of tau_commanded - tau_sensed) or "least squares"
    rest_offset_nm: np.ndarray  # (n,) mean of tau_sensed - identified model at the rest pose
    friction: FrictionEstimate | None
    cond_base_regressor: float  # cond(Y_b) on the excitation data
    cond_design: float  # cond(Y_b) of the chosen design (noise-free samples)
    fit_rms_residual_nm: np.ndarray  # (n,) per joint on the excitation data
    fit_relative_residual: float  # ||tau - Y_b beta - o|| / ||tau||
    validation_rms_identified_nm: np.ndarray  # (n,) on the validation trajectory
    validation_rms_nominal_nm: np.ndarray
    consistency: tuple[str, ...]  # physical-consistency violations of pi_identified (empty: ok)
    unconstrained_violations: tuple[str, ...]  # of the linear estimate; non-empty: refit consistent
    excitation: ExcitationTrajectory
    validation: ExcitationTrajectory
    validation_sample_time_s: float  # spacing of the validation series below
    validation_q_rad: np.ndarray  # (N, n) filtered states the predictions were made at
    validation_qd_rad_s: np.ndarray
    validation_qdd_rad_s2: np.ndarray
    validation_tau_sensed_nm: np.ndarray  # (N, n) filtered sensed torques
    validation_tau_identified_nm: np.ndarray  # (N, n) predicted by the identified model
    validation_tau_nominal_nm: np.ndarray  # (N, n) predicted by the nominal model

    @property
    def validation_rms_ratio(self) -> float:
        """Overall RMS of the identified model's prediction error over the nominal model's."""
        ident = float(np.sqrt(np.mean(self.validation_rms_identified_nm**2)))
        nom = float(np.sqrt(np.mean(self.validation_rms_nominal_nm**2)))
        return ident / nom

    def link_mass_kg(self) -> list[float]:
        """Identified mass per link."""
        return [com_inertia_from_parameters(p)[0] for p in self._per_link()]

    def link_com_m(self) -> list[list[float]]:
        """Identified COM per link (link body frame)."""
        return [com_inertia_from_parameters(p)[1].tolist() for p in self._per_link()]

    def link_inertia_kg_m2(self) -> list[list[float]]:
        """Identified inertia about the COM per link: [Ixx, Iyy, Izz, Ixy, Ixz, Iyz]."""
        return [com_inertia_from_parameters(p)[2].tolist() for p in self._per_link()]

    def _per_link(self) -> np.ndarray:
        return self.pi_identified.reshape(len(self.link_names), len(LINK_PARAMETER_NAMES))


def _structural_base(regressor: ArmRegressor, description: RobotDescription) -> BaseParameters:
    """Base parameters from random states (the rank is structural, not the trajectory's)."""
    rng = np.random.default_rng(12345)
    n = regressor.n_joints
    q = rng.uniform(description.q_min_rad, description.q_max_rad, size=(_STRUCTURAL_SAMPLES, n))
    qd = rng.normal(size=(_STRUCTURAL_SAMPLES, n))
    qdd = rng.normal(size=(_STRUCTURAL_SAMPLES, n))
    Y, _ = regressor.regressor(q, qd, qdd)
    return base_parameters(Y, regressor.parameter_names)


_N_LINK = len(LINK_PARAMETER_NAMES)
_MAX_NFEV = (
    30  # evaluations of the consistent refit (it decreases the cost from its consistent start;
)
# an optimum on the consistency boundary is approached only slowly in the log-Cholesky factor)
_COM_FLOOR_M = 0.02
"""First moments are scaled by at least m_link * this (a COM shift of 2 cm)."""


def prior_scale(pi_nominal: np.ndarray, fraction: float) -> np.ndarray:
    """Prior standard deviation of each link parameter: `fraction` times its nominal magnitude,
    floored per link where the nominal value is (near) zero: mass m, first moments m * 2 cm,
    inertias the mean diagonal inertia of that link (about its origin)."""
    per_link = np.abs(pi_nominal.reshape(-1, _N_LINK))
    scale = per_link.copy()
    mass = per_link[:, 0:1]
    scale[:, 1:4] = np.maximum(per_link[:, 1:4], mass * _COM_FLOOR_M)
    inertia_floor = np.mean(per_link[:, 4:7], axis=1, keepdims=True)
    scale[:, 4:10] = np.maximum(per_link[:, 4:10], inertia_floor)
    scale[:, 0:1] = np.maximum(mass, 1e-3)
    return fraction * scale.reshape(-1)


def _minimum_norm_correction(
    pi_nominal: np.ndarray, base: BaseParameters, beta: np.ndarray, scale: np.ndarray
) -> np.ndarray:
    """pi = pi_nom + delta, min ||delta / scale||, s.t. B pi = beta (the prior's conditional mean)."""
    B = base.projection
    BW = B * scale**2
    delta = BW.T @ np.linalg.solve(BW @ B.T, beta - B @ pi_nominal)
    return pi_nominal + delta


def _offset_columns(n_samples: int, n: int) -> np.ndarray:
    return np.tile(np.eye(n), (n_samples, 1, 1))


@dataclass(frozen=True, eq=False)
class _Fit:
    beta: np.ndarray
    offset_nm: np.ndarray
    rms_nm: np.ndarray
    relative_residual: float
    cond_base_regressor: float
    data_information: np.ndarray  # A^T W A of theta = (beta, offsets if fitted), final weights
    data_gradient: np.ndarray  # A^T W y


def fit_dynamics(
    regressor: ArmRegressor,
    base: BaseParameters,
    data: _Processed,
    prior_std: np.ndarray,
    known_offset_nm: np.ndarray | None = None,
) -> _Fit:
    """Least squares tau = Y_b beta + payload + offset with a Gaussian prior beta ~ N(B pi_nom,
    B diag(prior_std^2) B^T), so that directions the trajectory hardly excites stay nominal.
    Rows are weighted by 1 / (per-joint residual RMS), iterated. `known_offset_nm` (from the motor
    side) replaces the constant columns, which otherwise share the gravity terms' near-constancy."""
    Y, payload = regressor.regressor(data.q_rad, data.qd_rad_s, data.qdd_rad_s2)
    Yb = base.reduce(Y)
    N, n = data.tau_sensed_nm.shape
    r = base.rank
    y = data.tau_sensed_nm - payload
    if known_offset_nm is None:
        A = np.concatenate([Yb, _offset_columns(N, n)], axis=2)  # (N, n, r + n)
    else:
        A = Yb
        y = y - known_offset_nm
    B = base.projection
    beta0 = B @ regressor.pi_nominal
    prior_info = np.linalg.inv((B * prior_std**2) @ B.T)
    P = np.zeros((A.shape[2], A.shape[2]))
    P[:r, :r] = prior_info
    theta0 = np.zeros(A.shape[2])
    theta0[:r] = beta0
    sigma = np.full(n, max(float(np.std(y)), 1e-6))
    for _ in range(3):
        w = 1.0 / sigma**2
        Aw = A * w[None, :, None]
        H_data = np.einsum("kjp,kjq->pq", Aw, A)
        g_data = np.einsum("kjp,kj->p", Aw, y)
        theta = np.linalg.solve(H_data + P, g_data + P @ theta0)
        resid = y - A @ theta
        sigma = np.maximum(np.sqrt(np.mean(resid**2, axis=0)), 1e-6)
    offset = theta[r:] if known_offset_nm is None else np.asarray(known_offset_nm, dtype=float)
    rel = float(np.linalg.norm(resid)) / max(float(np.linalg.norm(data.tau_sensed_nm)), 1e-12)
    cond = float(np.linalg.cond(Yb.reshape(N * n, r)))
    return _Fit(theta[:r], offset, sigma, rel, cond, H_data, g_data)


def _pseudo_inertia_factor(pi: np.ndarray) -> np.ndarray:
    """x (10,) of the upper-triangular U with J = U U^T (diagonal as logs), J the link's 4x4
    pseudo-inertia [[tr(I)/2 1 - I, m c], [m c^T, m]] (I about the origin); J > 0 is exactly
    physical consistency (Wensing et al. 2017)."""
    J = _pseudo_inertia(pi)
    w, V = np.linalg.eigh(J)
    J = (V * np.maximum(w, 1e-9 * max(float(w.max()), 1e-12))) @ V.T  # nearest PD if needed
    P = np.eye(4)[::-1]
    U = P @ np.linalg.cholesky(P @ J @ P) @ P
    iu = np.triu_indices(4)
    x = U[iu].copy()
    diag = iu[0] == iu[1]
    x[diag] = np.log(x[diag])
    return x


def _pseudo_inertia(pi: np.ndarray) -> np.ndarray:
    m, h = pi[0], pi[1:4]
    xx, yy, zz, xy, xz, yz = pi[4:10]
    inertia = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    J = np.zeros((4, 4))
    J[:3, :3] = 0.5 * np.trace(inertia) * np.eye(3) - inertia
    J[:3, 3] = J[3, :3] = h
    J[3, 3] = m
    return J


def _parameters_from_factor(x: np.ndarray) -> np.ndarray:
    iu = np.triu_indices(4)
    U = np.zeros((4, 4))
    vals = x.copy()
    diag = iu[0] == iu[1]
    vals[diag] = np.exp(np.clip(vals[diag], -30.0, 5.0))  # trial steps may be wild
    U[iu] = vals
    J = U @ U.T
    sigma = J[:3, :3]
    inertia = np.trace(sigma) * np.eye(3) - sigma
    return np.array(
        [
            J[3, 3],
            *J[:3, 3],
            inertia[0, 0],
            inertia[1, 1],
            inertia[2, 2],
            inertia[0, 1],
            inertia[0, 2],
            inertia[1, 2],
        ]
    )


def _consistent_fit(
    pi_start: np.ndarray,
    pi_nominal: np.ndarray,
    prior_std: np.ndarray,
    base: BaseParameters,
    fit: _Fit,
    n_links: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The same objective as the least squares with its prior, over physically consistent links
    only (pi = f(U), J = U U^T per link): (pi, offsets). Started from `pi_start` made consistent."""
    B = base.projection
    r = base.rank
    n_theta = fit.data_information.shape[0]
    n_off = n_theta - r
    H = fit.data_information + 1e-12 * np.trace(fit.data_information) / n_theta * np.eye(n_theta)
    R = np.linalg.cholesky(H).T  # H = R^T R
    z = np.linalg.solve(R.T, fit.data_gradient)
    per_link = pi_start.reshape(n_links, _N_LINK)
    x0 = np.concatenate(
        [np.concatenate([_pseudo_inertia_factor(p) for p in per_link]), fit.offset_nm[:n_off]]
    )

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pi = np.concatenate(
            [_parameters_from_factor(x[_N_LINK * j : _N_LINK * (j + 1)]) for j in range(n_links)]
        )
        return pi, x[_N_LINK * n_links :]

    def residual(x: np.ndarray) -> np.ndarray:
        pi, off = unpack(x)
        theta = np.concatenate([B @ pi, off])
        return np.concatenate([R @ theta - z, (pi - pi_nominal) / prior_std])

    RB = R[:, :r] @ B

    def jacobian(x: np.ndarray) -> np.ndarray:
        dpi = np.zeros((n_links * _N_LINK, n_links * _N_LINK))  # block diagonal d pi / d x
        for j in range(n_links):
            blk = slice(_N_LINK * j, _N_LINK * (j + 1))
            xj = x[blk]
            for k in range(_N_LINK):
                e = np.zeros(_N_LINK)
                e[k] = 1e-7
                dpi[blk, _N_LINK * j + k] = (
                    _parameters_from_factor(xj + e) - _parameters_from_factor(xj - e)
                ) / 2e-7
        top = np.concatenate([RB @ dpi, R[:, r:]], axis=1)
        bottom = np.concatenate([dpi / prior_std[:, None], np.zeros((dpi.shape[0], n_off))], 1)
        return np.concatenate([top, bottom], axis=0)

    sol = scipy.optimize.least_squares(
        residual,
        x0,
        jac=jacobian,
        method="trf",
        x_scale="jac",
        xtol=1e-8,
        ftol=1e-8,
        max_nfev=_MAX_NFEV,
    )
    pi, off = unpack(sol.x)
    offsets = off if n_off else fit.offset_nm
    return pi, offsets


def _fit_friction(data: _Processed) -> FrictionEstimate | None:
    if data.friction_columns is None or data.tau_motor_minus_sensed_nm is None:
        return None
    n = data.tau_motor_minus_sensed_nm.shape[1]
    fv, fc, ia, c0, rms = [], [], [], [], []
    for j in range(n):
        A = np.column_stack(
            [
                data.friction_columns[:, j, :],
                data.qdd_rad_s2[:, j],
                np.ones(len(data.friction_columns)),
            ]
        )
        y = data.tau_motor_minus_sensed_nm[:, j]
        theta, *_ = np.linalg.lstsq(A, y, rcond=None)
        fv.append(float(theta[0]))
        fc.append(float(theta[1]))
        ia.append(float(theta[2]))
        c0.append(float(theta[3]))
        rms.append(float(np.sqrt(np.mean((y - A @ theta) ** 2))))
    return FrictionEstimate(tuple(fv), tuple(fc), tuple(ia), tuple(c0), tuple(rms))


def predict_sensed_torque(
    regressor: ArmRegressor, pi: np.ndarray, offset_nm: np.ndarray, data: _Processed
) -> np.ndarray:
    """Y pi + payload + offset at the processed samples."""
    Y, payload = regressor.regressor(data.q_rad, data.qd_rad_s, data.qdd_rad_s2)
    return Y @ pi + payload + offset_nm


def identify_dynamics(
    robot: RobotInterface,
    config: Config,
    regressor: ArmRegressor,
    *,
    nominal_offset_nm: Sequence[float] | None = None,
) -> DynamicsIdentification:
    """Steps 1-5 of the module docstring on `robot` (rod locked), then a validation trajectory
    (design seed + 1): RMS of sensed minus predicted torque for the identified and the nominal
    model (`nominal_offset_nm`: the nominal model's sensor offsets, default zero)."""
    if not config.pendulum.locked:
        raise IdentificationError(
            "pendulum.locked: the dynamics identification needs the rod locked (true), got false"
        )
    settings = config.identify
    description = robot.description
    if tuple(description.joint_names) != regressor.joint_names:
        raise IdentificationError(
            f"robot joints {description.joint_names} differ from the model's "
            f"{regressor.joint_names}"
        )
    T = description.sample_time_s
    base = _structural_base(regressor, description)
    q0 = np.array(robot.read().q_rad, dtype=float)
    seed = settings.dynamics_seed
    excitation, cond_design = design_excitation(regressor, base, q0, description, settings, seed)
    validation, _ = design_excitation(regressor, base, q0, description, settings, seed + 1)
    rec = record_trajectory(robot, excitation, settings.rest_s)
    data = _process(rec, settings, T)
    friction = _fit_friction(data)
    motor_offset = None if friction is None else -np.asarray(friction.constant_nm)
    prior = prior_scale(regressor.pi_nominal, settings.dynamics_prior_fraction)
    fit = fit_dynamics(regressor, base, data, prior, motor_offset)
    pi_hat = _minimum_norm_correction(regressor.pi_nominal, base, fit.beta, prior)
    offset = fit.offset_nm
    n_links = len(regressor.link_names)
    unconstrained: list[str] = []
    for link, p in zip(regressor.link_names, pi_hat.reshape(n_links, _N_LINK), strict=True):
        unconstrained += consistency_violations(p, link)
    if unconstrained:  # the same objective over physically consistent links only
        pi_hat, offset = _consistent_fit(pi_hat, regressor.pi_nominal, prior, base, fit, n_links)
    consistency: list[str] = []
    per_link = pi_hat.reshape(len(regressor.link_names), len(LINK_PARAMETER_NAMES))
    for link, p in zip(regressor.link_names, per_link, strict=True):
        consistency += consistency_violations(p, link)
    # rest: the raw samples while still (velocities ~ 0) against the identified gravity torque
    still = slice(1, rec.n_rest)
    zeros = np.zeros_like(rec.q_rad[still])
    Y_rest, pay_rest = regressor.regressor(rec.q_rad[still], zeros, zeros)
    rest_offset = np.mean(rec.tau_sensed_nm[still] - (Y_rest @ pi_hat + pay_rest), axis=0)
    # validation on a second trajectory
    val = _process(record_trajectory(robot, validation, settings.rest_s), settings, T)
    nom_off = np.zeros(regressor.n_joints) if nominal_offset_nm is None else nominal_offset_nm
    pred_id = predict_sensed_torque(regressor, pi_hat, offset, val)
    pred_nom = predict_sensed_torque(
        regressor, regressor.pi_nominal, np.asarray(nom_off, dtype=float), val
    )
    err_id = val.tau_sensed_nm - pred_id
    err_nom = val.tau_sensed_nm - pred_nom
    return DynamicsIdentification(
        joint_names=regressor.joint_names,
        link_names=regressor.link_names,
        parameter_names=regressor.parameter_names,
        pi_nominal=regressor.pi_nominal.copy(),
        pi_identified=pi_hat,
        base=base,
        beta_identified=base.projection @ pi_hat,
        torque_offset_nm=offset,
        offset_source="motor side" if motor_offset is not None else "least squares",
        rest_offset_nm=rest_offset,
        friction=friction,
        cond_base_regressor=fit.cond_base_regressor,
        cond_design=cond_design,
        fit_rms_residual_nm=fit.rms_nm,
        fit_relative_residual=fit.relative_residual,
        validation_rms_identified_nm=np.sqrt(np.mean(err_id**2, axis=0)),
        validation_rms_nominal_nm=np.sqrt(np.mean(err_nom**2, axis=0)),
        consistency=tuple(consistency),
        unconstrained_violations=tuple(unconstrained),
        excitation=excitation,
        validation=validation,
        validation_sample_time_s=T,
        validation_q_rad=val.q_rad,
        validation_qd_rad_s=val.qd_rad_s,
        validation_qdd_rad_s2=val.qdd_rad_s2,
        validation_tau_sensed_nm=val.tau_sensed_nm,
        validation_tau_identified_nm=pred_id,
        validation_tau_nominal_nm=pred_nom,
    )
