"""The control step (`NullspaceBalanceController.step`) equals a plain reference implementation.

The reference below is written for reading, not speed, from the paper's equations: the flange pose
by MuJoCo forward kinematics at the measured q (eq. 8), the tilt rotated into world axes, per plane
a fixed-gain Kalman filter in filter form and the LQR u = k x clipped (eq. 1-4), the exact
constant-acceleration integration of x_d, the Tustin biquad of eq. 7 per axis, the IK as the QP of
eq. 14-20 built by `build_ik_problem` from the general rows (`MainTask.rows`, every subtask's
`rows`, `joint_step_bounds`) and solved by daqp on fresh copies (HARD -> SOFT -> HOLD, numpy SVD),
and the supervisor's stops and clip. It keeps its own state. The external torque estimate comes
from a second instance of the configured estimator (its equations are tested in tests/sensing).

Frames are recorded from short closed-loop runs of every iiwa scenario and replayed into a fresh
controller with every subtask active (minimum norm, height hold, joint-limit gradient, avoidance of
a tracked obstacle, a commanded elbow motion, touch; command and touch yield to the avoidance)
and into the reference: every step must agree to 1e-10.
"""

from __future__ import annotations

import contextlib
import math
from ctypes import c_int
from dataclasses import dataclass

import daqp
import mujoco
import numpy as np
import pytest

from nullspace_balance.config import Config, load_config
from nullspace_balance.controller.ik_stage import ik_solver_settings_from_config
from nullspace_balance.controller.loop import ControlStep, NullspaceBalanceController
from nullspace_balance.controller.stack import StackRequest, build_stack
from nullspace_balance.devices.base import ScriptedDevice, fresh_value
from nullspace_balance.ik.bounds import joint_step_bounds
from nullspace_balance.ik.distance import nearest_obstacle_distance
from nullspace_balance.ik.kinematics import ArmKinematics
from nullspace_balance.ik.linear import IkMode, LinearCondition
from nullspace_balance.ik.main_task import MainTask
from nullspace_balance.ik.problem import IkProblem, build_ik_problem
from nullspace_balance.ik.solve import IkSolverSettings
from nullspace_balance.ik.subtasks import SubtaskContext
from nullspace_balance.model.build import build_model
from nullspace_balance.pendulum.compensation import compensator_coefficients
from nullspace_balance.robot import SensorFrame
from nullspace_balance.sensing.external_torque import external_torque_estimator_from_config

# (scenario, seconds recorded): long enough to include its first scripted event
SCENARIOS = (
    ("stabilize", 1.0),
    ("equilibrium", 4.2),
    ("command", 1.5),
    ("touch", 3.2),
    ("avoid", 2.5),
    ("interact", 3.2),
    ("hold", 1.0),
    ("faults", 2.6),
)
ATOL = 1e-10


def _full_stack_config(kernels: str = "python") -> Config:
    return load_config(
        overrides=["interaction.joint_limit_weight=0.05", f"performance.kernels={kernels}"]
    )


def _request(config: Config, p_elbow_m: np.ndarray) -> StackRequest:
    """Every subtask: a tracked obstacle 12 cm from the elbow (inside the influence distance), a
    teach device jogging the elbow, touch."""
    obstacle = p_elbow_m + np.array([0.0, 0.12, 0.0])
    tracker = ScriptedDevice("tracker", lambda t: obstacle[None, :].copy(), period_s=0.012)
    teach = ScriptedDevice(
        "teach", lambda t: np.array([0.0, 0.02 * math.sin(2.0 * t), 0.0, 0.0, 0.0, 0.0])
    )
    return StackRequest(teach_device=teach, touch=True, tracker=tracker)


def _daqp(p: IkProblem) -> np.ndarray | None:
    n, m = p.n_joints, p.n_equality_rows
    sense = np.zeros(n + m, dtype=c_int)
    sense[n:] = 5
    bu = np.concatenate([p.ub, p.d])
    bl = np.concatenate([p.lb, p.d])
    x, _f, flag, _info = daqp.solve(np.array(p.H), np.array(p.g), np.array(p.C), bu, bl, sense)
    return np.array(x) if flag == 1 else None


