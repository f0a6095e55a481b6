"""The closed loop of a balancing scenario: robot <-> controller, scripted events, log and metrics.

The loop touches the simulator only through `RobotInterface` (read, write, wait_for_next_cycle); the
ground truth (`SimulatedRobot.truth`, per step its views `truth_views`) goes to the log and the
metrics, never to the controller. The per-step signals are written into one preallocated `LogRow`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from nullspace_balance.controller.loop import ControlStep, NullspaceBalanceController
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.errors import LogFormatError, SimulationError
from nullspace_balance.ik.distance import MinimumGeomDistance
from nullspace_balance.kernels import use_numba, warm_up
from nullspace_balance.log import LogRow, TimeSeries
from nullspace_balance.realtime import paused_gc, pinned_to_cpu
from nullspace_balance.robot import RobotInterface, SensorFrame
from nullspace_balance.scenarios.base import RunRequest
from nullspace_balance.sim.plant import SimulatedRobot

SETTLE_THRESHOLD_DEG = 0.5
_MODE_CODE = {"hard": 0, "soft": 1, "hold": 2}

# Called once per control step before the sensors are read: scripted user, devices, disturbances.
EventHook = Callable[[float, SimulatedRobot, NullspaceBalanceController], None]
# Extra signals to log per step, from the plant's truth and what the controller saw and decided.
ExtraLog = Callable[
    [SimulatedRobot, NullspaceBalanceController, SensorFrame, ControlStep], dict[str, Any]
]
# The interactions of a run, given the plant (e.g. for a tracker of its mocap obstacles) and the
# frame the controller was reset with.
StackFactory = Callable[[SimulatedRobot, SensorFrame], StackRequest]


def base_stack(robot: SimulatedRobot, frame: SensorFrame) -> StackRequest:
    """The stack every scenario starts from: minimum norm, height hold, optional joint limits."""
    return StackRequest()


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """The run's time series and the controller's end state."""

    log: TimeSeries
    mode_counts: dict[str, int]
    stop_reason: str
    wall_time_s: float
    simulated_time_s: float
    simulation_error: str | None = None  # the run ended early: the physics diverged


_DEG_PER_RAD = 180.0 / math.pi  # x * this == np.degrees(x), bit for bit


def _signal_layout(n_joints: int) -> dict[str, int]:
    """The signals every closed loop logs per step, and their widths."""
    n = n_joints
    return {
        "t_s": 1,
        "tilt_true_deg": 2,
        "tilt_measured_deg": 2,
        "tilt_estimated_deg": 2,
        "p_world_flange_m": 3,
        "x_d_xy_m": 2,
        "x_d_uncompensated_xy_m": 2,
        "r0_xy_m": 2,
        "u_xy_m_s2": 2,
        "orientation_error_deg": 1,
        "height_change_m": 1,
        "q_rad": n,
        "q_cmd_rad": n,
        "ik_mode": 1,
        "step_time_us": 1,
        "p_world_elbow_m": 3,
        "tau_ext_true_nm": n,
        "stopped": 1,
    }


ExtraWriter = Callable[[SimulatedRobot, NullspaceBalanceController, SensorFrame, ControlStep], None]


@dataclass(frozen=True, eq=False)
class ExtraColumns:
    """Extra per-step signals written in place into the loop's `LogRow` (no per-step dict; the
    same columns, values and order as an `ExtraLog` returning them): their widths in column order,
    and `bind(row)`, called once with the row, returning the per-step writer (which keeps the
    row's views it writes). `distance`: (a scalar column of `layout`, the plant's
    `MinimumGeomDistance` for it, made once the stack is installed): the loop's row writer fills
    that column every step (in its compiled call where the query has a kernel), not `bind`'s."""

    layout: Mapping[str, int]
    bind: Callable[[LogRow], ExtraWriter]
    distance: tuple[str, Callable[[], MinimumGeomDistance]] | None = None


def true_distance_query(robot: SimulatedRobot, kernels: str) -> MinimumGeomDistance:
    """The plant's true arm-obstacle distance query for an `ExtraColumns.distance` column: the
    value of `true_obstacle_distance_m(robot)` (links 2..n against obstacle 0, distmax 1 m), on
    the `[performance] kernels` path."""
    ix = robot.index
    return MinimumGeomDistance(
        robot.model, robot.data, ix.arm_geoms[1:], ix.obstacle_geom, 1.0, kernels=kernels
    )


