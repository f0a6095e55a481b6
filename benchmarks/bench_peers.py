"""Our IK step and whole control step next to mink's and pink's `solve_ik` on the same arm, in one run.

    pip install -e ".[bench]" && python benchmarks/bench_peers.py [n_steps] [--cpu] [--no-pin]

`--cpu` times with the thread's CPU clock instead of the wall clock (on a loaded machine the wall
clock also counts the time other processes hold the core). The process pins itself to its last CPU
(`realtime.pinned_to_cpu`, as `[performance] loop_cpu` pins a scenario loop: a process that the
scheduler moves to the other core finds its caches cold there); `--no-pin` leaves it free.

Every path follows the same horizontal circle of the flange (radius 2 cm, 1 Hz) from `home` at the
6 ms control period, keeping the flange orientation:
- ours, IK step: `RedundantIk.step` alone (kinematics, 5-row main task as equality, minimum norm
  + height hold, joint-step bounds, daqp; the preallocated path of `ik.stepper`);
- ours, IK step (follow): `NullspaceBalanceController.follow` (the target's velocity, the eq. 7
  compensator when `compensation.enabled`, `RedundantIk.step`) and the update of q; with the
  compensator on, the flange follows the compensated target, so its final error against the
  circle is not zero;
- ours, whole control step: the default stack (minimum norm + height hold) on frames recorded from
  a balancing closed loop (noisy sensors; pushed sideways in its second half), replayed into a fresh
  controller: observer, LQR, compensation, tau_ext, IK, supervisor (`NullspaceBalanceController.step`);
- ours, whole control step, every subtask: the step on frames recorded from a balancing closed loop,
  replayed into a controller with every subtask active (minimum norm, height hold, joint-limit
  gradient, avoidance of a tracked obstacle 12 cm from the elbow with its distance query, a teach
  device jogging the elbow, touch on the external-torque estimate; the stack of
  tests/controller/test_step_reference.py): observer, LQR, compensation, tau_ext, distances, IK,
  supervisor; and its IK stage alone (`RedundantIk.step` timed inside the staged step, the fused
  one off: the subtasks' inputs, the obstacle-distance query, the rows and the QP);
- mink 1.3 `solve_ik`: the flange FrameTask as a hard constraint (6 rows: mink cannot free world z),
  a posture task in the cost, configuration and velocity limits, daqp; plus `integrate_inplace`;
- pink 4.4 `solve_ik`: the same on Pinocchio (which reads our MJCF), configuration and velocity
  limits, daqp; plus `integrate_inplace`;
- lean reference: the paper's problem written for speed and nothing else (MuJoCo kinematics and site
  Jacobian into preallocated arrays, the 5 main-task rows, constant minimum-norm cost and velocity
  bounds, daqp called directly; no checks, no fallback, no subtask objects).
Our rows run once per `[performance] kernels` setting (python; numba where installed), and the
IK step also with `ik.priorities = "strict"` (the subtask levels in sequence, issue 14) and with
`ik.method = "pseudoinverse"` (the eq. 11 baseline). A last line times the machine itself: one fixed
piece of arithmetic of about 20 us (no memory traffic), whose p99 over its median is what this
machine's scheduler and hypervisor add to any step of that length.

Every path is timed in five interleaved rounds of n/5 steps (each path's state carried from round to
round: one controller, one first step), so that all of them see every phase of the machine, whose
speed drifts by tens of percent over a run. A later round's first step comes after all the other
paths, with cold caches that no control loop has between two steps: it runs as a warm-up and is
not counted (a path makes n + 4 steps; its first, the fresh controller's, is counted). Medians and p99 in microseconds over all rounds, each
path's median as a ratio to mink's (< 1: faster) and mink's median over the path's ("x faster");
then per round the medians of our whole step (numba) and of mink's step, and their ratio. Then the
closed-loop real-time factor of `stabilize` and
`interact` (1 kHz physics, 6 ms control, truth and log per step; no rendering, the figures are drawn
after the timed loop), as the scenarios report it. Every path (ours, mink, pink, lean) is timed with
Python's cyclic garbage collector paused, as the scenario loops run (`[performance]
pause_gc_in_loop`, `realtime.paused_gc`). The machine is noisy: run it more than once.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from nullspace_balance.config import load_config
from nullspace_balance.controller.ik_stage import RedundantIk
from nullspace_balance.controller.loop import NullspaceBalanceController
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.model.build import build_model
from nullspace_balance.model.spec import load_robot_spec
from nullspace_balance.realtime import allowed_cpus, paused_gc, pinned_to_cpu
from nullspace_balance.robot import SensorFrame
from nullspace_balance.sim.plant import SimulatedRobot

_IIWA = load_robot_spec("iiwa14")
ARM_JOINTS, FLANGE_SITE = _IIWA.joints, _IIWA.flange_site
JOINT_VELOCITY_LIMITS_RAD_S = _IIWA.qd_max_rad_s

T_S = 0.006
RADIUS_M = 0.02
FREQUENCY_HZ = 1.0


def _circle(p0: np.ndarray, k: int) -> np.ndarray:
    phase = 2.0 * math.pi * FREQUENCY_HZ * k * T_S
    return p0[:2] + RADIUS_M * np.array([math.cos(phase) - 1.0, math.sin(phase)])


CLOCK_NS = time.perf_counter_ns  # main() switches to the thread's CPU clock with --cpu
MINK = "mink 1.3 solve_ik + integrate"
# a timed path: a generator of its n step times [us], then its final error [m] (NaN: none)
Steps = Iterator[float]


def _joined(rounds: list[list[float]]) -> list[float]:
    return [t for r in rounds for t in r]


def _stats(samples_us: list[float]) -> tuple[float, float]:
    v = np.array(samples_us)
    return float(np.median(v)), float(np.percentile(v, 99))


def _controller(extra: tuple[str, ...] = ()) -> tuple[NullspaceBalanceController, SensorFrame]:
    config = load_config(overrides=["pendulum.locked=true", *extra])
    robot = SimulatedRobot(config, seed=0)
    controller = NullspaceBalanceController(config, robot.description)
    frame = robot.read()
    controller.reset(frame)
    controller.install(StackRequest())
    return controller, frame


def ours_ik_step(n: int, extra: tuple[str, ...] = ()) -> Steps:
    """`RedundantIk.step` alone toward the circle (x_d due now, x_d_dot over the period), with
    the configuration overrides `extra` (kernels, `ik.priorities`, `ik.method`)."""
    controller, frame = _controller(extra)
    ik: RedundantIk = controller.ik
    p0 = ik.flange_position(ik.q_cmd_rad)
    x_d = p0[:2].copy()
    clock = CLOCK_NS
    for k in range(1, n + 1):
        x_next = _circle(p0, k)
        xd_dot = (x_next - x_d) / T_S
        t0 = clock()
        step = ik.step(frame, x_d, xd_dot)
        yield (clock() - t0) / 1e3
        ik.q_cmd_rad = ik.q_cmd_rad + step.dq_rad
        x_d = x_next
    yield float(np.linalg.norm(ik.flange_position(ik.q_cmd_rad)[:2] - _circle(p0, n)))


def lean_reference(n: int) -> Steps:
    """The same circle with the least Python: preallocated arrays, daqp called directly."""
    from ctypes import c_int

    import daqp
    import mujoco

    config = load_config()
    model = build_model(config)
    data = mujoco.MjData(model)
    site = model.site(FLANGE_SITE).id
    nq = 7
    q = np.array(model.key("home").qpos[:nq])
    data.qpos[:nq] = q
    mujoco.mj_kinematics(model, data)
    R_d = data.site_xmat[site].reshape(3, 3).copy()
    p0 = data.site_xpos[site].copy()
    jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    J = np.empty((5, nq))
    H = np.eye(nq) * (1.0 + config.ik.damping)  # minimum norm + damping
    f = np.zeros(nq)
    v = np.asarray(JOINT_VELOCITY_LIMITS_RAD_S) * T_S
    bu = np.concatenate([v, np.zeros(5)])
    bl = np.concatenate([-v, np.zeros(5)])
    sense = np.zeros(nq + 5, dtype=c_int)
    sense[nq:] = 5
    E, quat, rotvec = np.empty((3, 3)), np.empty(4), np.empty(3)
    E_flat = E.reshape(-1)
    gain = config.ik.main_task_gain
    x_d = p0[:2].copy()
    clock = CLOCK_NS
    for k in range(1, n + 1):
        x_next = _circle(p0, k)
        vx, vy = ((x_next - x_d) / T_S).tolist()
        xdx, xdy = x_d.tolist()
        t0 = clock()
        data.qpos[:nq] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, jp, jr, site)
        J[:2] = jp[:2, :nq]
        J[2:] = jr[:, :nq]
        np.dot(R_d, data.site_xmat[site].reshape(3, 3).T, out=E)
        mujoco.mju_mat2Quat(quat, E_flat)
        mujoco.mju_quat2Vel(rotvec, quat, 1.0)
        px, py, _pz = data.site_xpos[site].tolist()
        rx, ry, rz = rotvec.tolist()
        dx = (vx * T_S + gain * (xdx - px), vy * T_S + gain * (xdy - py),
              gain * rx, gain * ry, gain * rz)  # fmt: skip
        bu[nq:] = dx
        bl[nq:] = dx
        x, _fval, _flag, _info = daqp.solve(H, f, J, bu, bl, sense)
        q += x
        yield (clock() - t0) / 1e3
        x_d = x_next
    data.qpos[:nq] = q
    mujoco.mj_kinematics(model, data)
    yield float(np.linalg.norm(data.site_xpos[site][:2] - _circle(p0, n)))


def ours_ik(n: int, extra: tuple[str, ...] = ()) -> Steps:
    controller, frame = _controller(extra)
    ik: RedundantIk = controller.ik
    p0 = ik.flange_position(ik.q_cmd_rad)
    clock = CLOCK_NS
    for k in range(1, n + 1):
        x_next = _circle(p0, k)  # the target, outside the timed region (as in `ours_ik_step`)
        t0 = clock()
        step, _ = controller.follow(frame, x_next)
        ik.q_cmd_rad = ik.q_cmd_rad + step.dq_rad
        yield (clock() - t0) / 1e3
    yield float(np.linalg.norm(ik.flange_position(ik.q_cmd_rad)[:2] - _circle(p0, n)))


def _default_stack_controller(
    robot: SimulatedRobot, frame: SensorFrame, extra: tuple[str, ...] = ()
) -> NullspaceBalanceController:
    """A controller reset at `frame` with the default stack (minimum norm + height hold)."""
    config = load_config(overrides=list(extra))
    controller = NullspaceBalanceController(config, robot.description)
    controller.reset(frame)
    controller.install(StackRequest())
    return controller


def ours_whole_step(n: int, extra: tuple[str, ...] = ()) -> Steps:
    """The whole step with the default stack on `n` frames recorded from a balancing closed loop
    (noisy sensors, pushed sideways at the flange in its second half), replayed into a fresh
    controller: observer, LQR, compensation, tau_ext, IK, supervisor."""
    return _replayed(n, _default_stack_controller, extra)


def _full_stack_controller(
    robot: SimulatedRobot, frame: SensorFrame, extra: tuple[str, ...] = ()
) -> NullspaceBalanceController:
    """A controller reset at `frame` with every subtask of the stack factory active."""
    from nullspace_balance.devices.base import ScriptedDevice

    config = load_config(overrides=["interaction.joint_limit_weight=0.05", *extra])
    controller = NullspaceBalanceController(config, robot.description)
    controller.reset(frame)
    kin = controller.kinematics
    kin.update(controller.q_cmd_rad)
    obstacle = kin.data.site_xpos[kin.index.elbow_site] + np.array([0.0, 0.12, 0.0])
    tracker = ScriptedDevice("tracker", lambda t: obstacle[None, :].copy(), period_s=0.012)
    teach = ScriptedDevice(
        "teach", lambda t: np.array([0.0, 0.02 * math.sin(2.0 * t), 0.0, 0.0, 0.0, 0.0])
    )
    controller.install(StackRequest(teach_device=teach, touch=True, tracker=tracker))
    return controller


def ours_full_step(n: int, extra: tuple[str, ...] = ()) -> Steps:
    """The whole step with every subtask, on `n` frames recorded from a balancing closed loop
    (pushed sideways at the flange in its second half), replayed into a fresh controller."""
    return _replayed(n, _full_stack_controller, extra)


def ours_full_ik(n: int, extra: tuple[str, ...] = ()) -> Steps:
    """`RedundantIk.step`'s share of the whole step with every subtask (the same replay), the
    obstacle query and the subtasks' inputs included."""
    return _replayed(n, _full_stack_controller, extra, time_ik=True)


