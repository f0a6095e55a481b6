"""The MuJoCo plant: physics at 1 kHz, joint controller, sensor models, behind `RobotInterface`.

Per physics step: `mj_step1` (positions, velocities, their sensors at time t) -> encoders with noise ->
interpolated setpoint -> computed torque -> `mj_step2` (acceleration stage and integration), so the
sensors a controller reads always belong to the state they were taken from (DESIGN.md section 7).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.errors import SimulationError
from nullspace_balance.kernels import use_numba, warm_up
from nullspace_balance.model.build import (
    ModelIndex,
    build_model,
    build_nominal_model,
    robot_spec,
    start_qpos,
)
from nullspace_balance.pendulum.tilt import rod_axis, tilt_from_axis
from nullspace_balance.robot import JointCommand, RobotDescription, SensorFrame
from nullspace_balance.sim.joint_controller import ComputedTorqueController, JointGains
from nullspace_balance.sim.model_error import (
    MotorSideTorque,
    apply_imperfections,
)
from nullspace_balance.sim.sensors import SensorNoise, TiltSensor, noisy, noisy_into


@dataclass(frozen=True, eq=False)
class PlantTruth:
    """Simulator ground truth, for logs and metrics only: never given to the controller."""

    t_s: float
    q_rad: np.ndarray
    qd_rad_s: np.ndarray
    tilt_rad: np.ndarray  # (2,) the rod's true tilt from vertical about world x, y (alpha, beta)
    tilt_flange_rad: np.ndarray  # (2,) the true hinge angles: what the flange's sensor measures
    p_world_flange_m: np.ndarray
    R_world_flange: np.ndarray
    p_world_elbow_m: np.ndarray
    tau_ext_true_nm: np.ndarray  # (n,) J^T F of the applied external forces
    tau_applied_nm: np.ndarray  # (n,) motor torques


@dataclass(frozen=True, eq=False)
class TruthViews:
    """Read-only views of the plant's ground truth, current after every `wait_for_next_cycle`
    (the per-step log reads them without copies; copy what you keep). Logs and metrics only."""

    q_rad: np.ndarray  # (n,)
    p_world_flange_m: np.ndarray  # (3,)
    R_world_flange: np.ndarray  # (3, 3)
    p_world_elbow_m: np.ndarray  # (3,)
    rod_axis_world: np.ndarray  # (3,) the rod's axis (the pendulum body's z axis) in world


def _read_only(view: np.ndarray) -> np.ndarray:
    view.flags.writeable = False
    return view


@dataclass
class _ExternalForce:
    body_id: int
    force_world_n: np.ndarray
    point_body_m: np.ndarray = field(default_factory=lambda: np.zeros(3))


class SimulatedRobot:
    """A torque-sensing redundant arm (`robot.name`) with a pendulum on its flange, in MuJoCo."""

    def __init__(self, config: Config, seed: int = 0) -> None:
        self._config = config
        self.spec = robot_spec(config)
        self.model = build_model(config, plant_rod=True)  # the rod as it is, not as designed
        self._ix = ModelIndex.of(self.model)
        self.imperfections = apply_imperfections(
            self.model, self._ix, config.plant, self.spec.armature_kg_m2
        )
        self._realistic = config.plant.realistic
        self.data = mujoco.MjData(self.model)
        # views of the warning counters (indexing d.warning each cycle costs ~70 us)
        self._warnings = [self.data.warning[i] for i in range(len(self.data.warning))]
        # views of the obstacles' mocap positions (`set_obstacle_position`: no per-call indexing)
        self._obstacle_rows = tuple(self.data.mocap_pos[int(i)] for i in self._ix.obstacle_mocaps)
        self._rng = np.random.default_rng(seed)
        self._noise = SensorNoise.from_config(config.sensors, config.sim.timestep_s)
        self._tilt_sensor = TiltSensor(self._noise, self._rng)
        nominal = build_nominal_model(  # the robot's own model: the published parameters
            config, mass_scale=1.0 + config.joint_control.mass_error_fraction, identified=False
        )
        if self._realistic:  # the drives know their motors' reflected inertia
            nominal.dof_armature[ModelIndex.of(nominal).arm_dof] = self.spec.armature_kg_m2
        self._joint_controller = ComputedTorqueController(
            nominal,
            JointGains.from_config(config.joint_control),
            self.spec.tau_max_nm,
            config.sim.timestep_s,
        )
        self._steps_per_cycle = config.physics_steps_per_control_step
        self._dt = config.sim.timestep_s
        self._description = RobotDescription(
            name=self.spec.name,
            joint_names=self.spec.joints,
            q_min_rad=self._ix.q_min_rad.copy(),
            q_max_rad=self._ix.q_max_rad.copy(),
            qd_max_rad_s=self.spec.qd_max_rad_s.copy(),
            tau_max_nm=self.spec.tau_max_nm.copy(),
            sample_time_s=config.control.sample_time_s,
        )
        self._forces: dict[str, _ExternalForce] = {}
        self._outside_any: bool | None = False  # _outside_xfrc.any() if known (compiled cycle)
        self._outside_xfrc = np.zeros((self.model.nbody, 6))
        self._wrench_buf = np.zeros((self.model.nbody, 6))  # `_external_joint_torque`'s
        self._qfrc_ext = np.zeros(self.model.nv)
        self._cycle_start_s = 0.0
        n = self.spec.n_joints
        self._n = n
        self._target_start = np.zeros(n)
        self._target_end = np.zeros(n)
        self._cycle_step = 0
        self._stage1_current = False
        self._last_tau_nm = np.zeros(n)
        self._tau_sum_nm = np.zeros(n)  # link-side torque, summed over the period
        self._tau_cmd_sum_nm = np.zeros(n)  # motor torque command, summed over the period
        self._tau_steps = 0
        # the 1 kHz loop's buffers and views, allocated once (CONTRIBUTING.md, the hot path)
        d = self.data
        self._diff = np.zeros(n)  # target_end - target_start of the current period
        self._qd_d = np.zeros(n)  # its constant velocity (zero past the period)
        self._q_d = np.zeros(n)
        # encoders and velocities: one noise draw of 2n when their sensors are adjacent (the same
        # draws as two of n: the generator's normals are sequential) and both noises are on
        enc, vel = self._ix.encoder_adr, self._ix.velocity_adr
        self._joint_noise_fused = (
            self._noise.encoder_std_rad != 0.0
            and self._noise.velocity_std_rad_s != 0.0
            and np.array_equal(vel, np.asarray(enc) + n)
        )
        self._qqd_meas = np.zeros(2 * n)
        self._q_meas = self._qqd_meas[:n]
        self._qd_meas = self._qqd_meas[n:]
        self._qqd_std = np.concatenate(
            [np.full(n, self._noise.encoder_std_rad), np.full(n, self._noise.velocity_std_rad_s)]
        )
        self._link_nm = np.zeros(n)
        # `read`: one draw of 2 + 3n normals when every joint sensor is noisy (else per sensor)
        self._read_fused = self._joint_noise_fused and self._noise.torque_std_nm != 0.0
        self._read_base = np.zeros(2 + 3 * n)  # tilt + offset, encoders, velocities, torques
        self._read_std = np.concatenate(
            [
                np.full(2, self._noise.tilt_std_rad),
                self._qqd_std,
                np.full(n, self._noise.torque_std_nm),
            ]
        )
        self._sensordata = d.sensordata
        self._encoder = _view(d.sensordata, self._ix.encoder_adr)
        self._velocity = _view(d.sensordata, self._ix.velocity_adr)
        if self._joint_noise_fused:
            self._joints = _view(d.sensordata, np.concatenate([enc, vel]))
        self._hinge_qpos = _view(d.qpos, self._ix.pendulum_qpos)
        self._ctrl = d.ctrl
        self._xfrc = d.xfrc_applied
        self._motor_side = MotorSideTorque(self.model, self._ix.arm_dof)
        self._xfrc_dirty = True  # whether xfrc_applied may differ from _outside_xfrc
        # `true_obstacle_distance_m`: the link geoms (links 2..n) as ints, a fromto buffer
        self._distance_geoms = [int(g) for g in self._ix.arm_geoms[1:]]
        self._obstacle_geom = int(self._ix.obstacle_geom)
        self._fromto = np.zeros(6)
        # `[performance] kernels`: the compiled 1 kHz loop (sim/kernels.py), or None
        self._kernel_state: _KernelState | None = None
        self._native: _NativeCycle | None = None  # the whole cycle in one kernel (built by reset)
        self._native_ok = False
        if use_numba(config.performance.kernels):
            self._kernel_state = _KernelState.of(self)
            self._native_ok = self._kernel_state is not None and _NativeCycle.possible(self)
        self.reset()
        if self._kernel_state is not None:
            self._warm_up_kernels(self._kernel_state)

    # --- RobotInterface -------------------------------------------------------------------
    @property
    def description(self) -> RobotDescription:
        """Limits and sample time of this robot."""
        return self._description

    def read(self) -> SensorFrame:
        """Encoders, velocities, link-side torques and a fresh inclination sample, with noise."""
        if self._read_fused:
            return self._read_fused_draw()
        d = self.data
        ix = self._ix
        tilt = self._tilt_sensor.sample()
        tau_sensed = self._period_mean_tau_nm()
        tau_commanded = self._period_mean_command_nm()
        if self._realistic:
            tau_sensed = tau_sensed + self.imperfections.torque_offset_nm
        return SensorFrame(
            t_s=float(d.time),
            q_rad=noisy(d.sensordata[ix.encoder_adr], self._noise.encoder_std_rad, self._rng),
            qd_rad_s=noisy(
                d.sensordata[ix.velocity_adr], self._noise.velocity_std_rad_s, self._rng
            ),
            tau_sensed_nm=noisy(tau_sensed, self._noise.torque_std_nm, self._rng),
            tilt_rad=tilt,
            tilt_fresh=True,
            tau_commanded_nm=tau_commanded,
        )

    def _read_fused_draw(self) -> SensorFrame:
        """`read` with one noise draw of 2 + 3n (tilt, encoders, velocities, torques: the same
        draws in the same order, the generator's normals are sequential) into one fresh array,
        whose views are the frame's arrays; the same operations on the same values (in
        `kernels.read_frame` with the compiled cycle)."""
        n = self._n
        nc = self._native
        if nc is not None:
            z = self._rng.standard_normal(2 + 3 * n)
            tau_commanded = np.empty(n)
            nc.state[nc.tau_steps_index] = self._tau_steps
            nc.read_frame(nc.pack, nc.state, z, tau_commanded)
            return self._fused_frame(z, tau_commanded)
        base = self._read_base
        np.add(self._tilt_sensor.delayed_true_rad(), self._noise.tilt_offset_rad, out=base[:2])
        np.copyto(base[2 : 2 + 2 * n], self._joints)
        steps = self._tau_steps
        tau = base[2 + 2 * n :]
        if steps == 0:
            np.copyto(tau, self._last_tau_nm)
            tau_commanded = self._last_tau_nm.copy()
        else:
            np.divide(self._tau_sum_nm, steps, out=tau)
            tau_commanded = self._tau_cmd_sum_nm / steps
        if self._realistic:
            np.add(tau, self.imperfections.torque_offset_nm, out=tau)
        z = self._rng.standard_normal(2 + 3 * n)
        np.multiply(z, self._read_std, out=z)
        np.add(base, z, out=z)
        return self._fused_frame(z, tau_commanded)

    def _fused_frame(self, z: np.ndarray, tau_commanded: np.ndarray) -> SensorFrame:
        """The frame of a fused read: [tilt (2), q, qd, tau_sensed] views of `z`; = SensorFrame(...)
        without the frozen dataclass's per-field object.__setattr__."""
        n = self._n
        frame = object.__new__(SensorFrame)
        frame.__dict__.update(
            t_s=float(self.data.time),
            q_rad=z[2 : 2 + n],
            qd_rad_s=z[2 + n : 2 + 2 * n],
            tau_sensed_nm=z[2 + 2 * n :],
            tilt_rad=z[:2],
            tilt_fresh=True,
            tau_commanded_nm=tau_commanded,
        )
        return frame

    def write(self, command: JointCommand) -> None:
        """Interpolate linearly from the current target to `command` over the next period."""
        q = command.q_target_rad
        if type(q) is not np.ndarray or q.dtype != np.float64:
            q = np.asarray(q, dtype=float)
        start, end = self._target_end, self._target_start
        nc = self._native
        if nc is not None and q.shape == (self._n,):  # kernels.write_target: the same arithmetic
            if not nc.write_target(nc.pack, q, start, end):
                raise SimulationError(f"joint command must be {self._n} finite values, got {q!r}")
            self._target_start, self._target_end = start, end
            self._cycle_step = 0
            return
        if q.shape != (self._n,) or not _all_finite(q):
            raise SimulationError(f"joint command must be {self._n} finite values, got {q!r}")
        # the old start's buffer becomes the new end (the two are distinct arrays)
        np.copyto(end, q)
        self._target_start, self._target_end = start, end
        self._cycle_step = 0
        self._period_changed()

    def wait_for_next_cycle(self) -> None:
        """Advance the physics by one control period."""
        native = self._native
        if native is not None and (native.wrenches or not self._forces):
            self._xfrc_dirty = False  # the kernel sets xfrc_applied = _outside_xfrc at its start
            self._cycle_start_s = float(self.data.time)
            self._physics_cycle_native(native, self._steps_per_cycle)
            return  # xfrc_applied holds the outside wrench again, stage 1 ran, state checked
        self._outside_any = None
        self._tau_sum_nm[:] = 0.0
        self._tau_cmd_sum_nm[:] = 0.0
        self._tau_steps = 0
        self._outside_xfrc[:] = self.data.xfrc_applied  # e.g. a viewer's mouse push, kept as is
        self._xfrc_dirty = False  # xfrc_applied = _outside_xfrc now
        self._cycle_start_s = float(self.data.time)
        if self._kernel_state is not None:
            self._physics_steps_compiled(self._kernel_state, self._steps_per_cycle)
        else:
            for _ in range(self._steps_per_cycle):
                self._physics_step()
        self.data.xfrc_applied[:] = self._outside_xfrc  # scripted forces are re-added each step
        mujoco.mj_step1(self.model, self.data)
        self._stage1_current = True
        self._check_state()

    # --- simulator-only API (scenarios, tests, viewer) ------------------------------------
    def reset(self, qpos: np.ndarray | None = None) -> None:
        """The start configuration (`robot.initial_q_rad`, else home; or `qpos`), zero velocity,
        targets at the current joint positions."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self._outside_xfrc[:] = 0.0
        self._outside_any = False
        if qpos is None:
            d.qpos[:] = start_qpos(self._config, m)
            self._start_rod_from_vertical()
        else:
            d.qpos[:] = qpos
        mujoco.mj_forward(m, d)
        self._target_start = d.qpos[self._ix.arm_qpos].copy()
        self._target_end = self._target_start.copy()
        self._cycle_step = 0
        self._period_changed()
        self._joint_controller.reset()
        self._last_tau_nm = self._hold_torque()
        self._tau_sum_nm[:] = 0.0
        self._tau_cmd_sum_nm[:] = 0.0
        self._tau_steps = 0
        d.ctrl[:] = self._last_tau_nm
        self._tilt_sensor = TiltSensor(self._noise, self._rng)
        self._tilt_sensor.record(d.qpos[self._ix.pendulum_qpos])
        mujoco.mj_step1(m, d)
        self._stage1_current = True
        if self._native_ok:  # the addresses of this reset's arrays (_last_tau_nm, the sensor's)
            self._native = _NativeCycle.of(self)

    def _start_rod_from_vertical(self) -> None:
        """Set the hinge angles so that the rod starts at the configured tilt from *vertical*
        (`pendulum.initial_*_deg`, world axes), whatever the flange's orientation."""
        m, d, ix = self.model, self.data, self._ix
        tilt_world = d.qpos[ix.pendulum_qpos].copy()  # the keyframe holds the configured angles
        mujoco.mj_kinematics(m, d)
        R_world_mount = d.xmat[m.body_parentid[ix.pendulum_body]].reshape(3, 3)
        d.qpos[ix.pendulum_qpos] = tilt_from_axis(R_world_mount.T @ rod_axis(tilt_world))

    def advance_physics(self, steps: int) -> None:
        """Advance `steps` physics steps holding the current interpolation (test instrumentation)."""
        self._xfrc_dirty = True  # xfrc_applied may differ from _outside_xfrc: write it
        for _ in range(steps):
            self._physics_step()
        mujoco.mj_step1(self.model, self.data)
        self._stage1_current = True
        self._check_state()

    def set_joint_setpoint(self, q_d_rad: np.ndarray) -> None:
        """Jump the setpoint (no interpolation): for step-response measurements."""
        self._target_start = np.array(q_d_rad, dtype=float)
        self._target_end = self._target_start.copy()
        self._cycle_step = self._steps_per_cycle
        self._period_changed()

    def apply_force(
        self, key: str, body: str, force_world_n: np.ndarray, point_body_m: np.ndarray | None = None
    ) -> None:
        """Apply (or replace) a constant external force at a point of a body; zero force removes it."""
        f = np.asarray(force_world_n, dtype=float)
        if not np.any(f):
            self._forces.pop(key, None)
            return
        point = np.zeros(3) if point_body_m is None else np.asarray(point_body_m, dtype=float)
        self._forces[key] = _ExternalForce(self.model.body(body).id, f, point)

    def set_obstacle_position(self, p_world_m: np.ndarray, which: int = 0) -> None:
        """Move mocap obstacle `which` (0-2); a position tracker would report this pose."""
        self._obstacle_rows[which][:] = p_world_m  # = data.mocap_pos[obstacle_mocaps[which]]

    def truth_views(self) -> TruthViews:
        """Views of the state `truth` copies (the same values, no copies)."""
        d, ix = self.data, self._ix
        return TruthViews(
            q_rad=_read_only(_view(d.qpos, ix.arm_qpos)),
            p_world_flange_m=_read_only(d.site_xpos[ix.flange_site]),
            R_world_flange=_read_only(d.site_xmat[ix.flange_site].reshape(3, 3)),
            p_world_elbow_m=_read_only(d.site_xpos[ix.elbow_site]),
            rod_axis_world=_read_only(d.xmat[ix.pendulum_body].reshape(3, 3)[:, 2]),
        )

    @property
    def time_s(self) -> float:
        """The simulated time (`truth().t_s`)."""
        return float(self.data.time)

    def external_joint_torque_into(self, out: np.ndarray) -> np.ndarray:
        """`truth().tau_ext_true_nm` written into `out` (n,); returns `out`. With the compiled
        cycle (whose wrenches equal numpy's here) in one kernel call (`kernels.external_joint_
        torque`: the same operations, mj_applyFT called directly) into a float64 `out`."""
        if not self._forces and not self._outside_nonzero():
            out[:] = 0.0
            return out
        nc = self._native
        if (
            nc is not None
            and nc.wrenches
            and type(out) is np.ndarray
            and out.dtype == np.float64
            and out.shape == (self._n,)
            and out.flags.c_contiguous
            and out.flags.writeable
        ):
            nc.external_torque(nc.torque_pack, self._forces_array(nc), out)
            return out
        out[:] = self._external_joint_torque()
        return out

    def _forces_array(self, nc: _NativeCycle) -> np.ndarray:
        """The scripted forces for the kernels, (k, 7) rows [body, force (3), point in body
        (3)] in `_forces`' order, of their current values (a caller may have changed them in
        place)."""
        if not self._forces:
            return nc.no_forces
        return np.array(
            [[f.body_id, *f.force_world_n, *f.point_body_m] for f in self._forces.values()]
        )

    def truth(self) -> PlantTruth:
        """Ground truth of the current state (logging and metrics only)."""
        d, ix = self.data, self._ix
        return PlantTruth(
            t_s=float(d.time),
            q_rad=d.qpos[ix.arm_qpos].copy(),
            qd_rad_s=d.qvel[ix.arm_dof].copy(),
            tilt_rad=tilt_from_axis(d.xmat[ix.pendulum_body].reshape(3, 3)[:, 2]),
            tilt_flange_rad=d.qpos[ix.pendulum_qpos].copy(),
            p_world_flange_m=d.site_xpos[ix.flange_site].copy(),
            R_world_flange=d.site_xmat[ix.flange_site].reshape(3, 3).copy(),
            p_world_elbow_m=d.site_xpos[ix.elbow_site].copy(),
            tau_ext_true_nm=self._external_joint_torque(),
            tau_applied_nm=self._last_tau_nm.copy(),
        )

    def true_obstacle_distance_m(self) -> float:
        """Signed distance between the arm's link geoms (links 2..n) and obstacle 0 (ground
        truth; `mj_geomDistance` per link with distmax 1 m, the least of them)."""
        m, d = self.model, self.data
        obstacle = self._obstacle_geom
        fromto = self._fromto
        geom_distance = mujoco.mj_geomDistance
        return min([geom_distance(m, d, g, obstacle, 1.0, fromto) for g in self._distance_geoms])

    @property
    def rod_length_m(self) -> float:
        """The simulated rod's length (the design's, unless `[plant]` says otherwise)."""
        return self._config.plant.rod_length_m(self._config.pendulum.length_m)

    @property
    def config(self) -> Config:
        """The configuration this plant was built from."""
        return self._config

    @property
    def index(self) -> ModelIndex:
        """Addresses of the named model elements."""
        return self._ix

    # --- internals ------------------------------------------------------------------------
    def _period_mean_tau_nm(self) -> np.ndarray:
        """The torque sensors' reading: the link-side torque averaged over the last control period
        (the sensor electronics' anti-aliasing; one raw 1 kHz sample would alias the joint loop's
        intra-period ripple into the 6 ms readings)."""
        if self._tau_steps == 0:
            return self._last_tau_nm.copy()
        return self._tau_sum_nm / self._tau_steps

    def _period_mean_command_nm(self) -> np.ndarray:
        """The drive's motor torque command averaged over the last control period."""
        if self._tau_steps == 0:
            return self._last_tau_nm.copy()
        return self._tau_cmd_sum_nm / self._tau_steps

    def _hold_torque(self) -> np.ndarray:
        q = self.data.qpos[self._ix.arm_qpos]
        zero = np.zeros(self._n)
        return self._joint_controller.torque(q, zero, q, zero)

    def _period_changed(self) -> None:
        """The interpolation of the period from `_target_start` to `_target_end` (eq. of
        `_setpoint`): its difference and constant velocity, computed once per period."""
        np.subtract(self._target_end, self._target_start, out=self._diff)
        np.divide(self._diff, self._steps_per_cycle * self._dt, out=self._qd_d)

    def _setpoint(self) -> tuple[np.ndarray, np.ndarray]:
        """q_d = start + s (end - start), s = min(step, N) / N, and qd_d = (end - start) / (N dt)
        (zero past the period), written into preallocated arrays."""
        s = min(self._cycle_step, self._steps_per_cycle) / self._steps_per_cycle
        q_d = np.multiply(self._diff, s, out=self._q_d)
        np.add(self._target_start, q_d, out=q_d)
        if self._cycle_step > self._steps_per_cycle:  # past the period: hold the target
            self._qd_d[:] = 0.0
        return q_d, self._qd_d

    def _physics_step(self) -> None:
        if self._kernel_state is not None:
            self._physics_step_compiled(self._kernel_state)
            return
        m, d = self.model, self.data
        if not self._stage1_current:
            mujoco.mj_step1(m, d)
        self._stage1_current = False
        noise, rng = self._noise, self._rng
        q_meas, qd_meas = self._q_meas, self._qd_meas
        if self._joint_noise_fused:  # = the two noisy_into below, in one draw
            z = rng.standard_normal(out=self._qqd_meas)
            np.multiply(z, self._qqd_std, out=z)
            np.add(self._joints, z, out=z)
        else:
            noisy_into(q_meas, self._encoder, noise.encoder_std_rad, rng)
            noisy_into(qd_meas, self._velocity, noise.velocity_std_rad_s, rng)
        self._cycle_step += 1
        q_d, qd_d = self._setpoint()
        tau = self._joint_controller.torque(q_meas, qd_meas, q_d, qd_d, out=self._last_tau_nm)
        self._ctrl[:] = tau
        self._tau_cmd_sum_nm += tau
        self._tau_steps += 1
        self._apply_external_forces()
        mujoco.mj_step2(m, d)
        if self._realistic:  # the link-side sensor sits after the gearbox and the motor
            link = np.add(tau, self._motor_side(d), out=self._link_nm)
            self._tau_sum_nm += link
        else:
            self._tau_sum_nm += tau
        self._tilt_sensor.record(self._hinge_qpos)

    def _warm_up_kernels(self, k: _KernelState) -> None:
        """Load the kernels for the arguments `_physics_step_compiled` and
        `_physics_cycle_native` pass (not run)."""
        nc = self._native
        if nc is not None:
            warm_up(nc.kernel, nc.pack, nc.state, self._target_start, nc.noise, nc.no_forces)
            n = self._n
            warm_up(nc.read_frame, nc.pack, nc.state, np.zeros(2 + 3 * n), np.zeros(n))
            frozen = np.zeros(n)
            frozen.flags.writeable = False  # commands may hand out read-only arrays
            for q in (np.zeros(n), frozen):
                warm_up(nc.write_target, nc.pack, q, np.zeros(n), np.zeros(n))
            if nc.wrenches:
                forces = np.zeros((1, 7))
                warm_up(nc.external_torque, nc.torque_pack, forces, np.zeros(n))
        warm_up(
            k.setpoint_and_acceleration,
            self._qqd_meas, self._qqd_std, k.joints, self._joint_noise_fused, self._cycle_step,
            self._steps_per_cycle, self._target_start, self._diff, self._q_d, self._qd_d,
            self._q_meas, self._qd_meas, k.gains, k.velocity_feedforward, k.integral,
            k.qpos_arm, k.qvel_arm, k.qacc, k.dof0,
        )  # fmt: skip
        warm_up(k.clip_and_sum, k.qfrc_inverse_arm, k.tau_max, self._last_tau_nm, self._ctrl,
                self._tau_cmd_sum_nm)  # fmt: skip
        if self._realistic and k.motor_fast:
            warm_up(
                k.link_sum, self._last_tau_nm, k.armature, k.qacc_plant, k.damper, k.no_friction,
                self._link_nm, self._tau_sum_nm,
            )  # fmt: skip

    def _physics_cycle_native(self, nc: _NativeCycle, count: int) -> None:
        """`wait_for_next_cycle`'s period: the start (sums zeroed, the outside wrench taken),
        `count` physics steps, the closing mj_step1 and `_check_state` in one kernel call
        (`kernels.physics_cycle`): the same operations as the numpy path's, the cycle's encoder /
        velocity normals drawn at once beforehand (the same numbers as the per-step draws: the
        generator's normals are sequential)."""
        state = nc.state
        state[:] = (self._cycle_step, self._stage1_current, 0, 0, count, 1, 1, 0)
        noise = nc.noise[:count]
        if nc.noise_width:
            self._rng.standard_normal(out=noise)
        forces = self._forces_array(nc)
        if self._forces:
            self._xfrc_dirty = True  # as `_apply_external_forces` leaves it
        kernel, pack, start = nc.kernel, nc.pack, self._target_start
        status = kernel(pack, state, start, noise, forces)
        while status == nc.motor_side:  # this step's friction rows are not the usual block
            link = np.add(self._last_tau_nm, self._motor_side(self.data), out=self._link_nm)
            self._tau_sum_nm += link
            self._tilt_sensor.record(self._hinge_qpos)
            state[nc.step_index] += 1
            status = kernel(pack, state, start, noise, forces)
        self._cycle_step, stage1, self._tau_steps = state[:3].tolist()
        self._stage1_current = bool(stage1)
        self._outside_any = bool(state[nc.outside_any_index])
        if status != nc.done:
            self._check_state()  # raises
            raise SimulationError(f"plant: the compiled cycle failed ({status})")

    def _physics_step_compiled(self, k: _KernelState) -> None:
        """`_physics_step` with its arithmetic in three numba kernels (the same operations)."""
        self._physics_steps_compiled(k, 1)

    def _physics_steps_compiled(self, k: _KernelState, count: int) -> None:
        """`count` times `_physics_step_compiled`, the buffers and kernels looked up once."""
        m, d = self.model, self.data
        fused = self._joint_noise_fused
        rng, noise = self._rng, self._noise
        qqd_meas, qqd_std = self._qqd_meas, self._qqd_std
        q_meas, qd_meas = self._q_meas, self._qd_meas
        steps_per_cycle = self._steps_per_cycle
        target_start, diff = self._target_start, self._diff
        q_d, qd_d, ctrl, link_nm = self._q_d, self._qd_d, self._ctrl, self._link_nm
        tau, tau_cmd_sum, tau_sum = self._last_tau_nm, self._tau_cmd_sum_nm, self._tau_sum_nm
        setpoint_and_acceleration, clip_and_sum, link_sum = (
            k.setpoint_and_acceleration, k.clip_and_sum, k.link_sum
        )  # fmt: skip
        realistic, motor_fast, friction_rows = self._realistic, k.motor_fast, k.friction_rows
        record, hinge_qpos = self._tilt_sensor.record, self._hinge_qpos
        mj_step1, mj_step2, mj_inverse = mujoco.mj_step1, mujoco.mj_step2, mujoco.mj_inverse
        for _ in range(count):
            if not self._stage1_current:
                mj_step1(m, d)
            self._stage1_current = False
            if fused:
                rng.standard_normal(out=qqd_meas)
            else:
                noisy_into(q_meas, self._encoder, noise.encoder_std_rad, rng)
                noisy_into(qd_meas, self._velocity, noise.velocity_std_rad_s, rng)
            self._cycle_step += 1
            setpoint_and_acceleration(
                qqd_meas, qqd_std, k.joints, fused, self._cycle_step, steps_per_cycle,
                target_start, diff, q_d, qd_d, q_meas, qd_meas, k.gains, k.velocity_feedforward,
                k.integral, k.qpos_arm, k.qvel_arm, k.qacc, k.dof0,
            )  # fmt: skip
            mj_inverse(k.model, k.data)
            clip_and_sum(k.qfrc_inverse_arm, k.tau_max, tau, ctrl, tau_cmd_sum)
            self._tau_steps += 1
            self._apply_external_forces()
            mj_step2(m, d)
            if realistic:  # the link-side sensor sits after the gearbox and the motor
                nf = int(d.nf)
                if motor_fast and (nf == friction_rows):
                    ne = int(d.ne)
                    friction = d.efc_force[ne : ne + nf] if nf else k.no_friction
                    link_sum(tau, k.armature, k.qacc_plant, k.damper, friction, link_nm, tau_sum)
                else:
                    link = np.add(tau, self._motor_side(d), out=link_nm)
                    tau_sum += link
            else:
                tau_sum += tau
            record(hinge_qpos)

    def _total_wrenches(self, out: np.ndarray | None = None) -> np.ndarray:
        """(nbody, 6) body wrenches at the COMs: what came from outside (a viewer's mouse push)
        plus the scripted forces of `apply_force` at their current points (into `out` if given;
        the moment r x f on floats: np.cross's operations)."""
        d = self.data
        if out is None:
            total = self._outside_xfrc.copy()
        else:
            total = out
            np.copyto(total, self._outside_xfrc)
        xmat, xpos, xipos = d.xmat, d.xpos, d.xipos
        for f in self._forces.values():
            b = f.body_id
            p_world = xpos[b] + xmat[b].reshape(3, 3) @ f.point_body_m
            r0, r1, r2 = (p_world - xipos[b]).tolist()
            f0, f1, f2 = f.force_world_n.tolist()
            row = total[b]
            row[0] += f0
            row[1] += f1
            row[2] += f2
            row[3] += r1 * f2 - r2 * f1
            row[4] += r2 * f0 - r0 * f2
            row[5] += r0 * f1 - r1 * f0
        return total

    def _apply_external_forces(self) -> None:
        """xfrc_applied = `_total_wrenches()`. Without scripted forces that is the outside
        wrench, which xfrc_applied already holds unless a scripted force was written since it was
        last set (`_xfrc_dirty`): MuJoCo never writes xfrc_applied itself."""
        if self._forces:
            self._total_wrenches(out=self._xfrc)
            self._xfrc_dirty = True
        elif self._xfrc_dirty:
            self._xfrc[:] = self._outside_xfrc
            self._xfrc_dirty = False

    def _external_joint_torque(self) -> np.ndarray:
        """J^T of every applied wrench (mj_applyFT at each body's COM), on the arm's joints
        (a new array; the wrenches and qfrc in buffers allocated once)."""
        d = self.data
        qfrc = self._qfrc_ext
        qfrc[:] = 0.0
        if not self._forces and not self._outside_nonzero():
            return qfrc[self._ix.arm_dof]  # no wrench: what the loop below would return
        wrenches = self._total_wrenches(out=self._wrench_buf)
        for body in np.nonzero(np.any(wrenches != 0.0, axis=1))[0]:
            b = int(body)
            mujoco.mj_applyFT(self.model, d, wrenches[b, :3], wrenches[b, 3:], d.xipos[b], b, qfrc)
        return qfrc[self._ix.arm_dof]

    def _outside_nonzero(self) -> bool:
        """`_outside_xfrc.any()` (known after a compiled cycle or a reset, else computed)."""
        known = self._outside_any
        return bool(self._outside_xfrc.any()) if known is None else known

    def _check_state(self) -> None:
        d = self.data
        bad = [w for w in ("qpos", "qvel", "qacc") if not _all_finite(getattr(d, w))]
        warnings = [i for i, w in enumerate(self._warnings) if w.number > 0]
        if bad or warnings:
            names_ = [mujoco.mjtWarning(i).name for i in warnings]
            raise SimulationError(
                f"simulation diverged in the control period from t = {self._cycle_start_s:.3f} s "
                f"(non-finite: {bad}, MuJoCo warnings: {names_}); the physics step or the joint "
                "gains are likely too large (sim.timestep_s, joint_control.bandwidth_hz)"
            )


