"""Two-plane balance controller: Kalman observer + discrete LQR + desired-trajectory integration.

Paper sec. 2.1-2.2: the spherical pendulum is two decoupled planes (eq. 1).  Plane ``alpha``
(hinge about +x) is driven by the world-y acceleration, plane ``beta`` (hinge about +y) by the
world-x acceleration; signs as documented in :mod:`nullspace_balance.pendulum.model`.

Arrays named ``*_xy_*`` are ordered ``[x, y]``; tilt arrays ``[alpha, beta]``.

Per control step ``k`` (sample time ``T``): each plane's observer predicts with the acceleration
applied over the previous sample and corrects with ``[angle, r - r0]``; ``u = k^T x_hat``
(clipped to ``max_accel_m_s2``); then the desired end-effector trajectory is integrated exactly
for a constant acceleration over the coming sample::

    x_d[k+1]     = x_d[k] + xd_dot[k] T + u T^2 / 2
    xd_dot[k+1]  = xd_dot[k] + u T

The returned command holds ``x_d[k+1]`` and ``xd_dot[k+1]`` (targets at the end of this sample,
for eq. 17) and the ``u`` applied over ``[t_k, t_k+1]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nullspace_balance.errors import DesignError
from nullspace_balance.kernels import use_numba, warm_up
from nullspace_balance.pendulum.lqr import (
    DEFAULT_Q_U,
    DEFAULT_Q_X,
    LqrDesign,
    design_lqr,
    zoh_discretize,
)
from nullspace_balance.pendulum.model import PlaneModel, RodParameters, alpha_plane, beta_plane
from nullspace_balance.pendulum.observer import (
    MEASUREMENT_MATRIX,
    KalmanDesign,
    NoiseParameters,
    PlaneObserver,
    design_kalman,
    measurement_noise_matrix,
    process_noise_model,
)
from nullspace_balance.pendulum.validation import check_finite_matrix, positive_finite

__all__ = ["BalanceCommand", "BalanceController", "BalanceSettings"]


def _default_rod() -> RodParameters:
    return RodParameters(length_m=0.5, mass_kg=0.11)


def _default_q() -> np.ndarray:
    return np.diag(np.array(DEFAULT_Q_X, dtype=float))


@dataclass(frozen=True, eq=False)
class BalanceSettings:
    """Parameters of :class:`BalanceController` (validated; ``DesignError`` names the field).

    ``Q_x`` (4, 4) and ``q_u`` are the per-plane LQR weights of eq. 4 (both planes alike);
    ``noise`` the observer noise model; ``max_accel_m_s2`` clips each axis' commanded
    acceleration; ``r0_xy_m`` is the initial equilibrium position ``[r_x0, r_y0]`` [m];
    ``paper_signs`` uses eq. 1's literal signs (wrong for the simulator's hinges: diverges).
    """

    rod: RodParameters = field(default_factory=_default_rod)
    sample_time_s: float = 0.006
    Q_x: np.ndarray = field(default_factory=_default_q)
    q_u: float = DEFAULT_Q_U
    noise: NoiseParameters = field(default_factory=NoiseParameters)
    max_accel_m_s2: float = 15.0
    r0_xy_m: np.ndarray = field(default_factory=lambda: np.zeros(2))
    paper_signs: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.rod, RodParameters):
            raise DesignError(f"rod must be a RodParameters, got {type(self.rod).__name__}")
        if not isinstance(self.noise, NoiseParameters):
            raise DesignError(f"noise must be a NoiseParameters, got {type(self.noise).__name__}")
        for name in ("sample_time_s", "max_accel_m_s2"):
            object.__setattr__(self, name, positive_finite(name, getattr(self, name)))
        q = check_finite_matrix("Q_x", self.Q_x, (4, 4))
        q.setflags(write=False)
        object.__setattr__(self, "Q_x", q)
        r0 = check_finite_matrix("r0_xy_m", self.r0_xy_m, (2,))
        r0.setflags(write=False)
        object.__setattr__(self, "r0_xy_m", r0)


@dataclass(frozen=True, eq=False)
class BalanceCommand:
    """Output of one :meth:`BalanceController.step` (never contains NaN).

    ``x_d_xy_m``, ``xd_dot_xy_m_s``: desired EE position / velocity at the end of the sample;
    ``u_xy_m_s2``: applied (clipped) acceleration, ``u_unclipped_xy_m_s2`` before clipping,
    ``clipped_xy``: whether each axis was clipped; ``state_alpha``/``state_beta``: observer
    estimates ``[angle_rad, rate_rad_s, r - r0 _m, r_dot_m_s]``; ``measurement_used``: per plane
    ``[alpha, beta]``, False when the step only predicted; ``step_index``: 0-based counter.
    ``waiting``: True while the controller has not started because every measurement so far had
    a non-finite entry (then ``u = 0``, ``x_d`` = the finite part of the EE position, else ``r0``,
    ``step_index = -1``): the caller should hold the arm.
    """

    x_d_xy_m: np.ndarray
    xd_dot_xy_m_s: np.ndarray
    u_xy_m_s2: np.ndarray
    u_unclipped_xy_m_s2: np.ndarray
    clipped_xy: np.ndarray
    state_alpha: np.ndarray
    state_beta: np.ndarray
    measurement_used: np.ndarray
    step_index: int
    waiting: bool = False

    @classmethod
    def of(
        cls,
        x_d_xy_m: np.ndarray,
        xd_dot_xy_m_s: np.ndarray,
        u_xy_m_s2: np.ndarray,
        u_unclipped_xy_m_s2: np.ndarray,
        clipped_xy: np.ndarray,
        state_alpha: np.ndarray,
        state_beta: np.ndarray,
        measurement_used: np.ndarray,
        step_index: int,
    ) -> BalanceCommand:
        """``BalanceCommand(...)`` of a running step (``waiting`` False), built without the
        frozen dataclass's per-field ``object.__setattr__`` (the hot path)."""
        cmd = object.__new__(cls)
        cmd.__dict__.update(
            x_d_xy_m=x_d_xy_m, xd_dot_xy_m_s=xd_dot_xy_m_s, u_xy_m_s2=u_xy_m_s2,
            u_unclipped_xy_m_s2=u_unclipped_xy_m_s2, clipped_xy=clipped_xy,
            state_alpha=state_alpha, state_beta=state_beta, measurement_used=measurement_used,
            step_index=step_index, waiting=False,
        )  # fmt: skip
        return cmd