def _ik_reference(
    J: np.ndarray,
    dx: np.ndarray,
    conditions: list[LinearCondition],
    lo: np.ndarray,
    hi: np.ndarray,
    s: IkSolverSettings,
) -> tuple[np.ndarray, IkMode]:
    """Equality QP; the main task into the cost if the equality is ill-conditioned or the QP
    fails; hold if that fails too (end of sec. 3)."""
    hold = np.where(lo <= hi, np.clip(0.0, lo, hi), 0.0)
    if not (np.isfinite(J).all() and np.isfinite(dx).all()) or np.isnan(lo).any():
        return hold, IkMode.HOLD
    main = LinearCondition(J, dx, s.soft_main_task_weight, "main_task")
    if np.linalg.svd(J, compute_uv=False)[-1] >= s.singular_value_threshold:
        x = _daqp(build_ik_problem(main, conditions, lo, hi, damping=s.damping))
        if x is not None:
            dq = np.clip(x, lo, hi)
            ok = np.linalg.norm(x - dq) <= s.bound_tolerance
            if ok and np.abs(J @ dq - dx).max() <= s.equality_tolerance:
                return dq, IkMode.HARD
    if (lo > hi).any():
        return hold, IkMode.HOLD
    soft = build_ik_problem(
        main, conditions, lo, hi, damping=s.soft_damping, main_task_in_cost=True
    )
    x = _daqp(soft)
    if x is None:
        return np.clip(0.0, lo, hi), IkMode.HOLD
    return np.clip(x, lo, hi), IkMode.SOFT


@dataclass
class _Plane:
    """One plane's fixed-gain Kalman filter (filter form) and LQR gain."""

    A: np.ndarray
    b: np.ndarray
    C: np.ndarray
    M: np.ndarray
    k: np.ndarray
    x: np.ndarray
    predict_only: int = 0

    def update(self, y: np.ndarray, u_prev: float) -> np.ndarray:
        x_pred = self.A @ self.x + self.b * u_prev
        if np.isfinite(y).all():
            self.x = x_pred + self.M @ (y - self.C @ x_pred)
            self.predict_only = 0
        else:
            self.x = x_pred
            self.predict_only += 1
        return self.x.copy()