@dataclass(frozen=True, eq=False)
class _KernelState:
    """The compiled kernels of the 1 kHz loop and the views they work on (`[performance]`)."""

    setpoint_and_acceleration: Any
    clip_and_sum: Any
    link_sum: Any
    joints: np.ndarray  # the encoder + velocity sensordata (fused noise), else an empty array
    model: mujoco.MjModel  # the joint controller's nominal model and data
    data: mujoco.MjData
    qpos_arm: np.ndarray
    qvel_arm: np.ndarray
    qfrc_inverse_arm: np.ndarray
    qacc: np.ndarray
    dof0: int
    gains: np.ndarray
    velocity_feedforward: bool
    integral: np.ndarray
    tau_max: np.ndarray
    motor_fast: bool  # MotorSideTorque's fast path applies (then the kernel replaces it)
    friction_rows: int
    armature: np.ndarray
    qacc_plant: np.ndarray  # the plant's arm qacc and qfrc_damper (views)
    damper: np.ndarray
    no_friction: np.ndarray

    @staticmethod
    def of(robot: SimulatedRobot) -> _KernelState | None:
        """The kernels for `robot` (None when its addresses do not allow them)."""
        from nullspace_balance.sim import kernels

        jc = robot._joint_controller
        views = jc.kernel_views()
        if views is None:
            return None
        qpos_arm, qvel_arm, qfrc_arm, qacc, dof0, gains, integral, tau_max = views
        ms = robot._motor_side
        dofs = ms.dof_slice
        d = robot.data
        return _KernelState(
            kernels.joint_setpoint_and_acceleration,
            kernels.clip_torque_and_sum,
            kernels.link_torque_sum,
            robot._joints if robot._joint_noise_fused else np.zeros(0),
            jc.model,
            jc.data,
            qpos_arm,
            qvel_arm,
            qfrc_arm,
            qacc,
            int(dof0[0]),
            gains,
            jc.gains.velocity_feedforward,
            integral,
            tau_max,
            ms.fast,
            ms.friction_rows,
            ms.armature,
            d.qacc[dofs],
            d.qfrc_damper[dofs],
            np.zeros(0),
        )