def _replayed(
    n: int,
    make: Callable[[SimulatedRobot, SensorFrame, tuple[str, ...]], NullspaceBalanceController],
    extra: tuple[str, ...],
    time_ik: bool = False,
) -> Steps:
    """Step times of a controller made by `make`, on `n` frames recorded while a controller made
    the same way balanced the rod (recorded with the default settings; `extra` configures the
    timed one); with `time_ik` the times of its `RedundantIk.step` calls instead. (No final
    error: NaN.)"""
    config = load_config(overrides=list(extra))
    robot = SimulatedRobot(config, seed=0)
    frame = robot.read()
    recorder = make(robot, frame, ())
    frames = [frame]
    for k in range(n):
        if k == n // 2:
            spec = robot.spec
            robot.apply_force("push", spec.push_body, np.array([0.0, 15.0, 0.0]), spec.push_point_m)
        f = robot.read()
        frames.append(f)
        robot.write(recorder.step(f).command)
        robot.wait_for_next_cycle()
    controller = make(robot, frames[0], extra)
    clock = CLOCK_NS
    if time_ik:  # the IK stage's own calls, timed inside the staged step
        # (the fused step runs the IK inside its kernel: `RedundantIk.step` is called only on
        # its fallbacks, so the stage is timed with the fused step off)
        controller._fused = None
        ik = controller.ik
        ik_step = ik.step
        times: list[float] = []

        def timed(*args: Any) -> Any:
            t0 = clock()
            result = ik_step(*args)
            times.append((clock() - t0) / 1e3)
            return result

        ik.step = timed  # type: ignore[method-assign,assignment]
        for f in frames[1:]:
            times.clear()
            controller.step(f)
            if len(times) != 1:
                raise RuntimeError(f"{len(times)} IK calls in one replayed step (one expected)")
            yield times[0]
    else:
        for f in frames[1:]:
            t0 = clock()
            controller.step(f)
            yield (clock() - t0) / 1e3
    yield float("nan")


