"""External joint torque from what a torque-sensing arm measures (paper sec. 3.3, eq. 25; DESIGN.md 9).

Input per control instant (Ta = 6 ms): a `SensorFrame` with noisy encoders q, velocities qd and the
link-side joint torques tau_sens. Output: tau_ext (n,) [Nm] in the paper's sign convention

    tau_ext = tau_sens - tau_nom = -J^T F

for a force F that a person applies to the structure (J = translational Jacobian of the contact
point). The touch subtask a_2 = -c tau_ext = c J^T F (eq. 25) then makes the arm yield along the push.
Both estimators return this sign.

The nominal model is `build_model(config, rod_as_pivot_load=True)`: the rod's mass sits at the pivot
with no inertia and its hinges are held at 0 on the estimator's own `MjData`, so the rod's weight (and
the inertial force of the pivot mass) is part of tau_nom and is not read as a touch (DESIGN.md 6).
Only the n arm dofs enter. Non-finite frames are never propagated: the last estimate is held and
counted in `rejected_frames`.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import mujoco
import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.errors import ConfigError, DesignError
from nullspace_balance.kernels import use_numba, warm_up
from nullspace_balance.model.build import ModelIndex, build_nominal_model
from nullspace_balance.robot import SensorFrame
from nullspace_balance.sensing.rest_offset import (
    RestOffsetEstimator,
    RestOffsetSettings,
    SensorOffsetCorrection,
)

ESTIMATOR_KINDS: tuple[str, ...] = ("momentum", "inverse_dynamics")


class ExternalTorqueEstimator(Protocol):
    """tau_ext = tau_sens - tau_nom (eq. 25 sign, = -J^T F) from one sensor frame per control step."""

    @property
    def estimate_nm(self) -> np.ndarray:
        """The last tau_ext [Nm] (n,), a copy."""
        ...

    def reset(self, frame: SensorFrame) -> None:
        """Start (or restart) at `frame` in the steady state of an arm at rest there: the estimate
        is the static residual tau_sens - g(q) (zero for an exact model and nobody touching)."""
        ...

    def update(self, frame: SensorFrame) -> np.ndarray:
        """(n,) tau_ext [Nm] after `frame`; always finite."""
        ...


def _finite_frame(frame: SensorFrame) -> bool:
    # x.x is finite iff every entry of x is (an overflowing sum falls back to the entry-wise test);
    # one test for the three arrays and t in the usual case
    q, qd, tau = frame.q_rad, frame.qd_rad_s, frame.tau_sensed_nm
    vdot = np.vdot
    if type(q) is np.ndarray and type(qd) is np.ndarray and type(tau) is np.ndarray:
        if q.ndim == qd.ndim == tau.ndim == 1:  # a sum of floats is finite iff all are (or
            # it overflows: the entry-wise test below); tolist + sum beat three dots on 7 entries
            if math.isfinite(sum(q.tolist()) + sum(qd.tolist()) + sum(tau.tolist()) + frame.t_s):
                return True
        elif math.isfinite(q.dot(q) + qd.dot(qd) + tau.dot(tau) + frame.t_s):
            return True
    elif math.isfinite(vdot(q, q) + vdot(qd, qd) + vdot(tau, tau) + frame.t_s):
        return True
    for x in (q, qd, tau):
        if not (math.isfinite(vdot(x, x)) or np.all(np.isfinite(x))):
            return False
    return math.isfinite(frame.t_s)


def compiled_frame_dt(frame: SensorFrame, t_prev_s: float, period_s: float) -> float | None:
    """The time step since `t_prev_s` for an estimator's compiled step (`period_s` when time did
    not advance), or None when the frame's q, qd, tau are not float64 vectors or its time is not
    finite (the general path then decides)."""
    q, qd, tau, t = frame.q_rad, frame.qd_rad_s, frame.tau_sensed_nm, frame.t_s
    if not (
        type(q) is np.ndarray
        and type(qd) is np.ndarray
        and type(tau) is np.ndarray
        and q.dtype == qd.dtype == tau.dtype == np.float64
        and q.ndim == qd.ndim == tau.ndim == 1
        and math.isfinite(t)
    ):
        return None
    dt = t - t_prev_s
    return dt if dt > 0.0 else period_s


class _NominalDynamics:
    """The nominal model on its own MjData: arm joints from the frame, pendulum hinges held at 0."""

    def __init__(self, nominal_model: mujoco.MjModel) -> None:
        self.model = nominal_model
        self.data = mujoco.MjData(nominal_model)
        self.data.eq_active[:] = 0  # the rod is a pivot load, never a constraint here
        self.index = ModelIndex.of(nominal_model)
        self._full_m = np.zeros((nominal_model.nv, nominal_model.nv))
        self._dof_grid: Any = np.ix_(self.index.arm_dof, self.index.arm_dof)
        # contiguous addresses (the usual case) as slices: views instead of gathers
        self._qpos_index = _as_slice(self.index.arm_qpos)
        self._dof_index = _as_slice(self.index.arm_dof)
        if isinstance(self._dof_index, slice):
            self._dof_grid = (self._dof_index, self._dof_index)
        # views of the arm's block (contiguous addresses; None: gathers, the general path)
        contiguous = isinstance(self._qpos_index, slice) and isinstance(self._dof_index, slice)
        self._views: tuple[np.ndarray, ...] | None = None
        # without tendons and flexes, M and the bias need only the kinematic and dynamic stages
        self._light = nominal_model.ntendon == 0 and nominal_model.nflex == 0
        if contiguous:
            d, dof = self.data, self._dof_index
            self._views = (
                d.qpos[self._qpos_index],
                d.qvel[dof],
                self._full_m[dof, dof],
                d.qfrc_bias[dof],
                d.qfrc_passive[dof],
            )

    def evaluate_into(
        self, q_rad: np.ndarray, qd_rad_s: np.ndarray, mass_out: np.ndarray, bias_out: np.ndarray
    ) -> None:
        """`set_state(q, qd)` and `mass_and_bias()` into preallocated (n, n) and (n,) arrays: the
        same values (the pendulum hinges are never written, so they stay at 0)."""
        views = self._views
        if views is None:
            self.set_state(q_rad, qd_rad_s)
            mass, bias = self.mass_and_bias()
            mass_out[:] = mass
            bias_out[:] = bias
            return
        qpos, qvel, full_arm, qfrc_bias, qfrc_passive = views
        qpos[:] = q_rad
        qvel[:] = qd_rad_s
        m, d = self.model, self.data
        if self._light:
            # the stages of mj_fwdPosition / mj_fwdVelocity that M and qfrc_bias - qfrc_passive
            # depend on (no collision, constraints or actuation: the same values)
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_makeM(m, d)
            mujoco.mj_comVel(m, d)
            mujoco.mj_passive(m, d)
            mujoco.mj_rne(m, d, 0, d.qfrc_bias)
        else:
            mujoco.mj_fwdPosition(m, d)
            mujoco.mj_fwdVelocity(m, d)
        mujoco.mj_fullM(m, d, self._full_m)
        np.copyto(mass_out, full_arm)
        np.subtract(qfrc_bias, qfrc_passive, out=bias_out)

    def set_state(self, q_rad: np.ndarray, qd_rad_s: np.ndarray) -> None:
        d = self.data
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        d.qpos[self._qpos_index] = q_rad
        d.qvel[self._dof_index] = qd_rad_s

    def mass_and_bias(self) -> tuple[np.ndarray, np.ndarray]:
        """M(q) (n, n) and qfrc_bias - qfrc_passive (n,) of the arm at the state set last."""
        m, d = self.model, self.data
        mujoco.mj_fwdPosition(m, d)
        mujoco.mj_fwdVelocity(m, d)
        mujoco.mj_fullM(m, d, self._full_m)
        dof = self._dof_index
        return self._full_m[self._dof_grid].copy(), d.qfrc_bias[dof] - d.qfrc_passive[dof]

    def inverse(self, qdd_rad_s2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """mj_inverse at the state set last with arm acceleration `qdd`, hinge acceleration 0,
        without its sensors (mj_inverseSkip(m, d, mjSTAGE_NONE, skipsensor=1): nothing reads
        them; qfrc_inverse, qfrc_bias, qfrc_passive the same bits).

        Returns (tau_nom = M qdd + c + g - passive, c + g - passive), both (n,).
        """
        m, d, dof = self.model, self.data, self.index.arm_dof
        d.qacc[:] = 0.0
        d.qacc[dof] = qdd_rad_s2
        mujoco.mj_inverseSkip(m, d, _STAGE_NONE, 1)
        return d.qfrc_inverse[dof].copy(), d.qfrc_bias[dof] - d.qfrc_passive[dof]


_STAGE_NONE = int(mujoco.mjtStage.mjSTAGE_NONE)


class _LowPass:
    """Butterworth low-pass of order 1 or 2 (bilinear, prewarped), vector-valued, unit DC gain."""

    def __init__(self, cutoff_hz: float, sample_time_s: float, order: int, width: int) -> None:
        if order not in (1, 2):
            raise DesignError(f"low-pass order must be 1 or 2, got {order}")
        nyquist_hz = 0.5 / sample_time_s
        if not (0.0 < cutoff_hz < nyquist_hz):
            raise DesignError(
                f"filter cutoff {cutoff_hz} Hz must lie in (0, {nyquist_hz:.1f}) Hz "
                f"(Nyquist of Ta = {sample_time_s} s)"
            )
        k = math.tan(math.pi * cutoff_hz * sample_time_s)
        if order == 1:
            b0 = k / (1.0 + k)
            self._b = (b0, b0, 0.0)
            self._a = ((k - 1.0) / (k + 1.0), 0.0)
        else:
            norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
            b0 = k * k * norm
            self._b = (b0, 2.0 * b0, b0)
            self._a = (2.0 * (k * k - 1.0) * norm, (1.0 - math.sqrt(2.0) * k + k * k) * norm)
        self._z1 = np.zeros(width)
        self._z2 = np.zeros(width)

    @property
    def coefficients(self) -> tuple[float, float, float, float, float]:
        """(b0, b1, b2, a1, a2)."""
        return (*self._b, *self._a)

    def reset(self, steady_value: np.ndarray) -> None:
        """Steady state for a constant input `steady_value` (transposed direct form II)."""
        b0, _, b2 = self._b
        _, a2 = self._a
        # in place: the state arrays are owned (a compiled step may hold their addresses)
        np.copyto(self._z1, (1.0 - b0) * steady_value)
        np.copyto(self._z2, (b2 - a2) * steady_value)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        b0, b1, b2 = self._b
        a1, a2 = self._a
        z1, z2 = self._z1, self._z2
        y = b0 * x + z1
        # z1 = b1 x - a1 y + z2, z2 = b2 x - a2 y, in place (the same operations)
        np.multiply(x, b1, out=z1)
        z1 -= a1 * y
        z1 += z2
        np.multiply(x, b2, out=z2)
        z2 -= a2 * y
        return y


class InverseDynamicsEstimator:
    """The paper's estimator (sec. 3.3): tau_ext = tau_sens - tau_nom(q, qd, qdd_est), eq. 25 sign.

    qdd_est is the difference (qd_k - qd_{k-1}) / T passed through a Butterworth low-pass at
    `acceleration_filter_hz` (order 1 or 2). Trade-off: the raw difference amplifies velocity noise by
    sqrt(2)/T (1e-4 rad/s gives about 0.14 rad/s^2, about 0.4 Nm per sample through M at 1 kHz;
    6x less at Ta = 6 ms); the filter removes that, but delays qdd by about 1/(2 pi f_c) per order
    (~10-15 ms at 15 Hz), so while the arm accelerates the nominal inertial torque would lag the sensed
    one. The matching low-pass: the measured part tau_sens - (c + g) goes through the same filter, so
    both sides carry the same lag and the estimate is the low-passed true tau_ext, also while moving:

        tau_ext = LP[tau_sens - (b_k + b_{k-1}) / 2] - M(q) LP[(qd_k - qd_{k-1}) / T]

    with b = c + g - passive and M qdd from `mj_inverse` on the nominal model (M(q) varies slowly
    against the filter). tau_sens is the mean over the period [t_{k-1}, t_k], and so is the velocity
    difference over T; the bias is taken at the same period mean (trapezoid of its end points; at
    the end point alone, interact's fast swing read 0.40 Nm instead of 0.29 Nm with nobody touching).
    """

    def __init__(
        self,
        nominal_model: mujoco.MjModel,
        sample_time_s: float,
        acceleration_filter_hz: float,
        *,
        filter_order: int = 2,
        kernels: str = "python",
    ) -> None:
        if not (math.isfinite(sample_time_s) and sample_time_s > 0.0):
            raise DesignError(f"sample time must be positive, got {sample_time_s}")
        self._dyn = _NominalDynamics(nominal_model)
        self._n = self._dyn.index.n_joints
        self._T = sample_time_s
        self._acc_lp = _LowPass(acceleration_filter_hz, sample_time_s, filter_order, self._n)
        self._meas_lp = _LowPass(acceleration_filter_hz, sample_time_s, filter_order, self._n)
        # the state is written in place (owned arrays): the compiled step holds their addresses
        self._qd_prev = np.zeros(self._n)
        self._bias_prev = np.zeros(self._n)
        self._t_prev = math.nan
        self._estimate = np.zeros(self._n)
        self._started = False
        self.rejected_frames = 0
        # `[performance] kernels` with libmujoco's functions (`native.mujoco_c()`) and contiguous
        # arm addresses: the update's step in one call
        # (`sensing.inverse_kernels.inverse_dynamics_step`)
        self._step_kernel: Any = None
        self._rest_step_kernel: Any = None
        self._coeffs = np.array(self._acc_lp.coefficients)
        self._pack = np.zeros(0, dtype=np.int64)
        if use_numba(kernels):
            self._pack = self._fused_pack()
            if self._pack.size:
                from nullspace_balance.sensing.inverse_kernels import (
                    inverse_dynamics_step,
                    inverse_rest_step,
                )

                self._step_kernel = inverse_dynamics_step
                # `compiled_update_with_rest_offset`'s (warmed up by the RestOffsetEstimator)
                self._rest_step_kernel = inverse_rest_step
                v = self._estimate
                warm_up(inverse_dynamics_step, v, v, v, self._pack, sample_time_s)

    def _fused_pack(self) -> np.ndarray:
        """`inverse_dynamics_step`'s int64 pack (`sensing.inverse_kernels.I_*`), empty when it
        cannot run."""
        from nullspace_balance.native import address, function_address, mujoco_c
        from nullspace_balance.sensing import inverse_kernels as k

        mj, dyn = mujoco_c(), self._dyn
        qpos_index, dof = dyn._qpos_index, dyn._dof_index
        inverse_skip = function_address("mj_inverseSkip")
        if (
            mj is None
            or inverse_skip is None
            or not (isinstance(qpos_index, slice) and isinstance(dof, slice))
        ):
            return np.zeros(0, dtype=np.int64)
        d = dyn.data
        pack = np.zeros(k.INVERSE_PACK_SIZE, dtype=np.int64)
        pointers = {
            k.I_MODEL: address(dyn.model),
            k.I_DATA: address(d),
            k.I_QPOS: d.qpos.ctypes.data,
            k.I_QVEL: d.qvel.ctypes.data,
            k.I_QACC: d.qacc.ctypes.data,
            k.I_INVERSE_OUT: d.qfrc_inverse[dof].ctypes.data,
            k.I_BIAS: d.qfrc_bias[dof].ctypes.data,
            k.I_PASSIVE: d.qfrc_passive[dof].ctypes.data,
            k.I_QD_PREV: self._qd_prev.ctypes.data,
            k.I_BIAS_PREV: self._bias_prev.ctypes.data,
            k.I_ESTIMATE: self._estimate.ctypes.data,
            k.I_ACC_Z1: self._acc_lp._z1.ctypes.data,
            k.I_ACC_Z2: self._acc_lp._z2.ctypes.data,
            k.I_MEAS_Z1: self._meas_lp._z1.ctypes.data,
            k.I_MEAS_Z2: self._meas_lp._z2.ctypes.data,
            k.I_COEFFS: self._coeffs.ctypes.data,
            k.I_NQ: dyn.model.nq,
            k.I_NV: dyn.model.nv,
            k.I_QPOS_START: qpos_index.start,
            k.I_DOF: dof.start,
            k.I_N: self._n,
            k.I_INVERSE_FN: inverse_skip,
        }
        for i, value in pointers.items():
            pack[i] = value
        return pack

    @property
    def estimate_nm(self) -> np.ndarray:
        """The last tau_ext [Nm] (a copy)."""
        return self._estimate.copy()

    def warm_up_with_rest_offset(self, rest_pack: np.ndarray) -> None:
        """Load `compiled_update_with_rest_offset`'s kernel (`inverse_kernels.inverse_rest_step`)
        for a `RestOffsetEstimator`'s pack (called by it at its construction)."""
        v = self._estimate
        warm_up(self._rest_step_kernel, v, v, v, self._pack, self._T, rest_pack)

    def _compiled_dt(self, frame: SensorFrame) -> float | None:
        """`compiled_frame_dt` from this estimator's last time and period."""
        return compiled_frame_dt(frame, self._t_prev, self._T)

    def compiled_update_with_rest_offset(self, frame: SensorFrame, rest_pack: np.ndarray) -> int:
        """`update(frame)` with its raw estimate passed on to the rest offset's compiled step in
        the same call (`sensing.inverse_kernels.inverse_rest_step`; `rest_pack`:
        `RestOffsetEstimator`'s, whose raw array receives the estimate). Returns the rest step's
        status (`REST_*`), or -1 when the compiled step cannot take the frame (nothing done: call
        `update`)."""
        if self._step_kernel is None or not self._started:
            return -1
        dt = self._compiled_dt(frame)
        if dt is None:
            return -1
        status = self._rest_step_kernel(
            frame.q_rad, frame.qd_rad_s, frame.tau_sensed_nm, self._pack, dt, rest_pack
        )
        estimator = status >> 2
        if estimator == 0:  # STEP_DONE
            self._t_prev = frame.t_s
        elif estimator == 1:  # STEP_NOT_FINITE: the estimate held
            self.rejected_frames += 1
        else:  # STEP_GENERAL: nothing touched
            return -1
        return status & 3

    def reset(self, frame: SensorFrame) -> None:
        """Filters at steady state for the arm at rest in `frame`: estimate tau_sens - g(q)."""
        self._estimate[:] = 0.0
        self._started = False
        if not _finite_frame(frame):
            self.rejected_frames += 1
            return
        self._dyn.set_state(frame.q_rad, frame.qd_rad_s)
        _, bias = self._dyn.inverse(np.zeros(self._n))
        self._meas_lp.reset(frame.tau_sensed_nm - bias)
        self._acc_lp.reset(np.zeros(self._n))
        np.copyto(self._estimate, np.asarray(frame.tau_sensed_nm, dtype=float) - bias)
        np.copyto(self._bias_prev, bias)
        np.copyto(self._qd_prev, np.asarray(frame.qd_rad_s, dtype=float))
        self._t_prev = frame.t_s
        self._started = True

    def update(self, frame: SensorFrame) -> np.ndarray:
        """tau_ext [Nm] (7,) = tau_sens - tau_nom; a non-finite frame holds the last value."""
        step = self._step_kernel
        dt = None if step is None or not self._started else self._compiled_dt(frame)
        if dt is not None:
            status = step(frame.q_rad, frame.qd_rad_s, frame.tau_sensed_nm, self._pack, dt)
            if status == 0:  # STEP_DONE
                self._t_prev = frame.t_s
                return self._estimate.copy()
            if status == 1:  # STEP_NOT_FINITE: as `_finite_frame` would have found
                self.rejected_frames += 1
                return self._estimate.copy()
            # STEP_GENERAL: the general path below
        if not _finite_frame(frame):
            self.rejected_frames += 1
            return self._estimate.copy()
        if not self._started:
            self.reset(frame)
            return self._estimate.copy()
        dt = frame.t_s - self._t_prev
        if not (dt > 0.0):
            dt = self._T
        qd = np.asarray(frame.qd_rad_s, dtype=float)
        qdd_raw = (qd - self._qd_prev) / dt
        np.copyto(self._qd_prev, qd)
        self._t_prev = frame.t_s
        qdd_est = self._acc_lp(qdd_raw)
        self._dyn.set_state(frame.q_rad, qd)
        tau_nom, bias = self._dyn.inverse(qdd_est)
        measured = self._meas_lp(frame.tau_sensed_nm - 0.5 * (bias + self._bias_prev))
        np.copyto(self._estimate, measured - (tau_nom - bias))
        np.copyto(self._bias_prev, bias)
        return self._estimate.copy()


class MomentumObserver:
    """Generalised-momentum observer (De Luca), eq. 25 sign: returns tau_ext = -r.

    Continuous form: p = M(q) qd, dp/dt = tau + C^T qd - g + tau_J with tau_J = J^T F, and
    r = K_O (p - p_0 - int (tau + C^T qd - g + r) dt), so dr/dt = K_O (tau_J - r): a first-order low-pass
    of J^T F, time constant 1/K_O, no acceleration needed. In MuJoCo terms C^T qd - g = Mdot qd -
    (qfrc_bias - qfrc_passive).

    Discretisation at T = Ta (6 ms). The torque sensor reads the mean link-side torque over the
    period that ended at the frame (`SensorFrame.tau_sensed_nm`; the simulator's sensor model), so
    T tau_sens_k is already the exact integral of the torque over [t_{k-1}, t_k]; only the bias
    b = qfrc_bias - qfrc_passive of the nominal model (rod as pivot load), known at the frame
    instants, is integrated by the trapezoidal rule:

        sigma_k = sigma_{k-1} + T tau_sens_k - T/2 (b_k + b_{k-1})
                  + (M_k - M_{k-1}) (qd_k + qd_{k-1}) / 2 + T r_{k-1}
        r_k     = K_d (p_k - p_0 - sigma_k)

    ((M_k - M_{k-1}) qd_mid integrates Mdot qd), exact for the nominal model up to the
    second-order quadrature error of b and Mdot qd. A trapezoid over two torque means,
    T/2 (tau_sens_k + tau_sens_{k-1}), would shift the torque by half a period against the momentum
    p_k - p_{k-1}: an error of K_d T/2 (tau_sens_k - tau_sens_{k-1}) per step, i.e. a high-pass of
    the sensed torque. In fast self motion (joint 3 braking at its speed bound, joint 2's torque
    changing by tens of Nm per period) that read as a ringing "touch" of up to 3.4 Nm.

    Then r_k = (1 - K_d T) r_{k-1} + K_d T tau_J, with tau_J the interval mean of J^T F. The plain
    gain K_d = K_O has the pole 1 - K_O T = 0.7 at K_O = 50/s, T = 6 ms (time constant 16.8 ms
    instead of 20 ms; it oscillates for K_O T > 1 and is unstable beyond 2). This class uses the
    zero-order-hold gain K_d = (1 - exp(-K_O T)) / T (43.2/s), whose pole exp(-K_O T) = 0.741 is
    exactly the continuous observer's: a 1/K_O = 20 ms lag, stable for every K_O > 0.
    """

    def __init__(
        self,
        nominal_model: mujoco.MjModel,
        sample_time_s: float,
        gain_1_s: float,
        *,
        kernels: str = "python",
    ) -> None:
        if not (math.isfinite(sample_time_s) and sample_time_s > 0.0):
            raise DesignError(f"sample time must be positive, got {sample_time_s}")
        if not (math.isfinite(gain_1_s) and gain_1_s > 0.0):
            raise DesignError(f"momentum observer gain K_O must be positive, got {gain_1_s} 1/s")
        self._dyn = _NominalDynamics(nominal_model)
        self._n = self._dyn.index.n_joints
        self._T = sample_time_s
        self.gain_1_s = gain_1_s
        self._p0 = np.zeros(self._n)
        self._sigma = np.zeros(self._n)
        self._r = np.zeros(self._n)
        self._bias_prev = np.zeros(self._n)
        self._m_prev = np.zeros((self._n, self._n))
        self._qd_prev = np.zeros(self._n)
        self._t_prev = math.nan
        self._started = False
        self.rejected_frames = 0
        # the hot path's workspaces: the next step's M, b, qd (swapped with the *_prev ones) and
        # temporaries; K_d of the nominal period, computed once
        n = self._n
        self._mass_next = np.zeros((n, n))
        self._bias_next = np.zeros(n)
        self._qd_next = np.zeros(n)
        self._dm = np.zeros((n, n))
        self._t1 = np.zeros(n)
        self._t2 = np.zeros(n)
        self._kd_nominal = (gain_1_s, self.discrete_gain_1_s(sample_time_s))
        # `[performance] kernels`: the update's arithmetic in one numba kernel, or None
        self._kernel: Any = None
        # and, with libmujoco's functions (`native.mujoco_c()`) on the light contiguous path, the
        # whole step (MuJoCo calls included) in one call: `sensing.kernels.momentum_step` on the
        # addresses in `_pack` (of arrays this object owns and never replaces), or None
        self._step_kernel: Any = None
        self._rest_step_kernel: Any = None
        self._pack = np.zeros(0, dtype=np.int64)
        if use_numba(kernels):
            from nullspace_balance.sensing.kernels import momentum_update

            self._kernel = momentum_update
            v, dt = self._sigma, sample_time_s
            warm_up(momentum_update, v, v, v, v, v, self._dm, self._dm, v, v, v, dt, dt)
            self._pack = self._fused_pack()
            if self._pack.size:
                from nullspace_balance.sensing.kernels import momentum_rest_step, momentum_step

                self._step_kernel = momentum_step
                warm_up(momentum_step, v, v, v, self._pack, dt, dt)
                # `compiled_update_with_rest_offset`'s (warmed up by the RestOffsetEstimator)
                self._rest_step_kernel = momentum_rest_step

    def _fused_pack(self) -> np.ndarray:
        """`momentum_step`'s int64 pack (`sensing.kernels.P_*`), empty when it cannot run."""
        from nullspace_balance.native import address, mujoco_c
        from nullspace_balance.sensing import kernels as k

        mj, dyn = mujoco_c(), self._dyn
        if mj is None or dyn._views is None or not dyn._light:
            return np.zeros(0, dtype=np.int64)
        qpos, qvel, _, bias, passive = dyn._views
        dof = dyn._dof_index
        assert isinstance(dof, slice)
        pack = np.zeros(k.PACK_SIZE, dtype=np.int64)
        pointers = {
            k.P_MODEL: address(dyn.model),
            k.P_DATA: address(dyn.data),
            k.P_QPOS: qpos.ctypes.data,
            k.P_QVEL: qvel.ctypes.data,
            k.P_FULL_M: dyn._full_m.ctypes.data,
            k.P_BIAS: bias.ctypes.data,
            k.P_PASSIVE: passive.ctypes.data,
            k.P_QFRC_BIAS: dyn.data.qfrc_bias.ctypes.data,
            k.P_SIGMA: self._sigma.ctypes.data,
            k.P_R: self._r.ctypes.data,
            k.P_BIAS_PREV: self._bias_prev.ctypes.data,
            k.P_M_PREV: self._m_prev.ctypes.data,
            k.P_QD_PREV: self._qd_prev.ctypes.data,
            k.P_P0: self._p0.ctypes.data,
            k.P_NV: dyn.model.nv,
            k.P_DOF: dof.start,
            k.P_N: self._n,
            k.P_KINEMATICS: mj.kinematics,
            k.P_COM_POS: mj.com_pos,
            k.P_MAKE_M: mj.make_m,
            k.P_COM_VEL: mj.com_vel,
            k.P_PASSIVE_FN: mj.passive,
            k.P_RNE: mj.rne,
            k.P_FULL_M_FN: mj.full_m,
        }
        for i, value in pointers.items():
            pack[i] = value
        return pack

    @property
    def estimate_nm(self) -> np.ndarray:
        """The last tau_ext = -r [Nm] (a copy)."""
        return -self._r

    def gain_for_step(self, dt_s: float) -> float:
        """K_d of a step of `dt_s`: the one designed at construction for the nominal period and
        gain, else `discrete_gain_1_s(dt_s)`."""
        gain, kd = self._kd_nominal
        if dt_s != self._T or gain != self.gain_1_s:
            kd = self.discrete_gain_1_s(dt_s)
        return kd

    def _compiled_timing(self, frame: SensorFrame) -> tuple[float, float] | None:
        """(dt, K_d) of `frame` for the compiled step, None when it cannot take the frame (not
        started, not three float64 vectors, or t not finite: the general path)."""
        dt = compiled_frame_dt(frame, self._t_prev, self._T) if self._started else None
        if dt is None:
            return None
        return dt, self.gain_for_step(dt)

    def compiled_update_with_rest_offset(self, frame: SensorFrame, rest_pack: np.ndarray) -> int:
        """`update(frame)` with its raw estimate passed on to the rest offset's compiled step in
        the same call (`sensing.kernels.momentum_rest_step`; `rest_pack`: `RestOffsetEstimator`'s,
        whose raw array receives -r). Returns the rest step's status (`REST_*`), or -1 when the
        compiled step cannot take the frame (nothing done: call `update`)."""
        timing = None if self._step_kernel is None else self._compiled_timing(frame)
        if timing is None:
            return -1
        status = self._rest_step_kernel(
            frame.q_rad, frame.qd_rad_s, frame.tau_sensed_nm, self._pack, *timing, rest_pack
        )
        observer = status >> 2
        if observer == 0:  # STEP_DONE
            self._t_prev = frame.t_s
        elif observer == 1:  # STEP_NOT_FINITE: the estimate held
            self.rejected_frames += 1
        else:  # STEP_GENERAL: nothing touched
            return -1
        return status & 3

    def discrete_gain_1_s(self, dt_s: float) -> float:
        """K_d = (1 - exp(-K_O dt)) / dt: the gain whose discrete pole is exp(-K_O dt)."""
        return -math.expm1(-self.gain_1_s * dt_s) / dt_s

    def _evaluate(self, frame: SensorFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """M(q_k), b_k = qfrc_bias - qfrc_passive and qd_k of the nominal model at `frame`."""
        qd = np.asarray(frame.qd_rad_s, dtype=float)
        self._dyn.set_state(frame.q_rad, qd)
        mass, bias = self._dyn.mass_and_bias()
        return mass, bias, qd

    def reset(self, frame: SensorFrame) -> None:
        """p_0 = M(q) qd of `frame` and the observer's steady state for an arm at rest there:
        r = -(tau_sens - b), sigma = -r / K_d (so the estimate starts at the static residual, with
        no 1/K_O transient)."""
        self._r[:] = 0.0
        self._sigma[:] = 0.0
        self._started = False
        if not _finite_frame(frame):
            self.rejected_frames += 1
            return
        mass, bias, qd = self._evaluate(frame)
        r = -(np.asarray(frame.tau_sensed_nm, dtype=float) - bias)
        # into the arrays this object owns (the compiled step's pack points at them)
        np.copyto(self._r, r)
        np.copyto(self._sigma, -r / self.discrete_gain_1_s(self._T))
        np.copyto(self._p0, mass @ qd)
        np.copyto(self._bias_prev, bias)
        np.copyto(self._m_prev, mass)
        np.copyto(self._qd_prev, qd)
        self._t_prev = frame.t_s
        self._started = True

    def update(self, frame: SensorFrame) -> np.ndarray:
        """tau_ext [Nm] (7,) = -r; a non-finite frame holds the last value (and is counted)."""
        step = self._step_kernel
        timing = None if step is None else self._compiled_timing(frame)
        if timing is not None:
            status = step(frame.q_rad, frame.qd_rad_s, frame.tau_sensed_nm, self._pack, *timing)
            if status == 0:  # STEP_DONE
                self._t_prev = frame.t_s
                return -self._r
            if status == 1:  # STEP_NOT_FINITE: as `_finite_frame` would have found
                self.rejected_frames += 1
                return -self._r
            # STEP_GENERAL (nothing touched): the general path below
        if not _finite_frame(frame):
            self.rejected_frames += 1
            return -self._r
        if not self._started:
            self.reset(frame)
            return -self._r
        dt = frame.t_s - self._t_prev
        if not (dt > 0.0):
            dt = self._T
        # in place on preallocated arrays, the operations of
        #   sigma = sigma + dt tau - 0.5 dt (b + b_prev) + 0.5 (M - M_prev) (qd + qd_prev) + dt r
        #   r = K_d (M qd - p0 - sigma)
        # in the same order (left to right)
        mass, bias, qd = self._mass_next, self._bias_next, self._qd_next
        np.copyto(qd, frame.qd_rad_s)
        self._dyn.evaluate_into(frame.q_rad, qd, mass, bias)
        sigma, r, t1, t2, dm = self._sigma, self._r, self._t1, self._t2, self._dm
        kd = self.gain_for_step(dt)
        tau = frame.tau_sensed_nm
        if self._kernel is not None and type(tau) is np.ndarray and tau.dtype == np.float64:
            self._kernel(
                sigma, r, tau, bias, self._bias_prev, mass, self._m_prev, qd, self._qd_prev,
                self._p0, dt, kd,
            )  # fmt: skip
            return self._finish_update(frame, mass, bias, qd)
        np.multiply(tau, dt, out=t1)  # period mean: exact integral
        sigma += t1
        np.add(bias, self._bias_prev, out=t1)
        t1 *= 0.5 * dt
        sigma -= t1
        np.subtract(mass, self._m_prev, out=dm)
        dm *= 0.5
        np.add(qd, self._qd_prev, out=t1)
        np.dot(dm, t1, out=t2)
        sigma += t2
        np.multiply(r, dt, out=t1)
        sigma += t1
        np.dot(mass, qd, out=t1)
        t1 -= self._p0
        t1 -= sigma
        np.multiply(t1, kd, out=r)
        return self._finish_update(frame, mass, bias, qd)

    def _finish_update(
        self, frame: SensorFrame, mass: np.ndarray, bias: np.ndarray, qd: np.ndarray
    ) -> np.ndarray:
        if self._step_kernel is not None:  # the pack points at the *_prev arrays: keep them
            np.copyto(self._m_prev, mass)
            np.copyto(self._bias_prev, bias)
            np.copyto(self._qd_prev, qd)
            self._t_prev = frame.t_s
            return -self._r
        # the buffers of this step become the previous ones; the previous ones the next
        self._mass_next, self._m_prev = self._m_prev, mass
        self._bias_next, self._bias_prev = self._bias_prev, bias
        self._qd_next, self._qd_prev = self._qd_prev, qd
        self._t_prev = frame.t_s
        return -self._r


def make_external_torque_estimator(
    kind: str,
    nominal_model: mujoco.MjModel,
    sample_time_s: float,
    *,
    momentum_gain_1_s: float,
    acceleration_filter_hz: float,
    kernels: str = "python",
) -> ExternalTorqueEstimator:
    """The estimator named by `kind` (config `interaction.touch_estimator`): one of ESTIMATOR_KINDS;
    `kernels` is `[performance] kernels` (the estimators' update)."""
    if kind == "momentum":
        return MomentumObserver(nominal_model, sample_time_s, momentum_gain_1_s, kernels=kernels)
    if kind == "inverse_dynamics":
        return InverseDynamicsEstimator(
            nominal_model, sample_time_s, acceleration_filter_hz, kernels=kernels
        )
    raise ConfigError(
        f"unknown external torque estimator '{kind}'; accepted: {', '.join(ESTIMATOR_KINDS)}"
    )


def rest_offset_settings_from_config(config: Config) -> RestOffsetSettings:
    """`[interaction] touch_rest_offset_s`, `touch_rest_speed_rad_s`, `touch_rest_relearn_rad`."""
    c = config.interaction
    return RestOffsetSettings(
        window_s=c.touch_rest_offset_s,
        speed_rad_s=c.touch_rest_speed_rad_s,
        relearn_rad=c.touch_rest_relearn_rad,
    )


def has_identified_model(config: Config) -> bool:
    """True when `[nominal_model]` carries identified link parameters or torque-sensor offsets."""
    n = config.nominal_model
    return bool(n.link_mass_kg or n.link_com_m or n.link_inertia_kg_m2 or n.torque_offset_nm)


def rest_offset_enabled(config: Config) -> bool:
    """`interaction.touch_rest_offset`: "on", "off", or "auto" (on without an identified model)."""
    mode = config.interaction.touch_rest_offset
    return mode == "on" or (mode == "auto" and not has_identified_model(config))


def external_torque_estimator_from_config(
    config: Config, kind: str | None = None, nominal_model: mujoco.MjModel | None = None
) -> ExternalTorqueEstimator:
    """The controller's estimator of eq. 25 as the configuration asks for it.

    `kind` (default `interaction.touch_estimator`) on the nominal model (`build_nominal_model`:
    the identified link parameters of `[nominal_model]` where given), fed tau_sensed minus the
    identified `nominal_model.torque_offset_nm`, and with the rest offset learned while the arm is
    still (`rest_offset.RestOffsetEstimator`) when `rest_offset_enabled(config)`. Joint friction
    needs no model here: the torque sensors sit on the link side of the gearbox (DESIGN.md 7, 13).
    """
    c = config.interaction
    estimator: ExternalTorqueEstimator = make_external_torque_estimator(
        c.touch_estimator if kind is None else kind,
        build_nominal_model(config) if nominal_model is None else nominal_model,
        config.control.sample_time_s,
        momentum_gain_1_s=c.momentum_observer_gain_1_s,
        acceleration_filter_hz=c.acceleration_filter_hz,
        kernels=config.performance.kernels,
    )
    if config.nominal_model.torque_offset_nm:
        estimator = SensorOffsetCorrection(
            estimator, np.array(config.nominal_model.torque_offset_nm)
        )
    if rest_offset_enabled(config):
        estimator = RestOffsetEstimator(
            estimator,
            rest_offset_settings_from_config(config),
            config.control.sample_time_s,
            kernels=config.performance.kernels,
        )
    return estimator


def _as_slice(index: np.ndarray) -> slice | np.ndarray:
    """`index` as an equal slice if it is a contiguous ascending run, else unchanged."""
    start = int(index[0]) if index.size else 0
    if index.size and np.array_equal(index, np.arange(start, start + index.size)):
        return slice(start, start + index.size)
    return index
