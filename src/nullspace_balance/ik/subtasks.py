"""Nullspace subtasks (eq. 19-20): each gives one weighted linear condition A_i dq = a_i per step.

A subtask is any object with a `name` and `rows(context) -> LinearCondition | None`; `None` means
"inactive this step" (e.g. a stale device or an obstacle beyond the influence distance). The stack is
a plain list, so new interaction types are new classes, nothing else changes.

Every subtask of this module is also a `RowWriter` (the preallocated hot path of `ik.stepper`):
a fixed number of rows per stack, written in place each step. A subtask that is inactive this
step (stale device, no estimate, obstacle beyond d0, paused) writes zero rows, which add nothing
to H = W'W and g = -Ws W (the same QP as leaving them out, to the summation order's round-off).
The wrappers (`YieldToAvoidance`, `PausedWhileDeviceActive`) are RowWriters when their inner
subtask has `write_weighted_rows`. With `kernels="numba"` (`[performance] kernels`, passed by
`controller.stack.build_stack`) the touch, joint-limit and commanded-motion rows are written by
`ik.subtask_kernels` (the numpy path's operations element by element); in the native IK step
those kernels and the avoidance and wrapper arithmetic run inside `ik.kernels.interaction_rows`
(`IkStepper._plan_program`), which reads these classes' attributes each step and keeps
`YieldToAvoidance.last_factor`, `TouchYield.last_tau_ext_nm` and the low-pass state as here.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any, Protocol

import mujoco
import numpy as np

from nullspace_balance.devices.base import Device, fresh_value
from nullspace_balance.errors import IkInputError
from nullspace_balance.ik.distance import ObstacleDistance
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.linear import LinearCondition
from nullspace_balance.kernels import use_numba, warm_up
from nullspace_balance.robot import SensorFrame


@dataclass(frozen=True, eq=False)
class SubtaskContext:
    """What a subtask may look at: the IK's configuration, its kinematics, the latest sensors, and
    what the controller sensed once for the whole step (external torque, obstacle distances)."""

    t_s: float
    q_rad: np.ndarray  # the IK's (commanded) configuration the step starts from
    kin: ArmKinematics  # kinematics updated at q_rad
    frame: SensorFrame
    sample_time_s: float
    tau_ext_nm: np.ndarray | None = None  # external joint torque estimate of this step (sensing/)
    # one per tracked obstacle within the influence distance's reach, at q_rad; None: no tracker or
    # its data is stale (an unknown obstacle cannot be avoided by guessing)
    obstacles: tuple[ObstacleDistance, ...] | None = None

    @functools.cached_property
    def nearest_obstacle_m(self) -> float:
        """The smallest obstacle distance of this step (inf without tracked obstacles); computed
        once per context (the wrappers of a stack each ask)."""
        obstacles = self.obstacles
        if not obstacles:
            return float("inf")
        if len(obstacles) == 1:
            return obstacles[0].distance_m
        return min(o.distance_m for o in obstacles)


class Subtask(Protocol):
    """One behaviour for the redundant degrees of freedom."""

    @property
    def name(self) -> str:
        """Identifier in logs and the stack."""
        ...

    def reset(self) -> None:
        """Forget any state (filters, last values) before a new run."""
        ...

    def rows(self, ctx: SubtaskContext) -> LinearCondition | None:
        """The weighted condition of this step, or None when inactive."""
        ...


class RowWriter(Protocol):
    """The optional hot-path form of a subtask that is active every step with a fixed row count.

    `write_rows` writes this step's weighted rows of eq. 20, w A (k, n) and w a (k,), into
    preallocated views: the values of `rows`' condition, without allocating (`ik.stepper`).
    `rows_constant` True: the rows never change, they are written once per stack."""

    rows_constant: bool

    def row_count(self, n_joints: int) -> int:
        """k, the rows this subtask gives for n joints."""
        ...

    def write_rows(self, ctx: SubtaskContext, wA_out: np.ndarray, wa_out: np.ndarray) -> None:
        """Write w A and w a of this step."""
        ...


class WeightedRowWriter(RowWriter, Protocol):
    """A RowWriter that a wrapper can scale: `write_weighted_rows` writes weight A and weight a
    (True) or nothing (False: inactive this step, the caller zeroes the rows); the values of
    `rows` with its condition's weight replaced by `weight`. It updates any state as `rows` does
    (call one of the two per step, not both)."""

    weight: float

    def write_weighted_rows(
        self, ctx: SubtaskContext, wA_out: np.ndarray, wa_out: np.ndarray, weight: float
    ) -> bool:
        """Write weight A and weight a of this step (True) or nothing (False: inactive)."""
        ...


def _zero_rows(wA_out: np.ndarray, wa_out: np.ndarray) -> None:
    """An inactive subtask's rows: zeros (they add nothing to H and g)."""
    wA_out.fill(0.0)
    wa_out.fill(0.0)