def closed_loop_rtf(name: str, extra: tuple[str, ...] = ()) -> dict[str, float]:
    """The scenario's own figures: real-time factor of its timed loop, median step in the loop."""
    from nullspace_balance.scenarios.base import RunRequest
    from nullspace_balance.scenarios.catalogue import get_scenario

    scenario = get_scenario(name)
    config = load_config(None, list(extra), extra=scenario.config_defaults)
    result = scenario.run(RunRequest(config, 0, scenario.default_duration_s))
    m = result.metrics
    return {
        "duration_s": float(m["simulated_time_s"]),
        "rtf": float(m["real_time_factor"]),
        "step_us": float(m["control_step_us_median"]),
    }


def mink_ik(n: int) -> Steps | None:
    """mink's `solve_ik` + `integrate_inplace` on the circle (None: mink not installed)."""
    try:
        import mink
    except ImportError:
        return None
    return _mink_steps(n, mink)


def _mink_steps(n: int, mink: Any) -> Steps:
    model = build_model(load_config())
    configuration = mink.Configuration(model, model.key("home").qpos.copy())
    frame_task = mink.FrameTask(FLANGE_SITE, "site", position_cost=1.0, orientation_cost=1.0)
    posture = mink.PostureTask(model, cost=1e-2)
    posture.set_target(model.key("home").qpos)
    velocities = dict(zip(ARM_JOINTS, JOINT_VELOCITY_LIMITS_RAD_S, strict=True))
    limits = [mink.ConfigurationLimit(model), mink.VelocityLimit(model, velocities)]
    start = configuration.get_transform_frame_to_world(FLANGE_SITE, "site")
    p0 = start.translation()
    clock = CLOCK_NS
    for k in range(1, n + 1):
        target = p0.copy()
        target[:2] = _circle(p0, k)
        frame_task.set_target(mink.SE3.from_rotation_and_translation(start.rotation(), target))
        t0 = clock()
        v = mink.solve_ik(
            configuration, [posture], T_S, "daqp", limits=limits, constraints=[frame_task]
        )
        configuration.integrate_inplace(v, T_S)
        yield (clock() - t0) / 1e3
    reached = configuration.get_transform_frame_to_world(FLANGE_SITE, "site").translation()
    yield float(np.linalg.norm(reached[:2] - _circle(p0, n)))