class _RowWriter:
    """The loop's per-step signals into `row` (numpy path): the truth from the plant's views (tilt
    and orientation error on floats), what the controller saw and decided."""

    def __init__(
        self,
        robot: SimulatedRobot,
        controller: NullspaceBalanceController,
        row: LogRow,
        p0: np.ndarray,
        R0: np.ndarray,
        fall_rad: float,
        distance: tuple[int, MinimumGeomDistance] | None = None,
    ) -> None:
        self.robot, self.controller, self.row = robot, controller, row
        self.distance = distance  # (row offset, query) of an `ExtraColumns.distance`
        self.R0, self.z0, self.fall_rad = R0, float(p0[2]), fall_rad
        self.views = robot.truth_views()
        # R0 @ R_world_flange.T through np.dot into a buffer: the same BLAS call as the matmul, and
        # the trace as np.trace adds the diagonal ((d0 + d1) + d2), without two temporaries per step
        self.R_flange_T, self.rot_err = self.views.R_world_flange.T, np.empty((3, 3))
        self.mode_codes: dict[object, int] = {}
        slot, offset, view = row.slot, row.offset, row.view
        self.i_t, self.i_ori, self.i_height = (
            slot("t_s"), slot("orientation_error_deg"), slot("height_change_m")
        )  # fmt: skip
        self.i_mode, self.i_step_us, self.i_stopped = (
            slot("ik_mode"), slot("step_time_us"), slot("stopped")
        )  # fmt: skip
        self.i_tilt, self.i_meas, self.i_est = (
            offset("tilt_true_deg"), offset("tilt_measured_deg"), offset("tilt_estimated_deg")
        )  # fmt: skip
        self.v_flange, self.v_q, self.v_q_cmd = (
            view("p_world_flange_m"), view("q_rad"), view("q_cmd_rad")
        )  # fmt: skip
        self.v_x_d, self.v_x_d_unc = view("x_d_xy_m"), view("x_d_uncompensated_xy_m")
        self.v_r0, self.v_u = view("r0_xy_m"), view("u_xy_m_s2")
        self.v_elbow, self.v_tau_ext = view("p_world_elbow_m"), view("tau_ext_true_nm")

    def mode_code(self, mode: object) -> int:
        """The log's code of an IK mode (looked up once per mode: Enum.name is slow)."""
        code = self.mode_codes.get(mode)
        if code is None:
            code = self.mode_codes[mode] = _MODE_CODE[mode.name.lower()]  # type: ignore[attr-defined]
        return code

    def write(self, frame: SensorFrame, step: ControlStep) -> bool:
        """Fill the row for this step (all but an `ExtraColumns`' signals); True when the rod's
        true tilt is past the fall threshold."""
        values, views, robot, deg = self.row.values, self.views, self.robot, _DEG_PER_RAD
        # = truth().tilt_rad (pendulum.tilt.tilt_from_axis on the rod's axis), on floats
        x, y, z = views.rod_axis_world.tolist()
        norm = math.sqrt(x * x + y * y + z * z)
        alpha, beta = math.atan2(-y, z), math.asin(max(-1.0, min(1.0, x / norm)))
        rot_err = self.rot_err
        np.dot(self.R0, self.R_flange_T, out=rot_err)
        trace = rot_err[0, 0] + rot_err[1, 1] + rot_err[2, 2]
        angle = math.acos(max(-1.0, min(1.0, (trace - 1.0) / 2.0)))
        bal = step.balance
        tilt_measured = frame.tilt_rad
        p_flange = views.p_world_flange_m
        i_tilt, i_meas, i_est = self.i_tilt, self.i_meas, self.i_est
        values[self.i_t] = robot.time_s
        values[i_tilt] = alpha * deg  # = np.degrees
        values[i_tilt + 1] = beta * deg
        values[i_meas] = tilt_measured[0] * deg
        values[i_meas + 1] = tilt_measured[1] * deg
        values[i_est] = bal.state_alpha[0] * deg
        values[i_est + 1] = bal.state_beta[0] * deg
        self.v_flange[:] = p_flange
        self.v_x_d[:] = step.x_d_xy_m
        self.v_x_d_unc[:] = bal.x_d_xy_m
        self.v_r0[:] = self.controller.balance.r0_xy_m
        self.v_u[:] = bal.u_xy_m_s2
        values[self.i_ori] = math.degrees(angle)
        values[self.i_height] = p_flange[2] - self.z0
        self.v_q[:] = views.q_rad
        self.v_q_cmd[:] = step.command.q_target_rad
        values[self.i_mode] = self.mode_code(step.ik.mode)
        values[self.i_step_us] = step.step_time_us
        self.v_elbow[:] = views.p_world_elbow_m
        robot.external_joint_torque_into(self.v_tau_ext)
        values[self.i_stopped] = float(step.stopped)
        if self.distance is not None:
            at, query = self.distance
            values[at] = query()
        return abs(alpha) > self.fall_rad or abs(beta) > self.fall_rad


