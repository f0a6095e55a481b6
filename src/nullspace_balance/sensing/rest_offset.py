"""The rest offset of an external-torque estimate without an identified model (DESIGN.md 13).

A nominal model that is not the robot (link parameters off by 5-20 %, torque-sensor offsets) leaves
a residual tau_sens - tau_nom of Nm with nobody touching the arm: the iiwa at home reads 1.0 Nm on
the default realistic plant, 1.65 Nm with `plant.link_mass_error_percent = 10`, 3.9 Nm with every
link 10 % heavier, against a 1 Nm touch dead-band, and the arm "yields" to it. DLR's practice for
contact sensing: subtract the residual measured with the arm still.

`RestOffsetEstimator` wraps an `ExternalTorqueEstimator` and returns raw - offset, where the offset is
what the raw estimate reads while the arm is still (`[interaction] touch_rest_*`):

- start-up, the first `window_s` after `reset` (nobody touches the arm yet): the offset follows the
  raw estimate through a first-order low-pass of time constant `window_s` / 4, whatever the arm
  does (an arm starting from a held pose is not in the controller's equilibrium at once, and the
  rod's first balancing swing moves joints at 0.4 rad/s), and freezes at the end of the window;
- the first rest after the start-up (every |qd| < `speed_rad_s` for `window_s`): the mean raw
  estimate over that window replaces the start-up value;
- later, after `window_s` of rest: the mean raw estimate over that window, but only at a rest
  configuration at least `relearn_rad` (largest joint difference) from where the offset was last
  learned. The model error depends on the configuration (gravity torques), a touch does not move
  it: a change of the residual at the same rest configuration is a touch and is kept; a new rest
  configuration after a yield, a teach-device move or an avoidance gets its own offset.

Limits (documented, not hidden): a push during the start-up or the first rest after it, or one
that holds the arm still at a new configuration for `window_s` (e.g. against a joint limit), is
taken as rest. Between rest configurations the offset of the last one is used, so the model error's
change along a motion still shows (`interact`, joint 3 swung by 110 deg: 1.1 Nm on joint 2 until the
arm rests there, 0.07 Nm after); an identified `[nominal_model]` removes that. With every link's
mass and inertia x 0.68 (another engine's iiwa, 17.5 kg instead of 25.6 kg) `touch` read 5.5 Nm at
the yielded pose after the push and the elbow crept 0.19 m without resting: such a model needs
identification.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from nullspace_balance.errors import DesignError
from nullspace_balance.kernels import use_numba, warm_up
from nullspace_balance.robot import SensorFrame


class _Estimator(Protocol):
    @property
    def estimate_nm(self) -> np.ndarray: ...

    def reset(self, frame: SensorFrame) -> None: ...

    def update(self, frame: SensorFrame) -> np.ndarray: ...


@dataclass(frozen=True)
class RestOffsetSettings:
    """`[interaction] touch_rest_*`: when the arm counts as still and how the offset is learned."""

    window_s: float  # the start-up mean, and the rest needed before a new offset is learned
    speed_rad_s: float  # still: every joint speed below this
    relearn_rad: float  # a new offset only this far (largest joint) from the last rest pose

    def __post_init__(self) -> None:
        for name in ("window_s", "speed_rad_s", "relearn_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise DesignError(f"rest offset {name} must be finite and >= 0, got {value}")
        if self.window_s <= 0.0 or self.speed_rad_s <= 0.0:
            raise DesignError(
                f"rest offset window_s and speed_rad_s must be > 0, got {self.window_s}, "
                f"{self.speed_rad_s}"
            )


class SensorOffsetCorrection:
    """Subtracts known torque-sensor offsets (`[nominal_model] torque_offset_nm`, identified) from
    tau_sensed before the wrapped estimator sees the frame."""

    def __init__(self, inner: _Estimator, torque_offset_nm: np.ndarray) -> None:
        offset = np.asarray(torque_offset_nm, dtype=float)
        n = np.shape(inner.estimate_nm)[0]
        if offset.shape != (n,) or not np.all(np.isfinite(offset)):
            raise DesignError(f"torque_offset_nm must be {n} finite values, got {offset!r}")
        self.inner = inner
        self.torque_offset_nm = offset

    @property
    def rejected_frames(self) -> int:
        """Non-finite frames the wrapped estimator refused."""
        return int(getattr(self.inner, "rejected_frames", 0))

    @property
    def estimate_nm(self) -> np.ndarray:
        """The wrapped estimator's last tau_ext [Nm]."""
        return self.inner.estimate_nm

    def _corrected(self, frame: SensorFrame) -> SensorFrame:
        tau = np.asarray(frame.tau_sensed_nm, dtype=float) - self.torque_offset_nm
        if type(frame) is SensorFrame:  # = dataclasses.replace without the frozen __init__'s
            corrected = object.__new__(SensorFrame)  # per-field object.__setattr__
            corrected.__dict__.update(frame.__dict__, tau_sensed_nm=tau)
            return corrected
        return dataclasses.replace(frame, tau_sensed_nm=tau)

    def reset(self, frame: SensorFrame) -> None:
        """Reset the wrapped estimator on the corrected frame."""
        self.inner.reset(self._corrected(frame))

    def update(self, frame: SensorFrame) -> np.ndarray:
        """tau_ext [Nm] of the wrapped estimator on tau_sensed - torque_offset_nm."""
        return self.inner.update(self._corrected(frame))