def pink_ik(n: int) -> Steps | None:
    """pink's `solve_ik` + `integrate_inplace` on the circle (None: pink not installed)."""
    try:
        import pink
        import pinocchio as pin
        from pink.tasks import FrameTask, PostureTask
    except ImportError:
        return None
    return _pink_steps(n, pink, pin, FrameTask, PostureTask)


def _pink_steps(n: int, pink: Any, pin: Any, FrameTask: Any, PostureTask: Any) -> Steps:
    import tempfile
    from pathlib import Path

    from nullspace_balance.model.build import scene_xml

    config = load_config()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scene.xml"
        path.write_text(scene_xml(config))
        model = pin.buildModelFromMJCF(str(path))  # Pinocchio reads our MJCF (arm + rod hinges)
    data = model.createData()
    q0 = np.zeros(model.nq)
    q0[:7] = build_model(config).key("home").qpos[:7]
    configuration = pink.Configuration(model, data, q0)
    frame_task = FrameTask(FLANGE_SITE, position_cost=1.0, orientation_cost=1.0)
    frame_task.set_target_from_configuration(configuration)
    posture = PostureTask(cost=1e-2)
    posture.set_target(q0)
    start = configuration.get_transform_frame_to_world(FLANGE_SITE).copy()
    p0 = start.translation.copy()
    limits = [configuration.model.configuration_limit, configuration.model.velocity_limit]
    clock = CLOCK_NS
    for k in range(1, n + 1):
        target = start.copy()
        target.translation[:2] = _circle(p0, k)
        frame_task.set_target(target)
        t0 = clock()
        v = pink.solve_ik(
            configuration, [posture], T_S, solver="daqp", constraints=[frame_task], limits=limits
        )
        configuration.integrate_inplace(v, T_S)
        yield (clock() - t0) / 1e3
    reached = configuration.get_transform_frame_to_world(FLANGE_SITE).translation
    yield float(np.linalg.norm(reached[:2] - _circle(p0, n)))