def _identity(cache: dict[int, np.ndarray], n: int) -> np.ndarray:
    """A read-only (n, n) identity, built once per size and shared (it is never written)."""
    eye = cache.get(n)
    if eye is None:
        eye = np.eye(n)
        eye.setflags(write=False)
        cache[n] = eye
    return eye


@dataclass(frozen=True, eq=False)
class MinimumNorm:
    """A = I, a = 0 (eq. 19 with h = |dq|^2 / 2 around the current step): the pseudo-inverse
    solution of eq. 11 when alone, a small regularisation otherwise."""

    weight: float = 1.0
    name: str = "minimum_norm"
    # the condition is the same every step: validated once per joint count, then reused (its
    # arrays are read-only, so sharing it between steps is safe)
    _conditions: dict[int, LinearCondition] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def reset(self) -> None:
        """Stateless."""

    def rows(self, ctx: SubtaskContext) -> LinearCondition:
        n = ctx.q_rad.shape[0]
        condition = self._conditions.get(n)
        if condition is None:
            condition = LinearCondition(np.eye(n), np.zeros(n), self.weight, self.name)
            self._conditions[n] = condition
        return condition

    rows_constant = True

    def row_count(self, n_joints: int) -> int:
        return n_joints

    def write_rows(self, ctx: SubtaskContext, wA_out: np.ndarray, wa_out: np.ndarray) -> None:
        condition = self.rows(ctx)  # validated once, then shared
        np.multiply(condition.A, condition.weight, out=wA_out)
        np.multiply(condition.a, condition.weight, out=wa_out)


@dataclass(frozen=True, eq=False)
class HeightHold:
    """Keep the flange height near z0: eq. 21 frees z, so nullspace motion would let it drift.

    A = J_z (1 x n), a = gain (z0 - z)."""

    z0_m: float
    weight: float = 0.3
    gain: float = 0.2
    name: str = "height_hold"

    def reset(self) -> None:
        """Stateless."""

    def rows(self, ctx: SubtaskContext) -> LinearCondition:
        # the flange Jacobian and pose are computed once per kinematics update (shared with the
        # main task) and are read-only, so the z row can be handed over as a view
        J = ctx.kin.flange_jacobian()
        z = ctx.kin.flange.p_world_m[2]
        return LinearCondition.from_owned_arrays(
            J[2:3], np.array([self.gain * (self.z0_m - z)]), self.weight, self.name
        )

    rows_constant = False

    def row_count(self, n_joints: int) -> int:
        return 1

    def write_rows(self, ctx: SubtaskContext, wA_out: np.ndarray, wa_out: np.ndarray) -> None:
        w = self.weight
        np.multiply(ctx.kin.flange_jacobian()[2], w, out=wA_out[0])
        wa_out[0] = self.gain * (self.z0_m - ctx.kin.flange.p_world_m[2]) * w