def _finite_or(values: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(values), values, fallback)


_FLANGE_ROWS = np.eye(3).reshape(9)  # the argument types of `step_reading`'s kernel (warm-up)
_FLANGE_POSITION = np.zeros(3)


def _as_pair(name: str, value: object) -> np.ndarray:
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (2,):
        return value  # already what the conversion below would give (it is only read)
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (2,):
        raise DesignError(f"{name} must have shape (2,), got {arr.shape}")
    return arr


class BalanceController:
    """Balances the rod with two planes (alpha <-> y, beta <-> x); designs at construction.

    The first :meth:`step` with a fully finite measurement starts the controller (as
    :meth:`reset` would) unless :meth:`reset` was called; before that, see
    ``BalanceCommand.waiting``.  Afterwards a non-finite input makes the affected plane predict
    only (its observer skips the correction).

    Counters: ``non_finite_count`` (steps with any non-finite input), ``clip_count`` (steps with
    a clipped axis); ``consecutive_predict_only`` (max over planes) for a supervisor.
    """

    def __init__(self, settings: BalanceSettings | None = None, kernels: str = "python") -> None:
        """`kernels` is `[performance] kernels`: "numba" runs a finite step in one compiled
        kernel (`pendulum.kernels.balance_step`, the same operations to round-off)."""
        s = BalanceSettings() if settings is None else settings
        if not isinstance(s, BalanceSettings):
            raise DesignError(f"settings must be a BalanceSettings, got {type(s).__name__}")
        self._settings = s
        self._T = s.sample_time_s
        self.plane_alpha: PlaneModel = alpha_plane(s.rod, paper_signs=s.paper_signs)
        self.plane_beta: PlaneModel = beta_plane(s.rod, paper_signs=s.paper_signs)
        self.lqr_alpha, self.kalman_alpha = self._design_plane(self.plane_alpha)
        self.lqr_beta, self.kalman_beta = self._design_plane(self.plane_beta)
        self._obs_alpha = PlaneObserver(self.kalman_alpha)
        self._obs_beta = PlaneObserver(self.kalman_beta)
        self._r0 = s.r0_xy_m.copy()
        self._x_d = np.zeros(2)
        self._xd_dot = np.zeros(2)
        self._u_prev = np.zeros(2)
        self._initialized = False
        self._step_index = 0
        self.non_finite_count = 0
        self.clip_count = 0
        self._kernel: Any = None
        self._kernel_layout: Any = None
        if (
            use_numba(kernels)
            and self._obs_alpha.n_measurements == self._obs_beta.n_measurements == 2
        ):
            from nullspace_balance.pendulum import kernels as compiled

            self._kernel = compiled.balance_step
            self._kernel_layout = compiled
            f = 0.0  # the real call's floats come from tolist: Python floats, float64
            warm_up(
                compiled.balance_step, self._obs_alpha._G, self._obs_beta._G, self.lqr_alpha.k,
                self.lqr_beta.k, self._obs_alpha._x, self._obs_beta._x, *([f] * 14),
                np.empty(compiled.OUT_SIZE),
            )  # fmt: skip
            pair = np.zeros(2)
            warm_up(
                compiled.balance_step_reading, self._obs_alpha._G, self._obs_beta._G,
                self.lqr_alpha.k, self.lqr_beta.k, self._obs_alpha._x, self._obs_beta._x, pair,
                pair, pair, pair, pair, pair, True, _FLANGE_ROWS, _FLANGE_POSITION, f, f,
                np.empty(compiled.OUT_SIZE), np.empty(2, dtype=bool),
            )  # fmt: skip

    def _design_plane(self, plane: PlaneModel) -> tuple[LqrDesign, KalmanDesign]:
        s = self._settings
        A_d, B_d = zoh_discretize(plane.A, plane.B, self._T)
        try:
            lqr = design_lqr(A_d, B_d, s.Q_x, s.q_u)
        except DesignError as exc:
            raise DesignError(
                f"LQR of plane {plane.angle_name} (settings.Q_x, q_u): {exc}"
            ) from exc
        G, Qn = process_noise_model(plane.A, plane.B, self._T, s.noise)
        try:
            kf = design_kalman(
                A_d, B_d, MEASUREMENT_MATRIX, Qn, measurement_noise_matrix(s.noise), G
            )
        except DesignError as exc:
            raise DesignError(
                f"Kalman of plane {plane.angle_name} (settings.noise): {exc}"
            ) from exc
        return lqr, kf

    @property
    def settings(self) -> BalanceSettings:
        """The settings the controller was designed from."""
        return self._settings

    @property
    def r0_xy_m(self) -> np.ndarray:
        """Current equilibrium position ``[r_x0, r_y0]`` [m] (copy)."""
        return self._r0.copy()

    @property
    def initialized(self) -> bool:
        """True after :meth:`reset` or the first :meth:`step`."""
        return self._initialized

    @property
    def consecutive_predict_only(self) -> int:
        """Consecutive steps without a usable measurement (worst plane)."""
        return max(
            self._obs_alpha.consecutive_predict_only, self._obs_beta.consecutive_predict_only
        )

    def reset(self, ee_xy_m: np.ndarray, tilt_alpha_beta_rad: np.ndarray | None = None) -> None:
        """Start at the measured EE position (``x_d = ee``, ``xd_dot = 0``) and tilt (0 if None).

        With a non-finite value the controller is left un-started (counted in
        ``non_finite_count``): :meth:`step` returns ``waiting`` commands until a finite measurement
        arrives and starts it.  A wrong shape raises ``DesignError``.
        """
        ee = _as_pair("ee_xy_m", ee_xy_m)
        tilt = (
            np.zeros(2)
            if tilt_alpha_beta_rad is None
            else _as_pair("tilt_alpha_beta_rad", tilt_alpha_beta_rad)
        )
        if not (np.all(np.isfinite(ee)) and np.all(np.isfinite(tilt))):
            self.non_finite_count += 1
            self._initialized = False
            self._step_index = 0
            return
        self._x_d = ee.copy()
        self._xd_dot = np.zeros(2)
        self._u_prev = np.zeros(2)
        self._obs_alpha.reset(np.array([tilt[0], 0.0, ee[1] - self._r0[1], 0.0]))
        self._obs_beta.reset(np.array([tilt[1], 0.0, ee[0] - self._r0[0], 0.0]))
        self._initialized = True
        self._step_index = 0

    def _waiting_command(self, tilt: np.ndarray, ee: np.ndarray) -> BalanceCommand:
        """Not yet initialised and the input is not finite: hold, command nothing."""
        ee_f = _finite_or(ee, self._r0)
        tilt_f = _finite_or(tilt, np.zeros(2))
        zeros = np.zeros(2)
        return BalanceCommand(
            x_d_xy_m=ee_f,
            xd_dot_xy_m_s=zeros.copy(),
            u_xy_m_s2=zeros.copy(),
            u_unclipped_xy_m_s2=zeros.copy(),
            clipped_xy=np.zeros(2, dtype=bool),
            state_alpha=np.array([tilt_f[0], 0.0, ee_f[1] - self._r0[1], 0.0]),
            state_beta=np.array([tilt_f[1], 0.0, ee_f[0] - self._r0[0], 0.0]),
            measurement_used=np.zeros(2, dtype=bool),
            step_index=-1,
            waiting=True,
        )

    def set_equilibrium(self, r0_xy_m: np.ndarray) -> None:
        """Change ``r0`` during a run; the estimates' ``r - r0`` are shifted consistently."""
        r0 = check_finite_matrix("r0_xy_m", _as_pair("r0_xy_m", r0_xy_m), (2,))
        delta = r0 - self._r0
        self._r0 = r0.copy()
        if self._initialized:
            self._obs_alpha.shift_state(np.array([0.0, 0.0, -delta[1], 0.0]))
            self._obs_beta.shift_state(np.array([0.0, 0.0, -delta[0], 0.0]))

    def step(self, tilt_alpha_beta_rad: np.ndarray, ee_xy_m: np.ndarray) -> BalanceCommand:
        """One control step from the measured tilt ``[alpha, beta]`` and EE position ``[x, y]``."""
        tilt = _as_pair("tilt_alpha_beta_rad", tilt_alpha_beta_rad)
        ee = _as_pair("ee_xy_m", ee_xy_m)
        # the two planes' scalars as Python floats: the same IEEE operations as on the arrays,
        # without numpy's per-call overhead on 2-element arrays
        tilt_a, tilt_b = tilt.tolist()
        ee_x, ee_y = ee.tolist()
        isfinite = math.isfinite
        finite = isfinite(tilt_a) and isfinite(tilt_b) and isfinite(ee_x) and isfinite(ee_y)
        if not finite:
            self.non_finite_count += 1
        if not self._initialized:
            if not finite:
                return self._waiting_command(tilt, ee)
            self.reset(ee, tilt)
        T = self._T
        r0_x, r0_y = self._r0.tolist()
        u_prev_x, u_prev_y = self._u_prev.tolist()
        if self._kernel is not None and finite:
            cmd = self._step_compiled(tilt_a, tilt_b, ee_x, ee_y, r0_x, r0_y, u_prev_x, u_prev_y)
            if cmd is not None:
                return cmd
        xa = self._obs_alpha.update_pair(tilt_a, ee_y - r0_y, u_prev_y)
        xb = self._obs_beta.update_pair(tilt_b, ee_x - r0_x, u_prev_x)
        u_raw_x = float(self.lqr_beta.k.dot(xb))
        u_raw_y = float(self.lqr_alpha.k.dot(xa))
        if not isfinite(u_raw_x):
            u_raw_x = 0.0
        if not isfinite(u_raw_y):
            u_raw_y = 0.0
        lim = self._settings.max_accel_m_s2
        u_x = min(max(u_raw_x, -lim), lim)  # np.clip on a finite value
        u_y = min(max(u_raw_y, -lim), lim)
        clipped_x = abs(u_raw_x) > lim
        clipped_y = abs(u_raw_y) > lim
        if clipped_x or clipped_y:
            self.clip_count += 1
        x_d_x, x_d_y = self._x_d.tolist()
        v_x, v_y = self._xd_dot.tolist()
        # the state and the command's arrays are distinct (a caller may modify the command's)
        x_d = [x_d_x + v_x * T + 0.5 * u_x * T * T, x_d_y + v_y * T + 0.5 * u_y * T * T]
        xd_dot = [v_x + u_x * T, v_y + u_y * T]
        u = [u_x, u_y]
        self._x_d = np.array(x_d)
        self._xd_dot = np.array(xd_dot)
        self._u_prev = np.array(u)
        cmd = BalanceCommand.of(
            x_d_xy_m=np.array(x_d),
            xd_dot_xy_m_s=np.array(xd_dot),
            u_xy_m_s2=np.array(u),
            u_unclipped_xy_m_s2=np.array([u_raw_x, u_raw_y]),
            clipped_xy=np.array([clipped_x, clipped_y]),
            state_alpha=xa,
            state_beta=xb,
            measurement_used=np.array(
                [self._obs_alpha.last_measurement_used, self._obs_beta.last_measurement_used]
            ),
            step_index=self._step_index,
        )
        self._step_index += 1
        return cmd

    def step_reading(
        self,
        reading_rad: np.ndarray,
        fresh: bool,
        last_rad: np.ndarray,
        R_rows_world_flange: np.ndarray,
        p_world_flange_m: np.ndarray,
    ) -> BalanceCommand | None:
        """`step(tilt_in_world(reading), p_world_flange_m[:2])` of a running controller in one
        compiled kernel, for a usable reading: flagged `fresh`, not bit-identical to `last_rad`
        (a hung sensor repeats its value) and finite; `R_rows_world_flange` is the flange's
        rotation (9 entries, row by row: MuJoCo's `site_xmat` row), the reading in flange axes.
        Then `last_rad` becomes the reading. None (nothing changed) when the kernels are off,
        the controller has not started, an input is not a float64 array of its shape, or the
        reading or the step is not usable: the caller then takes the general path."""
        kernel = self._kernel
        if (
            kernel is None
            or not self._initialized
            or type(reading_rad) is not np.ndarray
            or reading_rad.dtype != np.float64
            or reading_rad.shape != (2,)
            or type(fresh) is not bool
        ):
            return None
        k = self._kernel_layout
        obs_a, obs_b = self._obs_alpha, self._obs_beta
        out = np.empty(k.OUT_SIZE)
        flags = np.empty(4, dtype=bool)  # the command's clipped_xy and measurement_used
        clipped = k.balance_step_reading(
            obs_a._G, obs_b._G, self.lqr_alpha.k, self.lqr_beta.k, obs_a._x, obs_b._x, self._r0,
            self._u_prev, self._x_d, self._xd_dot, reading_rad, last_rad, fresh,
            R_rows_world_flange, p_world_flange_m, self._settings.max_accel_m_s2, self._T, out,
            flags,
        )  # fmt: skip
        if clipped < 0:
            return None
        return self._commit_compiled(out, clipped, flags[:2], flags[2:], state_written=True)

    def _commit_compiled(
        self,
        out: np.ndarray,
        clipped: int,
        clipped_xy: np.ndarray,
        measurement_used: np.ndarray,
        state_written: bool = False,
    ) -> BalanceCommand:
        """The state and the command of a compiled step from its `out` (layout in
        `pendulum.kernels`): views of that one new array (distinct entries); the state is left
        as it is when the kernel wrote it in place (`state_written`)."""
        k = self._kernel_layout
        obs_a, obs_b = self._obs_alpha, self._obs_beta
        if not state_written:
            obs_a._x = out[k.X_ALPHA : k.X_ALPHA + 4]
            obs_b._x = out[k.X_BETA : k.X_BETA + 4]
            self._x_d = out[k.X_D : k.X_D + 2]
            self._xd_dot = out[k.XD_DOT : k.XD_DOT + 2]
            self._u_prev = out[k.U : k.U + 2]
        obs_a.last_measurement_used = obs_b.last_measurement_used = True
        obs_a.consecutive_predict_only = obs_b.consecutive_predict_only = 0
        if clipped:
            self.clip_count += 1
        cmd = BalanceCommand.of(
            x_d_xy_m=out[k.CMD_X_D : k.CMD_X_D + 2],
            xd_dot_xy_m_s=out[k.CMD_XD_DOT : k.CMD_XD_DOT + 2],
            u_xy_m_s2=out[k.CMD_U : k.CMD_U + 2],
            u_unclipped_xy_m_s2=out[k.CMD_U_RAW : k.CMD_U_RAW + 2],
            clipped_xy=clipped_xy,
            state_alpha=out[k.CMD_ALPHA : k.CMD_ALPHA + 4],
            state_beta=out[k.CMD_BETA : k.CMD_BETA + 4],
            measurement_used=measurement_used,
            step_index=self._step_index,
        )
        self._step_index += 1
        return cmd

    def _step_compiled(
        self, tilt_a: float, tilt_b: float, ee_x: float, ee_y: float,
        r0_x: float, r0_y: float, u_prev_x: float, u_prev_y: float,
    ) -> BalanceCommand | None:  # fmt: skip
        """The finite step of :meth:`step` in the numba kernel (None: not finite, nothing
        changed; the numpy path decides). The state and the command are views of one new array
        (distinct entries: a caller may modify the command's)."""
        k = self._kernel_layout
        obs_a, obs_b = self._obs_alpha, self._obs_beta
        out = np.empty(k.OUT_SIZE)
        x_d_x, x_d_y = self._x_d.tolist()
        v_x, v_y = self._xd_dot.tolist()
        clipped = self._kernel(
            obs_a._G, obs_b._G, self.lqr_alpha.k, self.lqr_beta.k, obs_a._x, obs_b._x,
            tilt_a, tilt_b, ee_x, ee_y, r0_x, r0_y, u_prev_x, u_prev_y, x_d_x, x_d_y, v_x, v_y,
            self._settings.max_accel_m_s2, self._T, out,
        )  # fmt: skip
        if clipped < 0:
            return None
        return self._commit_compiled(
            out, clipped, np.array([clipped & 1 != 0, clipped & 2 != 0]), np.array([True, True])
        )