def fixed_work(n: int, target_us: float = 20.0) -> Steps:
    """The machine's own tail: one fixed piece of arithmetic (no memory traffic, no allocation),
    sized once to take about `target_us`, timed n times like the paths. Its p99 over its median
    is what this machine adds to any step of that length; NaN error."""

    def spin(iterations: int) -> float:
        acc = 0.0
        for i in range(iterations):
            acc += math.sqrt(i * 1e-9)
        return acc

    work: Callable[[int], float] = spin
    try:
        from numba import njit

        work = njit(cache=False)(spin)
    except ImportError:
        pass
    work(10)
    clock, iterations = CLOCK_NS, 100
    while True:  # size it: the median of 21 calls near the target
        samples = []
        for _ in range(21):
            t0 = clock()
            work(iterations)
            samples.append((clock() - t0) / 1e3)
        median = sorted(samples)[10]
        if median >= target_us or iterations > 1 << 30:
            break
        iterations = int(iterations * min(max(target_us / max(median, 1e-3), 1.1), 4.0))
    for _ in range(n):
        t0 = clock()
        work(iterations)
        yield (clock() - t0) / 1e3
    yield float("nan")


def steps_per_path(n: int, rounds: int) -> int:
    """The steps a path makes for n counted in `interleaved` (one warm-up step per later round)."""
    return n + rounds - 1