def _all_finite(x: np.ndarray) -> bool:
    """np.all(np.isfinite(x)): x.x is finite iff every entry is (an overflowing sum falls back to
    the entry-wise test)."""
    return math.isfinite(np.vdot(x, x)) or bool(np.all(np.isfinite(x)))


def _view(array: np.ndarray, index: np.ndarray) -> np.ndarray:
    """`array[index]` as a view when `index` is a contiguous ascending run (the usual case), so
    that reading it needs no gather; else the gather (a copy, taken once: not kept current)."""
    start = int(index[0]) if index.size else 0
    if index.size and np.array_equal(index, np.arange(start, start + index.size)):
        return array[start : start + index.size]
    raise SimulationError(f"plant model: addresses {index.tolist()} are not one contiguous run")


def tilt_growth_rate_1_s(length_m: float, mass_kg: float, gravity_m_s2: float) -> float:
    """sqrt(g l m / J) of the rod (l = half length, J = m (2l)^2 / 3): the unstable pole of eq. 1."""
    half = length_m / 2.0
    inertia = mass_kg * length_m**2 / 3.0
    return math.sqrt(gravity_m_s2 * half * mass_kg / inertia)


def true_obstacle_distance_m(robot: SimulatedRobot) -> float:
    """Signed distance between the arm's link geoms (links 2..n) and obstacle 0 in the plant
    (ground truth, for metrics and the live summary only)."""
    return robot.true_obstacle_distance_m()