class _CompiledRowWriter(_RowWriter):
    """`_RowWriter` with the truth signals, the scalars and the distance column (where its query
    has a kernel: `compiled_distance`) in one numba call (`loop_kernels.truth_into_row`, on the
    addresses of the plant's truth views and the row); the controller's arrays (new per step)
    copied as before: the same values."""

    def __init__(
        self, *args: Any, pack: np.ndarray, settings: np.ndarray, compiled_distance: bool
    ) -> None:
        super().__init__(*args)
        from nullspace_balance.scenarios.loop_kernels import truth_into_row

        self.kernel, self.pack, self.settings = truth_into_row, pack, settings
        self.compiled_distance = compiled_distance
        warm_up(truth_into_row, pack, 0.0, 0.0, 0.0, 0.0, 0.0)

    def write(self, frame: SensorFrame, step: ControlStep) -> bool:
        """`_RowWriter.write`'s values."""
        values, deg, i_meas, i_est = self.row.values, _DEG_PER_RAD, self.i_meas, self.i_est
        np.dot(self.R0, self.R_flange_T, out=self.rot_err)
        robot, distance = self.robot, self.distance
        distmax_m = 0.0
        if distance is not None:
            if self.compiled_distance:
                distmax_m = float(distance[1].distmax_m)
            else:
                values[distance[0]] = distance[1]()
        # floats: the one specialisation loaded at construction
        fell = self.kernel(
            self.pack, robot.data.time, float(self.mode_code(step.ik.mode)),
            float(step.step_time_us), float(step.stopped), distmax_m,
        )  # fmt: skip
        bal = step.balance
        tilt_measured = frame.tilt_rad
        values[i_meas] = tilt_measured[0] * deg
        values[i_meas + 1] = tilt_measured[1] * deg
        values[i_est] = bal.state_alpha[0] * deg
        values[i_est + 1] = bal.state_beta[0] * deg
        self.v_x_d[:] = step.x_d_xy_m
        self.v_x_d_unc[:] = bal.x_d_xy_m
        self.v_r0[:] = self.controller.balance.r0_xy_m
        self.v_u[:] = bal.u_xy_m_s2
        self.v_q_cmd[:] = step.command.q_target_rad
        robot.external_joint_torque_into(self.v_tau_ext)
        return bool(fell)