def interleaved(
    paths: dict[str, Steps], n: int, rounds: int
) -> dict[str, tuple[list[list[float]], float]]:
    """Every path's n counted steps in `rounds` rounds (n // rounds each, the first n % rounds
    one more), the paths one after another within a round, each path's state carried from round
    to round (one controller, one first step, counted): every path is timed in every phase of the
    machine, whose speed drifts over a run. A later round's first step runs after all the other
    paths (caches cold, as no control loop has them between two steps): a warm-up, not counted
    (each path makes `steps_per_path` steps). Per path: its step times per round, its error."""
    sizes = [n // rounds + (1 if r < n % rounds else 0) for r in range(rounds)]
    times: dict[str, list[list[float]]] = {name: [] for name in paths}
    for r, m in enumerate(sizes):
        for name, steps in paths.items():
            if r > 0:
                next(steps)  # the warm-up step
            times[name].append([next(steps) for _ in range(m)])
    return {name: (times[name], next(steps)) for name, steps in paths.items()}


def kernel_settings() -> tuple[str, ...]:
    """The `[performance] kernels` settings to time: python, and numba where it is installed."""
    from nullspace_balance.kernels import numba_available

    return ("python", "numba") if numba_available() else ("python",)


def main(n_counted: int, rounds: int = 5) -> None:
    n = steps_per_path(n_counted, rounds)
    paths: dict[str, Steps] = {}
    config = load_config()
    robot = SimulatedRobot(config, seed=0)
    n_subtasks = len(_full_stack_controller(robot, robot.read()).subtasks)
    for kernels in kernel_settings():
        k = (f"performance.kernels={kernels}",)
        tag = f"[{kernels}]"
        paths[f"ours {tag}: IK step"] = ours_ik_step(n, k)
        paths[f"ours {tag}: IK step (follow)"] = ours_ik(n, k)
        paths[f"ours {tag}: IK step, strict"] = ours_ik_step(n, (*k, "ik.priorities=strict"))
        paths[f"ours {tag}: IK step, eq. 11 pinv"] = ours_ik_step(
            n, (*k, "ik.method=pseudoinverse")
        )
        paths[f"ours {tag}: whole control step"] = ours_whole_step(n, k)
        paths[f"ours {tag}: whole step, {n_subtasks} subtasks"] = ours_full_step(n, k)
        paths[f"ours {tag}: IK step, {n_subtasks} subtasks"] = ours_full_ik(n, k)
    clock = "thread CPU" if CLOCK_NS is time.thread_time_ns else "wall"
    print(f"{n_counted} steps of a 2 cm / 1 Hz flange circle at Ta = 6 ms ({clock} clock), every")
    print(f"path timed in {rounds} interleaved rounds (a later round's first step, after the")
    print("other paths, is a warm-up, not counted)")
    peer = mink_ik(n)
    if peer is not None:
        paths[MINK] = peer
    else:
        print("(mink not installed: pip install -e '.[bench]')")
    pink_steps = pink_ik(n)
    if pink_steps is not None:
        paths["pink 4.4 solve_ik + integrate"] = pink_steps
    else:
        print("(pink not installed: pip install -e '.[bench]')")
    paths["lean reference (daqp direct)"] = lean_reference(n)
    paths["machine floor: fixed 20 us of arithmetic"] = fixed_work(n)
    results = interleaved(paths, n_counted, rounds)
    base = _stats(_joined(results[MINK][0]))[0] if MINK in results else float("nan")
    header = f"{'path':40s} {'median_us':>10s} {'p99_us':>10s} {'vs mink':>8s} {'x faster':>9s}"
    print(f"{header} {'final_err_mm':>13s}")
    for name, (per_round, error) in results.items():
        med, p99 = _stats(_joined(per_round))
        print(
            f"{name:40s} {med:10.1f} {p99:10.1f} {med / base:8.2f} {base / med:9.2f} "
            f"{1e3 * error:13.3f}"
        )
    ours = results.get("ours [numba]: whole control step")
    if ours is not None and MINK in results:
        print("per round: our whole step [numba] and mink's, each round's medians and ratio")
        print(f"{'round':>5s} {'steps':>6s} {'ours':>7s} {'mink':>7s} {'x faster':>9s}")
        ratios = []
        for i, (a, b) in enumerate(zip(ours[0], results[MINK][0], strict=True), 1):
            ours_med, mink_med = _stats(a)[0], _stats(b)[0]
            ratios.append(mink_med / ours_med)
            print(f"{i:5d} {len(a):6d} {ours_med:7.1f} {mink_med:7.1f} {ratios[-1]:9.2f}")
        print(f"rounds' ratios: {min(ratios):.2f}x to {max(ratios):.2f}x faster than mink")
    print("closed loop (wall clock; no rendering):")
    print(
        f"{'scenario':12s} {'kernels':8s} {'sim_s':>6s} {'real_time_factor':>17s} "
        f"{'step_median_us':>15s}"
    )
    for name in ("stabilize", "interact"):
        for kernels in kernel_settings():
            r = closed_loop_rtf(name, (f"performance.kernels={kernels}",))
            print(
                f"{name:12s} {kernels:8s} {r['duration_s']:6.1f} {r['rtf']:17.1f} "
                f"{r['step_us']:15.1f}"
            )


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a not in ("--cpu", "--no-pin")]
    if "--cpu" in sys.argv[1:]:
        CLOCK_NS = time.thread_time_ns
    cpus = allowed_cpus()
    cpu = -1 if "--no-pin" in sys.argv[1:] or not cpus else cpus[-1]
    print(f"process pinned to CPU {cpu}" if cpu >= 0 else "process not pinned to a CPU")
    # every path, ours and the peers', as a real-time loop runs: no collector pauses, one core
    with paused_gc(), pinned_to_cpu(cpu):
        main(int(args[0]) if args else 1000)