class ReferenceStep:
    """The control step of `NullspaceBalanceController`, plainly (module docstring)."""

    def __init__(self, config: Config, controller: NullspaceBalanceController) -> None:
        self.config = config
        self.T = config.control.sample_time_s
        self.model = build_model(config)
        self.data = mujoco.MjData(self.model)
        self.kin = ArmKinematics(build_model(config))
        self.site = self.kin.index.flange_site
        self.qpos = self.kin.index.arm_qpos
        bal = controller.balance  # the designs (gains) only, not the runtime
        self.alpha = _Plane(
            bal.kalman_alpha.A_d, bal.kalman_alpha.B_d[:, 0], bal.kalman_alpha.C,
            bal.kalman_alpha.filter_gain, bal.lqr_alpha.k, np.zeros(4),
        )  # fmt: skip
        self.beta = _Plane(
            bal.kalman_beta.A_d, bal.kalman_beta.B_d[:, 0], bal.kalman_beta.C,
            bal.kalman_beta.filter_gain, bal.lqr_beta.k, np.zeros(4),
        )  # fmt: skip
        self.max_accel = bal.settings.max_accel_m_s2
        from nullspace_balance.controller.loop import compensator_settings_from_config

        comp = compensator_settings_from_config(config)
        self.comp = None if comp is None else compensator_coefficients(comp)[2:]
        # a second instance, as the controller builds it (estimator, offsets, rest offset)
        self.tau_ext = external_torque_estimator_from_config(config)
        self.ik_settings = ik_solver_settings_from_config(config)
        d = controller.supervisor.description
        self.description = d
        self.fall_rad = math.radians(config.control.fall_threshold_deg)
        self.reflex_nm = config.control.reflex_torque_nm
        self.max_predict_only = controller.supervisor._settings.max_predict_only_cycles
        self.max_non_finite = controller.supervisor._settings.max_non_finite_cycles

    def _fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.data.qpos[self.qpos] = q
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self.site].copy(), self.data.site_xmat[self.site].reshape(3, 3)

    @staticmethod
    def _tilt_world(tilt: np.ndarray, R: np.ndarray) -> np.ndarray:
        if not np.isfinite(tilt).all():
            return np.full(2, np.nan)
        a, b = tilt
        w = R @ np.array([math.sin(b), -math.sin(a) * math.cos(b), math.cos(a) * math.cos(b)])
        return np.array(
            [math.atan2(-w[1], w[2]), math.asin(np.clip(w[0] / np.linalg.norm(w), -1, 1))]
        )

    def reset(self, frame: SensorFrame, stack_request: StackRequest) -> None:
        self.q_cmd = np.array(frame.q_rad, dtype=float)
        p, R = self._fk(self.q_cmd)
        self.R0 = R.copy()
        self.r0 = p[:2].copy()
        tilt = self._tilt_world(frame.tilt_rad, R)
        self.alpha.x = np.array([tilt[0], 0.0, 0.0, 0.0])
        self.beta.x = np.array([tilt[1], 0.0, 0.0, 0.0])
        self.x_d, self.v_d, self.u_prev = p[:2].copy(), np.zeros(2), np.zeros(2)
        if self.comp is not None:
            b, a = self.comp
            self.z1 = (b[2] - a[2]) * self.x_d
            self.z0 = (b[1] - a[1]) * self.x_d + self.z1
        self.x_d_now = self.x_d.copy()
        self.last_tilt: np.ndarray | None = None
        self.tau_ext.reset(frame)
        self.last_good = self.q_cmd.copy()
        self.non_finite = 0
        self.stopped = False
        self.kin.update(self.q_cmd)
        self.main_task = MainTask(self.kin.flange.R_world, self.config.ik.main_task_gain, self.T)
        self.stack = build_stack(self.config, self.kin, self.description, stack_request)
        self.tracker = stack_request.tracker
        self.active: dict[str, int] = {}  # steps in which each subtask had rows

    def step(self, frame: SensorFrame) -> dict[str, np.ndarray]:
        T = self.T
        p, R = self._fk(frame.q_rad)
        tilt = np.array(frame.tilt_rad, dtype=float)
        repeated = self.last_tilt is not None and np.array_equal(tilt, self.last_tilt)
        self.last_tilt = tilt
        usable = tilt if frame.tilt_fresh and not repeated else np.full(2, np.nan)
        tilt_w = self._tilt_world(usable, R)
        ee = p[:2]
        xa = self.alpha.update(np.array([tilt_w[0], ee[1] - self.r0[1]]), self.u_prev[1])
        xb = self.beta.update(np.array([tilt_w[1], ee[0] - self.r0[0]]), self.u_prev[0])
        u = np.clip(
            np.array([self.beta.k @ xb, self.alpha.k @ xa]), -self.max_accel, self.max_accel
        )
        self.x_d = self.x_d + self.v_d * T + 0.5 * u * T * T
        self.v_d = self.v_d + u * T
        self.u_prev = u
        tau_ext = self.tau_ext.update(frame)
        x_next = self.x_d
        if self.comp is not None:  # Tustin biquad, direct form II transposed
            b, a = self.comp
            y = b[0] * x_next + self.z0
            self.z0 = b[1] * x_next - a[1] * y + self.z1
            self.z1 = b[2] * x_next - a[2] * y
            x_next = y
        x_d, xd_dot = self.x_d_now, (x_next - self.x_d_now) / T
        self.x_d_now = x_next.copy()
        # IK at the commanded configuration (eq. 12-22)
        kin = self.kin
        kin.update(self.q_cmd)
        rows = self.main_task.rows(kin, x_d, xd_dot)
        c = self.config.interaction
        obstacles = None
        if self.tracker is not None:
            positions = fresh_value(self.tracker, frame.t_s, c.device_timeout_s)
            if positions is not None:
                obstacles = tuple(
                    nearest_obstacle_distance(
                        kin, list(np.atleast_2d(positions)),
                        robot_geoms=kin.index.arm_geoms[1:], distmax_m=c.avoidance_influence_m,
                    )
                )  # fmt: skip
        ctx = SubtaskContext(frame.t_s, self.q_cmd, kin, frame, T, tau_ext, obstacles)
        conditions = [cond for cond in (s.rows(ctx) for s in self.stack) if cond is not None]
        for cond in conditions:
            self.active[cond.name] = self.active.get(cond.name, 0) + 1
        d = self.description
        lo, hi = joint_step_bounds(
            self.q_cmd, d.q_min_rad, d.q_max_rad, d.qd_max_rad_s, T,
            position_margin_rad=self.config.ik.position_margin_rad,
            velocity_scale=self.config.ik.velocity_scale,
        )  # fmt: skip
        dq, mode = _ik_reference(rows.J_main, rows.dx_main, conditions, lo, hi, self.ik_settings)
        # supervisor
        predict_only = max(self.alpha.predict_only, self.beta.predict_only)
        tilt_est = np.array([xa[0], xb[0]])
        if not self.stopped and (
            np.abs(tilt_est).max() > self.fall_rad
            or predict_only > self.max_predict_only
            or (self.reflex_nm > 0.0 and np.abs(tau_ext).max() > self.reflex_nm)
        ):
            self.stopped = True
        q = self.q_cmd + dq
        if self.stopped:
            command = self.last_good.copy()
        elif not np.isfinite(q).all():
            self.non_finite += 1
            self.stopped = self.non_finite > self.max_non_finite
            command = self.last_good.copy()
        else:
            self.non_finite = 0
            command = np.clip(q, d.q_min_rad, d.q_max_rad)
            self.last_good = command
        self.q_cmd = command.copy()
        return {
            "command": command, "dq": dq, "x_target": x_next, "x_d_uncompensated": self.x_d,
            "state_alpha": xa, "state_beta": xb, "u": u, "tau_ext": tau_ext,
            "mode": np.array(list(IkMode).index(mode)), "stopped": np.array(self.stopped),
        }  # fmt: skip