def row_writer(
    robot: SimulatedRobot,
    controller: NullspaceBalanceController,
    row: LogRow,
    kernels: str,
    p0: np.ndarray,
    R0: np.ndarray,
    fall_rad: float,
    distance: tuple[int, MinimumGeomDistance] | None = None,
) -> _RowWriter:
    """The loop's row writer: compiled (`[performance] kernels`) where the truth views allow it
    (float64, contiguous but the rod axis' column), else the numpy path; `distance`: (row
    offset, query) of an `ExtraColumns.distance`."""
    args = (robot, controller, row, p0, R0, fall_rad, distance)
    if not use_numba(kernels):
        return _RowWriter(*args)
    from nullspace_balance.scenarios import loop_kernels as k

    views = robot.truth_views()
    rod = views.rod_axis_world
    contiguous = all(
        v.flags.c_contiguous and v.dtype == np.float64
        for v in (views.p_world_flange_m, views.p_world_elbow_m, views.q_rad)
    )
    if not (contiguous and rod.dtype == np.float64 and rod.strides[0] % 8 == 0):
        return _RowWriter(*args)
    writer_settings = np.zeros(k.SETTINGS_SIZE)
    writer_settings[k.F_Z0] = float(p0[2])
    writer_settings[k.F_FALL_RAD] = fall_rad
    writer_settings[k.F_DEG_PER_RAD] = _DEG_PER_RAD
    query = None if distance is None else distance[1].kernel_arguments()
    geoms = () if query is None else query[5]
    pack = np.zeros(k.TRUTH_PACK_SIZE + len(geoms), dtype=np.int64)
    entries = {
        k.T_VALUES: row.values.ctypes.data,
        k.T_ROD: rod.ctypes.data,
        k.T_FLANGE: views.p_world_flange_m.ctypes.data,
        k.T_ELBOW: views.p_world_elbow_m.ctypes.data,
        k.T_Q: views.q_rad.ctypes.data,
        k.T_SETTINGS: writer_settings.ctypes.data,
        k.T_WIDTH: row.width,
        k.T_N: views.q_rad.size,
        k.T_I_T: row.offset("t_s"),
        k.T_I_TILT: row.offset("tilt_true_deg"),
        k.T_I_FLANGE: row.offset("p_world_flange_m"),
        k.T_I_ORI: row.offset("orientation_error_deg"),
        k.T_I_HEIGHT: row.offset("height_change_m"),
        k.T_I_Q: row.offset("q_rad"),
        k.T_I_MODE: row.offset("ik_mode"),
        k.T_I_STEP_US: row.offset("step_time_us"),
        k.T_I_ELBOW: row.offset("p_world_elbow_m"),
        k.T_I_STOPPED: row.offset("stopped"),
        k.T_ROD_STRIDE: rod.strides[0] // 8,
    }
    if distance is not None and query is not None and geoms:
        model, data, fn, fromto, other, _ = query
        entries.update({
            k.T_D_MODEL: model, k.T_D_DATA: data, k.T_D_FN: fn, k.T_D_FROMTO: fromto,
            k.T_D_OTHER: other, k.T_I_DISTANCE: distance[0], k.T_D_COUNT: len(geoms),
        })  # fmt: skip
        pack[k.T_D_GEOMS :] = geoms
    for i, value in entries.items():
        pack[i] = value
    writer = _CompiledRowWriter(
        *args, pack=pack, settings=writer_settings, compiled_distance=bool(pack[k.T_D_COUNT])
    )
    pack[k.T_ROT_ERR] = writer.rot_err.ctypes.data
    return writer


def run_closed_loop(
    request: RunRequest,
    *,
    stack: StackFactory = base_stack,
    events: EventHook | None = None,
    extra_log: ExtraLog | ExtraColumns | None = None,
    robot_wrapper: Callable[[SimulatedRobot], RobotInterface] | None = None,
) -> ClosedLoopResult:
    """Run the balancing loop for `request.duration_s` and log truth and controller signals.

    `robot_wrapper` puts something between the plant and the controller (e.g. fault injection):
    the controller talks to what it returns, the log reads the plant's truth."""
    config = request.config
    robot = SimulatedRobot(config, seed=request.seed)
    io: RobotInterface = robot if robot_wrapper is None else robot_wrapper(robot)
    controller = NullspaceBalanceController(config, robot.description)
    frame = io.read()
    controller.reset(frame)
    controller.install(stack(robot, frame))
    p0 = robot.truth().p_world_flange_m
    R0 = robot.truth().R_world_flange
    log = request.new_log()  # streamed to the run folder when run from the CLI
    n_cycles = round(request.duration_s / config.control.sample_time_s)
    fall_rad = math.radians(config.control.fall_threshold_deg)
    stop_after_fall = round(1.0 / config.control.sample_time_s)
    fallen_at: int | None = None
    # the per-step signals: one preallocated row, filled in place (no per-step dict or truth copy)
    n = robot.description.n_joints
    layout = _signal_layout(n)
    columns = extra_log if isinstance(extra_log, ExtraColumns) else None
    extra_dict: ExtraLog | None = None if isinstance(extra_log, ExtraColumns) else extra_log
    if columns is not None:
        clash = sorted(layout.keys() & columns.layout.keys())
        if clash:
            raise LogFormatError(f"extra log columns {clash} are the loop's own signals")
        layout.update(columns.layout)
    row = LogRow(layout, capacity=n_cycles)
    write_extra = None if columns is None else columns.bind(row)
    distance = None
    if columns is not None and columns.distance is not None:
        name, make_query = columns.distance
        if columns.layout.get(name) != 1:
            raise LogFormatError(f"the distance column {name!r} is not a scalar extra column")
        distance = (row.offset(name), make_query())
    writer = row_writer(
        robot, controller, row, config.performance.kernels, p0, R0, fall_rad, distance
    )
    write_row = writer.write
    wall0 = time.perf_counter()
    simulation_error: str | None = None
    video = request.video  # None: no cost in the loop but this check
    if video is not None:
        video.begin(robot)
    T = config.control.sample_time_s
    with (
        paused_gc(config.performance.pause_gc_in_loop),  # no collector pauses in the loop
        pinned_to_cpu(config.performance.loop_cpu),  # -1: not pinned
    ):
        try:
            for k in range(n_cycles):
                if events is not None:
                    events(k * T, robot, controller)
                frame = io.read()
                step = controller.step(frame)
                io.write(step.command)
                try:
                    io.wait_for_next_cycle()
                except SimulationError as exc:  # keep what was logged, say why it ended
                    simulation_error = str(exc)
                    break
                fell = write_row(frame, step)
                if write_extra is not None:
                    write_extra(robot, controller, frame, step)
                log.append_row(
                    row, None if extra_dict is None else extra_dict(robot, controller, frame, step)
                )
                if video is not None:
                    video.observe(robot, robot.truth(), T)
                if fallen_at is None and fell:
                    fallen_at = k
                if fallen_at is not None and k - fallen_at > stop_after_fall:
                    break
        finally:
            if video is not None:
                video.end(robot)
    wall = time.perf_counter() - wall0
    if simulation_error is not None and len(log) == 0:
        raise SimulationError(simulation_error)  # nothing was logged that could be kept
    return ClosedLoopResult(
        log=TimeSeries(log.arrays()),
        mode_counts=dict(controller.mode_counts),
        stop_reason=controller.supervisor.reason.value,
        wall_time_s=wall,
        simulated_time_s=float(log.arrays()["t_s"][-1]) if len(log) else 0.0,
        simulation_error=simulation_error,
    )