@dataclass(frozen=True, eq=False)
class JointLimitAvoidance:
    """Gradient subtask of eq. 19: A = I, a = -step * dh/dq with
    h(q) = sum_i ((q_i - q_mid,i) / (q_max,i - q_min,i))^2 (quadratic distance from mid-range)."""

    q_min_rad: np.ndarray
    q_max_rad: np.ndarray
    weight: float = 0.1
    step_size: float = 1e-3
    name: str = "joint_limit_avoidance"
    kernels: str = "python"  # `[performance] kernels` of `write_rows`
    _identities: dict[int, np.ndarray] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )
    # (kernel, q_min, q_max, scalars) of the numba path, or None
    _compiled: tuple[Any, np.ndarray, np.ndarray, np.ndarray] | None = field(
        default=None, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        if use_numba(self.kernels):
            from nullspace_balance.ik.subtask_kernels import joint_limit_rows

            lo = np.array(self.q_min_rad, dtype=float)
            hi = np.array(self.q_max_rad, dtype=float)
            n = lo.shape[0]
            scalars = np.array([self.step_size, self.weight], dtype=float)
            q = np.zeros(n)
            warm_up(joint_limit_rows, q, lo, hi, scalars, np.zeros((n, n)), q)
            q.setflags(write=False)
            warm_up(joint_limit_rows, q, lo, hi, scalars, np.zeros((n, n)), np.zeros(n))
            object.__setattr__(self, "_compiled", (joint_limit_rows, lo, hi, scalars))

    def cost(self, q_rad: np.ndarray) -> float:
        """h(q) [-]."""
        span = self.q_max_rad - self.q_min_rad
        mid = 0.5 * (self.q_max_rad + self.q_min_rad)
        return float(np.sum(((q_rad - mid) / span) ** 2))

    def gradient(self, q_rad: np.ndarray) -> np.ndarray:
        """dh/dq [1/rad]."""
        span = self.q_max_rad - self.q_min_rad
        mid = 0.5 * (self.q_max_rad + self.q_min_rad)
        return 2.0 * (q_rad - mid) / span**2

    def reset(self) -> None:
        """Stateless."""

    def rows(self, ctx: SubtaskContext) -> LinearCondition:
        n = ctx.q_rad.shape[0]
        return LinearCondition.from_owned_arrays(
            _identity(self._identities, n),
            -self.step_size * self.gradient(ctx.q_rad),
            self.weight,
            self.name,
        )

    rows_constant = False

    def row_count(self, n_joints: int) -> int:
        return n_joints

    def write_rows(self, ctx: SubtaskContext, wA_out: np.ndarray, wa_out: np.ndarray) -> None:
        q = ctx.q_rad
        compiled = self._compiled
        if (
            compiled is not None
            and type(q) is np.ndarray
            and q.dtype == np.float64
            and q.shape == compiled[1].shape
        ):
            kernel, lo, hi, scalars = compiled
            kernel(q, lo, hi, scalars, wA_out, wa_out)
            return
        w = self.weight
        np.multiply(_identity(self._identities, q.shape[0]), w, out=wA_out)
        np.multiply(-self.step_size * self.gradient(q), w, out=wa_out)


@dataclass(frozen=True, eq=False)
class CommandedFrameMotion:
    """Self motion by command (eq. 23-24): a frame fixed to a joint follows a teach-device twist.

    The frame is the body frame of the chosen joint's link (link 4: the elbow). A_1 = w_1 J_m,
    a_1 = w_1 dx_m with dx_m = twist * Ta (world frame, [m/s; rad/s]). `mask` selects the rows
    (e.g. position only). A stale device commands zero motion: the frame holds still.
    """

    device: Device
    body_id: int
    weight: float
    timeout_s: float
    mask: tuple[int, ...] = (0, 1, 2)
    name: str = "command"
    kernels: str = "python"  # `[performance] kernels` of `write_rows`
    # the rows of `mask`: a slice when they are one ascending run (a view, no gather), else a list
    _rows: slice | list[int] = field(init=False, repr=False)

    # the (6, nv) buffer of mj_jacBody for the preallocated path, one per model size
    _jacobians: dict[int, np.ndarray] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    # (kernel, model, table, jac, scalars, zero twist) of the numba path per model, or absent
    _compiled: dict[int, tuple[Any, ...] | None] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        mask = list(self.mask)
        run = bool(mask) and mask == list(range(mask[0], mask[0] + len(mask)))
        object.__setattr__(self, "_rows", slice(mask[0], mask[0] + len(mask)) if run else mask)

    def _compile(self, kin: ArmKinematics) -> tuple[Any, ...] | None:
        """The numba path's arrays for `kin`'s model and data (None: the numpy path)."""
        from nullspace_balance.native import address, function_address

        fn = function_address("mj_jacBody")
        if fn is None or not all(0 <= int(r) < 6 for r in self.mask):
            return None
        from nullspace_balance.ik.subtask_kernels import command_rows

        m = kin.model
        dof = [int(i) for i in np.asarray(kin.index.arm_dof).reshape(-1)]
        rows = [int(r) for r in self.mask]
        table = np.array(
            [address(m), address(kin.data), fn, self.body_id, m.nv, len(rows), len(dof),
             *rows, *dof],
            dtype=np.int64,
        )  # fmt: skip
        jac = np.zeros(6 * m.nv)
        scalars = np.zeros(3)
        zero = np.zeros(6)
        k, n = len(rows), len(dof)
        warm_up(command_rows, table, jac, zero, scalars, np.zeros((k, n)), np.zeros(k))
        twist = np.zeros(6)
        twist.setflags(write=False)  # the devices hand out read-only samples
        warm_up(command_rows, table, jac, twist, scalars, np.zeros((k, n)), np.zeros(k))
        # the model and data are kept alive with their addresses
        return (command_rows, m, kin.data, table, jac, scalars, zero)

    def reset(self) -> None:
        """Stateless (the device keeps its own state)."""

    def rows(self, ctx: SubtaskContext) -> LinearCondition:
        rows = self._rows
        J_m = ctx.kin.body_jacobian(self.body_id)[rows]  # of a new array: owned
        twist = fresh_value(self.device, ctx.t_s, self.timeout_s)
        if twist is None:
            dx = np.zeros(len(self.mask))
        else:
            dx = np.asarray(twist, dtype=float)[rows] * ctx.sample_time_s
        return LinearCondition.from_owned_arrays(J_m, dx, self.weight, self.name)

    rows_constant = False

    def row_count(self, n_joints: int) -> int:
        return len(self.mask)

    def write_rows(self, ctx: SubtaskContext, wA_out: np.ndarray, wa_out: np.ndarray) -> None:
        self.write_weighted_rows(ctx, wA_out, wa_out, float(self.weight))

    def write_weighted_rows(
        self, ctx: SubtaskContext, wA_out: np.ndarray, wa_out: np.ndarray, weight: float
    ) -> bool:
        kin = ctx.kin
        if self.kernels != "python":
            key = id(kin.data)
            if key not in self._compiled:
                self._compiled[key] = self._compile(kin) if use_numba(self.kernels) else None
            compiled = self._compiled[key]
            if compiled is not None:
                kernel, _m, _d, table, jac, scalars, zero = compiled
                twist = fresh_value(self.device, ctx.t_s, self.timeout_s)
                scalars[0] = ctx.sample_time_s
                scalars[1] = weight
                if twist is None:
                    scalars[2] = 0.0
                    twist = zero
                else:
                    scalars[2] = 1.0
                    twist = np.asarray(twist, dtype=float)
                    if twist.shape != (6,) or not twist.flags.c_contiguous:
                        return self._write_numpy(ctx, wA_out, wa_out, weight)  # decides as before
                kernel(table, jac, twist, scalars, wA_out, wa_out)
                return True
        return self._write_numpy(ctx, wA_out, wa_out, weight)

    def _write_numpy(
        self, ctx: SubtaskContext, wA_out: np.ndarray, wa_out: np.ndarray, weight: float
    ) -> bool:
        kin = ctx.kin
        m = kin.model
        jac = self._jacobians.get(m.nv)
        if jac is None:
            jac = self._jacobians[m.nv] = np.zeros((6, m.nv))
        mujoco.mj_jacBody(m, kin.data, jac[:3], jac[3:], self.body_id)
        rows = self._rows
        # = body_jacobian(body_id)[rows] * weight (the arm's columns of the same values)
        np.multiply(jac[rows][:, kin._dof_index], weight, out=wA_out)
        twist = fresh_value(self.device, ctx.t_s, self.timeout_s)
        if twist is None:
            wa_out.fill(0.0)  # zeros * weight
        else:
            np.multiply(np.asarray(twist, dtype=float)[rows], ctx.sample_time_s, out=wa_out)
            wa_out *= weight
        return True


def deadband(values: np.ndarray, width: float) -> np.ndarray:
    """Continuous dead-band: sign(v) max(|v| - width, 0)."""
    return np.sign(values) * np.maximum(np.abs(values) - width, 0.0)


class TouchYield:
    """Self motion by touch (eq. 25): A_2 = w_2 I, a_2 = -w_2 c_i tau_ext,i.

    tau_ext = tau_sens - tau_nom = -J^T F (paper sign), so a_2 = c J^T F: the arm yields along the
    push. The estimate is the controller's (`SubtaskContext.tau_ext_nm`, from a `sensing`
    estimator updated once per step); a dead-band keeps sensor noise and the balanced rod's load
    from reading as a touch. The requested step passes a first-order low-pass (time constant
    `smoothing_s`): the yield closes a loop through the estimator, whose model errors grow with
    the arm's acceleration, and without it that loop can ring at the control rate in some poses.
    Without an estimate the subtask is inactive.
    """

    name = "touch"

    def __init__(
        self,
        gains_rad_per_nm: np.ndarray,
        deadband_nm: float,
        weight: float,
        smoothing_s: float = 0.0,
        kernels: str = "python",
    ) -> None:
        self.gains_rad_per_nm = np.asarray(gains_rad_per_nm, dtype=float)
        self.deadband_nm = deadband_nm
        self.weight = weight
        self.smoothing_s = smoothing_s
        self.last_tau_ext_nm = np.zeros_like(self.gains_rad_per_nm)
        self._a = np.zeros_like(self.gains_rad_per_nm)
        self._identities: dict[int, np.ndarray] = {}
        self._scratch: np.ndarray | None = None
        # `[performance] kernels`: `write_weighted_rows` in one numba kernel, or None
        self._kernel: Any = None
        self._scalars = np.zeros(3)  # deadband, alpha, weight of the kernel's call
        if use_numba(kernels):
            from nullspace_balance.ik.subtask_kernels import touch_rows

            g = self.gains_rad_per_nm
            n = g.shape[0]
            tau = np.zeros(n)
            for _ in range(2):  # the estimate as a writable and as a read-only array
                warm_up(touch_rows, tau, g, self._a, self._scalars, np.zeros((n, n)), self._a)
                tau = np.zeros(n)
                tau.setflags(write=False)
            self._kernel = touch_rows

    def reset(self) -> None:
        """Clear the low-passed yield and the last estimate."""
        self._a = np.zeros_like(self.gains_rad_per_nm)
        self.last_tau_ext_nm = np.zeros_like(self.gains_rad_per_nm)

    def rows(self, ctx: SubtaskContext) -> LinearCondition | None:
        if ctx.tau_ext_nm is None:
            return None
        tau_ext = ctx.tau_ext_nm
        self.last_tau_ext_nm = tau_ext
        n = ctx.q_rad.shape[0]
        target = -self.gains_rad_per_nm * deadband(tau_ext, self.deadband_nm)
        alpha = ctx.sample_time_s / (self.smoothing_s + ctx.sample_time_s)
        self._a = self._a + alpha * (target - self._a)
        return LinearCondition.from_owned_arrays(
            _identity(self._identities, n), self._a.copy(), self.weight, self.name
        )

    rows_constant = False

    def row_count(self, n_joints: int) -> int:
        return n_joints

    def write_rows(self, ctx: SubtaskContext, wA_out: np.ndarray, wa_out: np.ndarray) -> None:
        if not self.write_weighted_rows(ctx, wA_out, wa_out, float(self.weight)):
            _zero_rows(wA_out, wa_out)

    def write_weighted_rows(
        self, ctx: SubtaskContext, wA_out: np.ndarray, wa_out: np.ndarray, weight: float
    ) -> bool:
        tau_ext = ctx.tau_ext_nm
        if tau_ext is None:
            return False
        self.last_tau_ext_nm = tau_ext
        a = self._a
        kernel = self._kernel
        if (
            kernel is not None
            and type(tau_ext) is np.ndarray
            and tau_ext.dtype == np.float64
            and tau_ext.shape == a.shape
            and a.dtype == np.float64
            and a.flags.writeable
            and ctx.q_rad.shape == a.shape
        ):
            scalars = self._scalars
            scalars[0] = self.deadband_nm
            scalars[1] = ctx.sample_time_s / (self.smoothing_s + ctx.sample_time_s)
            scalars[2] = weight
            kernel(tau_ext, self.gains_rad_per_nm, a, scalars, wA_out, wa_out)
            return True
        # `rows`' operations in the same order, into a scratch buffer (bit for bit)
        buf = self._scratch
        if buf is None or buf.shape != (2, *self._a.shape):
            buf = self._scratch = np.empty((2, *self._a.shape))
        band, tmp = buf[0], buf[1]
        np.abs(tau_ext, out=band)
        band -= self.deadband_nm
        np.maximum(band, 0.0, out=band)
        np.sign(tau_ext, out=tmp)
        np.multiply(tmp, band, out=band)  # deadband(tau_ext)
        np.negative(self.gains_rad_per_nm, out=tmp)
        np.multiply(tmp, band, out=band)  # target
        alpha = ctx.sample_time_s / (self.smoothing_s + ctx.sample_time_s)
        np.subtract(band, a, out=tmp)
        tmp *= alpha
        np.add(a, tmp, out=a)  # in place: `rows` hands out copies of it
        np.multiply(_identity(self._identities, ctx.q_rad.shape[0]), weight, out=wA_out)
        np.multiply(a, weight, out=wa_out)
        return True


class CollisionAvoidance:
    """Collision avoidance by self motion (eq. 26-28), one row per obstacle closer than d0.

    V(d) = 1/2 (d - d0)^2 for d < d0; A_3 = w_3 dV/dd dd/dq, a_3 = w_3 Delta V with the desired
    change Delta V = -rate V per step. The distances and their gradients come from the step's
    context (the controller measures them once per step from the tracker); none: inactive.
    """

    name = "avoid"

    def __init__(
        self, influence_m: float, weight: float, rate: float, max_obstacles: int = 3
    ) -> None:
        self.influence_m = influence_m
        self.weight = weight
        self.rate = rate
        # the preallocated path's rows: one per obstacle the tracker may report (the model's
        # obstacle spheres; `ObstacleDistanceQuery` refuses more); zero rows for inactive ones
        self.max_obstacles = int(max_obstacles)

    def reset(self) -> None:
        """Stateless."""

    def rows(self, ctx: SubtaskContext) -> LinearCondition | None:
        if ctx.obstacles is None:
            return None
        A_rows, a_rows = [], []
        d0 = self.influence_m
        for r in ctx.obstacles:
            if r.distance_m >= d0:
                continue
            dV_dd = r.distance_m - d0
            V = 0.5 * dV_dd**2
            A_rows.append(dV_dd * r.gradient_1_per_rad)
            a_rows.append(-self.rate * V)
        if not A_rows:
            return None
        return LinearCondition.from_owned_arrays(
            np.array(A_rows), np.array(a_rows), self.weight, self.name
        )

    rows_constant = False

    def row_count(self, n_joints: int) -> int:
        return self.max_obstacles

    def write_rows(self, ctx: SubtaskContext, wA_out: np.ndarray, wa_out: np.ndarray) -> None:
        obstacles = ctx.obstacles
        if obstacles is None:
            _zero_rows(wA_out, wa_out)
            return
        if len(obstacles) > self.max_obstacles:
            raise IkInputError(
                f"CollisionAvoidance: {len(obstacles)} obstacles, rows for at most "
                f"{self.max_obstacles} (max_obstacles)"
            )
        d0 = self.influence_m
        w = float(self.weight)
        rate = self.rate
        i = 0
        for r in obstacles:
            if r.distance_m >= d0:
                continue
            dV_dd = r.distance_m - d0
            V = 0.5 * dV_dd**2
            row = wA_out[i]
            np.multiply(r.gradient_1_per_rad, dV_dd, out=row)
            row *= w
            wa_out[i] = (-rate * V) * w
            i += 1
        wA_out[i:] = 0.0
        wa_out[i:] = 0.0


class YieldToAvoidance:
    """Safety before interaction: scales a user-driven subtask (command, touch) down while an
    obstacle is inside the influence distance, so a push or a teach device cannot drive the arm
    into it. Weight factor clip((d - f d0) / ((1 - f) d0), 0, 1): 1 beyond d0, 0 at f d0 and closer
    (f = `floor`), from the nearest obstacle distance of this step's context.
    """

    def __init__(self, inner: Subtask, influence_m: float, floor: float = 0.8) -> None:
        self.inner = inner
        self.influence_m = influence_m
        self.floor = floor
        self.name = f"{inner.name}_yielding"
        self.last_factor = 1.0
        _wrap_row_writer(self, inner)

    def __getattr__(self, attribute: str) -> object:
        return _forward(self, attribute)  # e.g. TouchYield.last_tau_ext_nm

    def reset(self) -> None:
        """Reset the wrapped subtask."""
        self.inner.reset()
        self.last_factor = 1.0

    def rows(self, ctx: SubtaskContext) -> LinearCondition | None:
        condition = self.inner.rows(ctx)
        d, d0 = ctx.nearest_obstacle_m, self.influence_m
        self.last_factor = min(1.0, max(0.0, (d - self.floor * d0) / ((1.0 - self.floor) * d0)))
        if condition is None or self.last_factor == 1.0:
            return condition
        # the inner condition's arrays are read-only: shared, not copied
        return LinearCondition.from_owned_arrays(
            condition.A, condition.a, condition.weight * self.last_factor, self.name
        )

    def write_weighted_rows(
        self, ctx: SubtaskContext, wA_out: np.ndarray, wa_out: np.ndarray, weight: float
    ) -> bool:
        """The inner rows with `weight` scaled by this step's factor (see `rows`)."""
        d, d0 = ctx.nearest_obstacle_m, self.influence_m
        factor = min(1.0, max(0.0, (d - self.floor * d0) / ((1.0 - self.floor) * d0)))
        self.last_factor = factor
        if factor != 1.0:
            weight = weight * factor
        inner: WeightedRowWriter = self.inner  # type: ignore[assignment]
        return inner.write_weighted_rows(ctx, wA_out, wa_out, weight)


class PausedWhileDeviceActive:
    """Pauses a subtask while a device is in use: e.g. touch while the teach device jogs the elbow.

    Touch's A = I rows (eq. 25) hold the arm still with weight w_2 whenever nobody pushes, which
    would smother a commanded self motion (eq. 23-24); while the device's samples are fresh, the
    wrapped subtask is left out of the stack.
    """

    def __init__(self, inner: Subtask, device: Device, timeout_s: float) -> None:
        self.inner = inner
        self.device = device
        self.timeout_s = timeout_s
        self.name = f"{inner.name}_paused_by_{device.name}"
        _wrap_row_writer(self, inner)

    def __getattr__(self, attribute: str) -> object:
        return _forward(self, attribute)

    def reset(self) -> None:
        """Reset the wrapped subtask."""
        self.inner.reset()

    def rows(self, ctx: SubtaskContext) -> LinearCondition | None:
        if fresh_value(self.device, ctx.t_s, self.timeout_s) is not None:
            return None
        return self.inner.rows(ctx)

    def write_weighted_rows(
        self, ctx: SubtaskContext, wA_out: np.ndarray, wa_out: np.ndarray, weight: float
    ) -> bool:
        """Nothing while the device is fresh (paused), else the inner rows (see `rows`)."""
        if fresh_value(self.device, ctx.t_s, self.timeout_s) is not None:
            return False
        inner: WeightedRowWriter = self.inner  # type: ignore[assignment]
        return inner.write_weighted_rows(ctx, wA_out, wa_out, weight)


# the RowWriter attributes a wrapper has only when its inner subtask can be scaled: never forwarded
_ROW_WRITER_ATTRIBUTES = frozenset(("write_rows", "row_count", "rows_constant"))


def _forward(wrapper: object, attribute: str) -> object:
    """A wrapper's attribute lookup falling back to its inner subtask (not for dunders, `inner`
    itself, or the RowWriter attributes, which the wrapper sets or lacks on its own)."""
    if attribute.startswith("__") or attribute == "inner":
        raise AttributeError(attribute)
    inner = wrapper.__dict__.get("inner")
    if inner is None or attribute in _ROW_WRITER_ATTRIBUTES:
        raise AttributeError(attribute)
    return getattr(inner, attribute)


def _wrap_row_writer(wrapper: YieldToAvoidance | PausedWhileDeviceActive, inner: Subtask) -> None:
    """Make `wrapper` a RowWriter (instance attributes) when `inner` has `write_weighted_rows`."""
    if not all(
        callable(getattr(inner, a, None))
        for a in ("write_weighted_rows", "write_rows", "row_count")
    ):
        return
    scaled: WeightedRowWriter = inner  # type: ignore[assignment]
    wrapper.__dict__["rows_constant"] = False
    wrapper.__dict__["row_count"] = scaled.row_count

    def write_rows(ctx: SubtaskContext, wA_out: np.ndarray, wa_out: np.ndarray) -> None:
        if not wrapper.write_weighted_rows(ctx, wA_out, wa_out, float(scaled.weight)):
            _zero_rows(wA_out, wa_out)

    wrapper.__dict__["write_rows"] = write_rows