@dataclass(frozen=True, eq=False)
class _NativeCycle:
    """`kernels.physics_cycle` and its arguments: the int64 pack of libmujoco's functions, the
    mjModel* / mjData* and the addresses of the arrays it works on (owned by the plant, its joint
    controller and its tilt sensor, which outlive it; rebuilt at every `reset`), its state, and
    the buffer of the cycle's normals."""

    kernel: Any
    pack: np.ndarray
    state: np.ndarray
    noise: np.ndarray  # (steps per cycle, noise_width)
    noise_width: int
    done: int
    motor_side: int
    step_index: int
    tau_steps_index: int
    outside_any_index: int
    read_frame: Any  # kernels.read_frame (the fused `read`)
    write_target: Any  # kernels.write_target (`write`)
    no_forces: np.ndarray  # (0, 7)
    wrenches: bool  # whether the kernel's scripted wrenches equal numpy's here (else per step)
    external_torque: Any  # kernels.external_joint_torque (`external_joint_torque_into`)
    torque_pack: np.ndarray  # its int64 pack (kernels.E_*)
    keep: tuple[object, ...]  # what the packs point into

    @staticmethod
    def possible(robot: SimulatedRobot) -> bool:
        """Whether the compiled cycle applies: libmujoco's functions and mjData's layout found,
        the joint sensors' addresses contiguous, and (realistic plant) `MotorSideTorque`'s fast
        path (else the per-step path)."""
        from nullspace_balance.native import function_address, mujoco_c
        from nullspace_balance.sim.data_layout import data_layout

        if mujoco_c() is None or data_layout() is None:
            return False
        if function_address("mj_inverseSkip") is None:
            return False
        if robot.model.nu != robot._n:
            return False
        return not robot._realistic or robot._motor_side.fast

    @staticmethod
    def of(robot: SimulatedRobot) -> _NativeCycle:
        """The pack for `robot`'s current arrays (`possible(robot)` holds)."""
        from nullspace_balance.native import address, function_address, mujoco_c
        from nullspace_balance.sim import kernels as kn
        from nullspace_balance.sim.data_layout import data_layout

        mj, layout, k = mujoco_c(), data_layout(), robot._kernel_state
        assert mj is not None and layout is not None and k is not None
        n, d, noise = robot._n, robot.data, robot._noise
        sensor = robot._tilt_sensor
        enc_on, vel_on = noise.encoder_std_rad != 0.0, noise.velocity_std_rad_s != 0.0
        arrays = {
            kn.A_ENC: robot._encoder,
            kn.A_VEL: robot._velocity,
            kn.A_QQD: robot._qqd_meas,
            kn.A_QQD_STD: robot._qqd_std,
            kn.A_DIFF: robot._diff,
            kn.A_Q_D: robot._q_d,
            kn.A_QD_D: robot._qd_d,
            kn.A_GAINS: k.gains,
            kn.A_INTEGRAL: k.integral,
            kn.A_NOM_QPOS_ARM: k.qpos_arm,
            kn.A_NOM_QVEL_ARM: k.qvel_arm,
            kn.A_NOM_QACC: k.qacc,
            kn.A_NOM_QFRC_ARM: k.qfrc_inverse_arm,
            kn.A_TAU_MAX: k.tau_max,
            kn.A_TAU: robot._last_tau_nm,
            kn.A_CTRL: robot._ctrl,
            kn.A_TAU_CMD_SUM: robot._tau_cmd_sum_nm,
            kn.A_TAU_SUM: robot._tau_sum_nm,
            kn.A_LINK: robot._link_nm,
            kn.A_ARMATURE: k.armature if robot._realistic else np.zeros(n),
            kn.A_QACC_ARM: k.qacc_plant if robot._realistic else np.zeros(n),
            kn.A_DAMPER_ARM: k.damper if robot._realistic else np.zeros(n),
            kn.A_HINGE: robot._hinge_qpos,
            kn.A_RING: sensor.ring,
            kn.A_RING_COUNT: sensor.count,
            kn.A_QPOS: d.qpos,
            kn.A_QVEL: d.qvel,
            kn.A_QACC: d.qacc,
            kn.A_XFRC: d.xfrc_applied,
            kn.A_OUTSIDE_XFRC: robot._outside_xfrc,
            kn.A_XPOS: d.xpos,
            kn.A_XMAT: d.xmat,
            kn.A_XIPOS: d.xipos,
            kn.A_READ_STD: robot._read_std,
            kn.A_TORQUE_OFFSET: np.ascontiguousarray(robot.imperfections.torque_offset_nm, float),
            kn.A_TILT_OFFSET: np.array([noise.tilt_offset_rad]),
            kn.A_PERIOD: np.array([robot._steps_per_cycle * robot._dt]),  # _period_changed's
        }
        pack = np.zeros(kn.A_SIZE, dtype=np.int64)
        for slot, array in arrays.items():
            if not array.flags.c_contiguous:
                raise SimulationError(f"plant: compiled cycle array {slot} is not contiguous")
            pack[slot] = array.ctypes.data
        pack[kn.A_STEP1], pack[kn.A_STEP2] = mj.step1, mj.step2
        inverse_skip = function_address("mj_inverseSkip")
        assert inverse_skip is not None
        pack[kn.A_INVERSE] = inverse_skip
        pack[kn.A_M], pack[kn.A_D] = address(robot.model), address(d)
        pack[kn.A_JM], pack[kn.A_JD] = address(k.model), address(k.data)
        pack[kn.A_N], pack[kn.A_STEPS] = n, robot._steps_per_cycle
        pack[kn.A_ENC_ON], pack[kn.A_VEL_ON] = enc_on, vel_on
        pack[kn.A_FF], pack[kn.A_REALISTIC] = k.velocity_feedforward, robot._realistic
        pack[kn.A_FRICTION_ROWS], pack[kn.A_DOF0] = k.friction_rows, k.dof0
        pack[kn.A_NV_NOMINAL] = k.qacc.shape[0]
        pack[kn.A_NQ], pack[kn.A_NV] = robot.model.nq, robot.model.nv
        pack[kn.A_OFF_NE], pack[kn.A_OFF_NF], pack[kn.A_OFF_EFC] = (
            layout.ne, layout.nf, layout.efc_force
        )  # fmt: skip
        pack[kn.A_OFF_WARNING] = layout.warning_number
        pack[kn.A_WARNING_STRIDE] = layout.warning_stride
        pack[kn.A_N_WARNINGS] = layout.n_warnings
        pack[kn.A_RING_LEN] = sensor.ring.shape[0]
        pack[kn.A_NBODY] = robot.model.nbody
        width = n * (int(enc_on) + int(vel_on))
        torque_pack = np.zeros(kn.E_SIZE, dtype=np.int64)
        arm_dof = _view(np.arange(robot.model.nv), robot._ix.arm_dof)  # contiguous (else raises)
        for slot, value in {
            kn.E_M: address(robot.model),
            kn.E_D: address(d),
            kn.E_APPLY_FT: mj.apply_ft,
            kn.E_OUTSIDE_XFRC: robot._outside_xfrc.ctypes.data,
            kn.E_XPOS: d.xpos.ctypes.data,
            kn.E_XMAT: d.xmat.ctypes.data,
            kn.E_XIPOS: d.xipos.ctypes.data,
            kn.E_WRENCH: robot._wrench_buf.ctypes.data,
            kn.E_QFRC: robot._qfrc_ext.ctypes.data,
            kn.E_NBODY: robot.model.nbody,
            kn.E_NV: robot.model.nv,
            kn.E_DOF0: int(arm_dof[0]),
            kn.E_N: n,
        }.items():
            torque_pack[slot] = value
        return _NativeCycle(
            kn.physics_cycle,
            pack,
            np.zeros(kn.S_SIZE, dtype=np.int64),
            np.zeros((robot._steps_per_cycle, width)),
            width,
            kn.CYCLE_DONE,
            kn.CYCLE_MOTOR_SIDE,
            kn.S_K,
            kn.S_TAU_STEPS,
            kn.S_OUTSIDE_ANY,
            kn.read_frame,
            kn.write_target,
            np.zeros((0, 7)),
            kn.matvec3_matches_numpy(),
            kn.external_joint_torque,
            torque_pack,
            (tuple(arrays.values()), robot.model, d, k.model, k.data, robot._wrench_buf,
             robot._qfrc_ext),
        )  # fmt: skip