def settling_time_s(t_s: np.ndarray, tilt_norm_deg: np.ndarray, threshold_deg: float) -> float:
    """First time after which the tilt stays below `threshold_deg` (inf if it never does)."""
    above = np.nonzero(tilt_norm_deg >= threshold_deg)[0]
    if above.size == 0:
        return 0.0
    last = int(above[-1])
    if last == len(t_s) - 1:
        return math.inf
    return float(t_s[last + 1])


def balancing_metrics(result: ClosedLoopResult, fall_threshold_deg: float) -> dict[str, Any]:
    """The metrics every balancing scenario writes (issue "Balancing")."""
    log = result.log
    t = log["t_s"]
    tilt = log["tilt_true_deg"]
    tilt_norm = np.hypot(tilt[:, 0], tilt[:, 1])
    t_settle = settling_time_s(t, tilt_norm, SETTLE_THRESHOLD_DEG)
    after = t >= t_settle if math.isfinite(t_settle) else np.zeros_like(t, dtype=bool)
    last5 = t >= t[-1] - 5.0
    flange_xy = log["p_world_flange_m"][:, :2]
    excursion = np.linalg.norm(flange_xy - log["r0_xy_m"], axis=1)
    # the target x_d issued at step k is due at the end of that period: compare with the truth then
    pos_err = np.linalg.norm(flange_xy - log["x_d_xy_m"], axis=1)
    modes = log["ik_mode"]
    fell = bool(np.max(np.abs(tilt)) > fall_threshold_deg)

    def masked_max(values: np.ndarray, mask: np.ndarray) -> float:
        return float(np.max(values[mask])) if np.any(mask) else math.nan

    return {
        "settling_time_s": t_settle,
        "tilt_rms_deg_last_5s": float(np.sqrt(np.mean(tilt_norm[last5] ** 2))),
        "tilt_max_deg_after_settle": masked_max(tilt_norm, after),
        "tcp_max_excursion_m": float(np.max(excursion)),
        "main_task_position_error_max_mm": 1e3 * masked_max(pos_err, after),
        "main_task_orientation_error_max_deg": masked_max(log["orientation_error_deg"], after),
        "ee_height_drift_m": float(np.max(np.abs(log["height_change_m"]))),
        "fell": fell,
        "stop_reason": result.stop_reason,
        "ik_modes": {name: int(np.sum(modes == code)) for name, code in _MODE_CODE.items()},
        "control_step_us_median": float(np.median(log["step_time_us"])),
        "real_time_factor": result.simulated_time_s / result.wall_time_s,
        "simulated_time_s": result.simulated_time_s,
        **({"simulation_error": result.simulation_error} if result.simulation_error else {}),
    }