def _fast(step: ControlStep) -> dict[str, np.ndarray]:
    return {
        "command": step.command.q_target_rad, "dq": step.ik.dq_rad, "x_target": step.x_d_xy_m,
        "x_d_uncompensated": step.balance.x_d_xy_m, "state_alpha": step.balance.state_alpha,
        "state_beta": step.balance.state_beta, "u": step.balance.u_xy_m_s2,
        "tau_ext": step.tau_ext_nm, "mode": np.array(list(IkMode).index(step.ik.mode)),
        "stopped": np.array(step.stopped),
    }  # fmt: skip


_RECORDED: dict[tuple[str, float], list[SensorFrame]] = {}  # per test process: both kernel paths


def _record_frames(
    monkeypatch: pytest.MonkeyPatch, scenario: str, duration_s: float
) -> list[SensorFrame]:
    """`_recorded_frames`, once per scenario and test process (the kernel variants share them)."""
    key = (scenario, duration_s)
    if key not in _RECORDED:
        _RECORDED[key] = _recorded_frames(monkeypatch, scenario, duration_s)
    return _RECORDED[key]


def _recorded_frames(
    monkeypatch: pytest.MonkeyPatch, scenario: str, duration_s: float
) -> list[SensorFrame]:
    """The frames the first controller of a short run of `scenario` was reset with and stepped
    on; for a scenario without a controller (`hold`), what the plant's sensors read."""
    from nullspace_balance.errors import ScenarioTooShortError
    from nullspace_balance.scenarios.base import RunRequest
    from nullspace_balance.scenarios.catalogue import get_scenario
    from nullspace_balance.sim.plant import SimulatedRobot

    frames: list[SensorFrame] = []
    reads: list[SensorFrame] = []
    runs: list[int] = []
    reset, step = NullspaceBalanceController.reset, NullspaceBalanceController.step
    read = SimulatedRobot.read

    def record_reset(self, frame):  # type: ignore[no-untyped-def]
        runs.append(len(frames))
        if len(runs) == 1:
            frames.append(frame)
        return reset(self, frame)

    def record_step(self, frame):  # type: ignore[no-untyped-def]
        if len(runs) == 1:
            frames.append(frame)
        return step(self, frame)

    def record_read(self):  # type: ignore[no-untyped-def]
        frame = read(self)
        reads.append(frame)
        return frame

    monkeypatch.setattr(NullspaceBalanceController, "reset", record_reset)
    monkeypatch.setattr(NullspaceBalanceController, "step", record_step)
    monkeypatch.setattr(SimulatedRobot, "read", record_read)
    chosen = get_scenario(scenario)
    config = load_config(None, (), extra=chosen.config_defaults)
    if scenario == "faults":  # the campaign runs its cases in worker processes: one case here
        from nullspace_balance.scenarios.faults import fault_classes, run_fault_case

        run_fault_case(config, fault_classes()["torque_spike_with_touch"], 0, duration_s)
        monkeypatch.undo()
        return frames
    # its metrics want the whole script; the frames recorded so far are what we need
    with contextlib.suppress(ScenarioTooShortError):
        chosen.run(RunRequest(config=config, seed=0, duration_s=duration_s))
    monkeypatch.undo()
    return frames if frames else reads


@pytest.mark.acceptance
@pytest.mark.parametrize(("scenario", "duration_s"), SCENARIOS)
def test_step_equals_reference_on_recorded_frames(
    monkeypatch: pytest.MonkeyPatch, scenario: str, duration_s: float, kernels: str
) -> None:
    """The step on either kernel path (`[performance] kernels`) against the plain reference, whose
    external-torque estimator runs the numpy path."""
    frames = _record_frames(monkeypatch, scenario, duration_s)
    assert len(frames) > 0.9 * duration_s / 0.006
    config = _full_stack_config(kernels)
    from nullspace_balance.sim.plant import SimulatedRobot

    description = SimulatedRobot(config).description
    controller = NullspaceBalanceController(config, description)
    controller.reset(frames[0])
    kin = controller.kinematics
    kin.update(controller.q_cmd_rad)
    request = _request(config, kin.data.site_xpos[kin.index.elbow_site].copy())
    controller.install(request)
    reference = ReferenceStep(_full_stack_config("python"), controller)
    reference.reset(frames[0], request)
    for k, frame in enumerate(frames[1:]):
        fast = _fast(controller.step(frame))
        ref = reference.step(frame)
        for key, value in ref.items():
            np.testing.assert_allclose(
                fast[key], value, rtol=0, atol=ATOL, err_msg=f"{scenario} step {k}: {key}"
            )
    active = {name.split("_yielding")[0] for name in reference.active}
    expected = {"minimum_norm", "height_hold", "joint_limit_avoidance", "avoid", "command"}
    assert expected <= active, reference.active
    if scenario in ("touch", "interact"):  # the push: touch has rows beyond its deadband
        assert "touch" in active, reference.active