class RestOffsetEstimator:
    """tau_ext = raw - offset (eq. 25 sign), the offset learned while the arm is still."""

    def __init__(
        self,
        inner: _Estimator,
        settings: RestOffsetSettings,
        sample_time_s: float,
        *,
        kernels: str = "python",
    ) -> None:
        if not (math.isfinite(sample_time_s) and sample_time_s > 0.0):
            raise DesignError(f"sample time must be positive, got {sample_time_s}")
        self.inner = inner
        self.settings = settings
        self._T = sample_time_s
        self._window_frames = max(1, round(settings.window_s / sample_time_s))
        # owned arrays, written in place (the compiled step holds their addresses): the offset,
        # the pose it was learned at (`_has_learned_pose`: q_learned_rad is not None), the last
        # estimate, the wrapped observer's raw estimate (fused compiled step)
        self._offset = np.zeros_like(inner.estimate_nm, dtype=float)
        self._q_learned = np.zeros_like(self._offset)
        self._has_learned_pose = False
        self._estimate = np.zeros_like(self._offset)
        self._raw = np.zeros_like(self._offset)
        self._startup_count = 0
        # the rest window: the last `_window_frames` raw estimates of a rest, oldest at row
        # head - count (mod rows); count, head, whether the start-up offset is still provisional
        # (until the first rest window replaces it) and the settings' bounds in `_state`
        # (`sensing.kernels.S_*`)
        self._ring = np.zeros((self._window_frames, self._offset.size))
        # and the offsets taken (`learned_count`)
        self._state = np.array([0.0, 0.0, 1.0, settings.speed_rad_s, settings.relearn_rad, 0.0])
        # `[performance] kernels`: the update's logic after the start-up in one numba kernel on
        # the addresses in `_pack` (`sensing.kernels.R_*`); and in the same call as the wrapped
        # observer's compiled step where it has one (`compiled_update_with_rest_offset`)
        self._kernel: Any = None
        self._fused: Any = None
        self._pack = np.zeros(0, dtype=np.int64)
        if use_numba(kernels) and self._offset.ndim == 1:
            from nullspace_balance.sensing import kernels as k

            pack = np.zeros(k.REST_PACK_SIZE, dtype=np.int64)
            pack[k.R_OFFSET] = self._offset.ctypes.data
            pack[k.R_Q_LEARNED] = self._q_learned.ctypes.data
            pack[k.R_ESTIMATE] = self._estimate.ctypes.data
            pack[k.R_RAW] = self._raw.ctypes.data
            pack[k.R_RING] = self._ring.ctypes.data
            pack[k.R_STATE] = self._state.ctypes.data
            pack[k.R_N] = self._offset.size
            pack[k.R_ROWS] = self._window_frames
            self._pack = pack
            self._kernel = k.rest_offset_step
            v = self._raw
            warm_up(k.rest_offset_step, v, v, v, pack)
            # called inside the steps only: loaded with them, and here as a kernel of its own
            warm_up(k.learn_window, self._ring, 0, v, v, v, self._state)
            fused = getattr(inner, "compiled_update_with_rest_offset", None)
            if fused is not None and getattr(inner, "_step_kernel", None) is not None:
                self._fused = fused
                warm_inner = getattr(inner, "warm_up_with_rest_offset", None)
                if warm_inner is not None:  # the inverse-dynamics estimator's fused kernel
                    warm_inner(pack)
                else:  # the momentum observer's (`sensing.kernels.momentum_rest_step`)
                    inner_pack = inner._pack  # type: ignore[attr-defined]
                    warm_up(k.momentum_rest_step, v, v, v, inner_pack, self._T, self._T, pack)

    @property
    def learned_count(self) -> int:
        """Offsets taken: the start-up one, then one per new rest pose."""
        return int(self._state[5])

    @learned_count.setter
    def learned_count(self, value: int) -> None:
        self._state[5] = float(value)

    @property
    def _provisional(self) -> bool:
        return bool(self._state[2] != 0.0)

    @_provisional.setter
    def _provisional(self, value: bool) -> None:
        self._state[2] = 1.0 if value else 0.0

    @property
    def offset_nm(self) -> np.ndarray:
        """The offset subtracted from the raw estimate [Nm] (a copy)."""
        return self._offset.copy()

    @property
    def q_learned_rad(self) -> np.ndarray | None:
        """The pose the offset was learned at (a copy; None before the first frame)."""
        return self._q_learned.copy() if self._has_learned_pose else None

    @property
    def rejected_frames(self) -> int:
        """Non-finite frames the wrapped estimator refused."""
        return int(getattr(self.inner, "rejected_frames", 0))

    @property
    def estimate_nm(self) -> np.ndarray:
        """The last tau_ext = raw - offset [Nm] (a copy)."""
        return self._estimate.copy()

    def _still(self, frame: SensorFrame) -> bool:
        qd = frame.qd_rad_s
        if type(qd) is np.ndarray and qd.dtype == np.float64 and qd.ndim == 1:
            values = qd.tolist()
            if math.isfinite(sum(values)):  # finite iff every entry is (unless it overflows)
                return max(map(abs, values), default=-math.inf) < self.settings.speed_rad_s
        if type(qd) is not np.ndarray or qd.dtype != np.float64:
            qd = np.asarray(qd, dtype=float)
        if not _all_finite(qd):
            return False
        # max |qd| of finite floats (abs and max are exact: the value of np.max(np.abs(qd)))
        return max(map(abs, qd.tolist()), default=-math.inf) < self.settings.speed_rad_s

    def _learn(self, offset_nm: np.ndarray, q_rad: np.ndarray) -> None:
        np.copyto(self._offset, offset_nm)
        self._learn_pose(q_rad)
        self.learned_count += 1

    def _learn_pose(self, q_rad: np.ndarray) -> None:
        np.copyto(self._q_learned, np.asarray(q_rad, dtype=float))
        self._has_learned_pose = True

    @property
    def starting_up(self) -> bool:
        """True during the first `window_s` after reset (the offset follows the raw estimate)."""
        return self._startup_count < self._window_frames

    def reset(self, frame: SensorFrame) -> None:
        """Reset the wrapped estimator and start the start-up mean at `frame`."""
        self.inner.reset(frame)
        self._state[0] = 0.0  # the window emptied
        self._offset[:] = 0.0
        self._has_learned_pose = False
        self._startup_count = 0
        self._provisional = True
        np.copyto(self._estimate, self._startup(self.inner.estimate_nm, frame))

    def _startup(self, raw: np.ndarray, frame: SensorFrame) -> np.ndarray:
        if _all_finite(frame.q_rad) and _all_finite(raw):
            if self._startup_count == 0:
                np.copyto(self._offset, raw)
            else:
                tau_s = self.settings.window_s / 4.0
                offset = self._offset
                np.copyto(offset, offset + (raw - offset) * (self._T / (tau_s + self._T)))
            self._startup_count += 1
            self._learn_pose(frame.q_rad)
            if not self.starting_up:
                self.learned_count += 1
        return raw - self._offset

    def update(self, frame: SensorFrame) -> np.ndarray:
        """tau_ext [Nm] (7,) = raw - offset; learns a new offset after `window_s` of rest."""
        fused = self._fused
        if (
            fused is not None
            and self._has_learned_pose
            and self._startup_count >= self._window_frames
        ):
            # the wrapped estimator's compiled step and this one's in one call
            status = fused(frame, self._pack)
            if status == 0:  # REST_DONE: raw - offset in `_estimate` (a full window learned)
                return self._estimate.copy()
            if status == 2:  # REST_GENERAL: the observer's step is done, this one's below
                return self._update_after(self._raw.copy(), frame)
        return self._update_after(self.inner.update(frame), frame)

    def _update_after(self, raw: np.ndarray, frame: SensorFrame) -> np.ndarray:
        """`update` once the wrapped estimator returned `raw`."""
        if self._startup_count < self._window_frames:  # starting_up
            np.copyto(self._estimate, self._startup(raw, frame))
            return self._estimate.copy()
        kernel = self._kernel
        q, qd = frame.q_rad, frame.qd_rad_s
        if (
            kernel is not None
            and self._has_learned_pose
            and type(raw) is np.ndarray
            and type(q) is np.ndarray
            and type(qd) is np.ndarray
            and raw.dtype == q.dtype == qd.dtype == np.float64
            and raw.ndim == q.ndim == qd.ndim == 1
        ):
            status = kernel(raw, q, qd, self._pack)
            if status == 0:  # REST_DONE: raw - offset in `_estimate` (a full window learned)
                return self._estimate.copy()
            # REST_GENERAL: below
        state = self._state
        if self._still(frame) and _all_finite(frame.q_rad):
            head = int(state[1])
            self._ring[head] = raw
            state[1] = (head + 1) % self._window_frames
            state[0] = min(int(state[0]) + 1, self._window_frames)
        elif state[0] > 0.0:
            state[0] = 0.0
        if state[0] == self._window_frames:
            q = np.asarray(frame.q_rad, dtype=float)
            if self._provisional or self._moved(q):
                self._learn(self._window_mean(), q)
                self._provisional = False
        estimate = raw - self._offset
        np.copyto(self._estimate, estimate)
        return estimate

    def _window_mean(self) -> np.ndarray:
        """The mean of the full window's raw estimates, oldest first (`np.mean(axis=0)` of the
        rows in the order they came)."""
        head = int(self._state[1])
        rows = self._ring if head == 0 else np.concatenate((self._ring[head:], self._ring[:head]))
        return np.mean(rows, axis=0)

    def _moved(self, q: np.ndarray) -> bool:
        """The (finite) pose `q` is more than `relearn_rad` (largest joint) from the last rest
        pose: `float(np.max(np.abs(q - q_learned))) > relearn_rad`, on Python floats for finite
        values (abs and max are exact)."""
        if not self._has_learned_pose:
            return True
        diff = q - self._q_learned
        if type(diff) is np.ndarray and diff.ndim == 1 and diff.size and _all_finite(diff):
            return max(map(abs, diff.tolist())) > self.settings.relearn_rad
        return float(np.max(np.abs(diff))) > self.settings.relearn_rad


def _all_finite(x: np.ndarray) -> bool:
    """np.all(np.isfinite(x)): x.x is finite iff every entry is (an overflowing sum falls back to
    the entry-wise test)."""
    return math.isfinite(np.vdot(x, x)) or bool(np.all(np.isfinite(x)))
