"""Time the 6 ms control step and its parts on frames recorded from a closed-loop `stabilize` run.

    python benchmarks/bench_control_step.py [n_steps] [--kernels auto|python|numba] [--no-pin]

Prints median and p99 [us] of the whole step (fused into one kernel call where every stage is on its
compiled path, `controller.kernels.control_step`; and staged, with the fused step off), of the fused
kernel call alone and of each stage of the staged step, measured by replaying the recorded sensor
frames into a fresh controller (the same inputs for every variant); then the plant's control
period (`SimulatedRobot.wait_for_next_cycle`: 6 physics steps with the joint controller, sensor
models and interpolation) next to MuJoCo's own calls in it made through the Python bindings (mj_step1
+ mj_step2 of the plant and mj_inverse of the joint controller, 6 times): on the numpy path the
difference is the Python of the 1 kHz loop; the compiled cycle (`sim.kernels.physics_cycle`, which
calls libmujoco directly and the joint controller's `mj_inverseSkip` without sensors) can be faster
than the bindings' calls alone.
The machine is noisy: compare medians and ratios, not single numbers. Everything runs with the
cyclic garbage collector paused when `[performance] pause_gc_in_loop` (as the scenario loops run)
and the process pinned to its last CPU (`realtime.pinned_to_cpu`; `--no-pin`: not pinned).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable

import numpy as np

from nullspace_balance.config import load_config
from nullspace_balance.controller.loop import NullspaceBalanceController
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.realtime import allowed_cpus, paused_gc, pinned_to_cpu
from nullspace_balance.robot import JointCommand, SensorFrame
from nullspace_balance.sim.plant import SimulatedRobot

OVERRIDES: list[str] = []  # `--kernels MODE` adds performance.kernels=MODE


def record(n_steps: int) -> tuple[list[SensorFrame], SimulatedRobot]:
    config = load_config(overrides=OVERRIDES)
    robot = SimulatedRobot(config, seed=0)
    controller = NullspaceBalanceController(config, robot.description)
    frame = robot.read()
    controller.reset(frame)
    controller.install(StackRequest())
    frames = [frame]
    for _ in range(n_steps):
        frame = robot.read()
        frames.append(frame)
        robot.write(controller.step(frame).command)
        robot.wait_for_next_cycle()
    return frames, robot


def fresh_controller(robot: SimulatedRobot, first: SensorFrame) -> NullspaceBalanceController:
    config = load_config(overrides=OVERRIDES)
    controller = NullspaceBalanceController(config, robot.description)
    controller.reset(first)
    controller.install(StackRequest())
    return controller


def timed(fn: Callable[[], object], repeats: int = 1) -> float:
    t0 = time.perf_counter_ns()
    for _ in range(repeats):
        fn()
    return (time.perf_counter_ns() - t0) / 1e3 / repeats


def fused_kernel_times(robot: SimulatedRobot, frames: list[SensorFrame]) -> list[float]:
    """The fused step's kernel call alone (`controller.kernels.control_step`), in the whole
    steps of a replay; empty when the fused step is off (python kernels, no libmujoco)."""
    c = fresh_controller(robot, frames[0])
    if c._fused is None:
        return []
    from nullspace_balance.controller import kernels

    kernel, times = kernels.control_step, []

    def timed_kernel(*args: object) -> int:
        t0 = time.perf_counter_ns()
        code = kernel(*args)
        times.append((time.perf_counter_ns() - t0) / 1e3)
        return int(code)

    kernels.control_step = timed_kernel
    try:
        for f in frames[1:]:
            c.step(f)
    finally:
        kernels.control_step = kernel
    return times


def main(n_steps: int) -> None:
    frames, robot = record(n_steps)
    first, rest = frames[0], frames[1:]
    # whole step: fused where it can be (`controller.kernels.control_step`), and staged
    c = fresh_controller(robot, first)
    whole = [timed(lambda f=f: c.step(f)) for f in rest]
    fused_steps = c.fused_steps
    c = fresh_controller(robot, first)
    c._fused = None  # every step staged: the stages below, one call each
    whole_staged = [timed(lambda f=f: c.step(f)) for f in rest]
    kernel = fused_kernel_times(robot, frames)
    # stages, on the same replay: the calls of the staged `NullspaceBalanceController.step`
    c = fresh_controller(robot, first)
    c._fused = None
    names = (
        "flange FK (measured q)",
        "balance (reading -> Kalman + LQR)",
        "external torque (sensing)",
        "IK (follow: eq. 7, rows, bounds, daqp)",
        "supervisor",
    )
    stages: dict[str, list[float]] = {k: [] for k in names}
    clock = time.perf_counter_ns
    for f in rest:
        t0 = clock()
        p_flange = c.ik.flange_position(f.q_rad)
        t1 = clock()
        bal = None
        if c._last_tilt is not None:
            bal = c.balance.step_reading(
                f.tilt_rad, f.tilt_fresh, c._last_tilt, c._flange_xmat, p_flange
            )
        if bal is None:
            bal = c.balance.step(c._tilt_world(f, c._flange_xmat), p_flange[:2])
            predict_only = c.balance.consecutive_predict_only
        else:
            predict_only = 0
        t2 = clock()
        tau_ext = c.external_torque.update(f)
        t3 = clock()
        ik, _ = c.follow(f, bal.x_d_xy_m, tau_ext)
        t4 = clock()
        verdict = c.supervisor.check_step(
            c.ik.q_cmd_rad, ik.dq_rad, bal.state_alpha, bal.state_beta, predict_only, tau_ext
        )
        t5 = clock()
        c.ik.q_cmd_rad = np.array(verdict.command.q_target_rad)
        for name, a, b in zip(names, (t0, t1, t2, t3, t4), (t1, t2, t3, t4, t5), strict=True):
            stages[name].append((b - a) / 1e3)
    from nullspace_balance.kernels import use_numba

    kernels = load_config(overrides=OVERRIDES).performance.kernels
    path = "numba" if use_numba(kernels) else "python"
    print(
        f"control step of the default `stabilize` stack, {len(rest)} recorded frames "
        f"([performance] kernels = {kernels!r}: {path}; {fused_steps} steps fused)"
    )
    print(f"{'stage':44s} {'median us':>10s} {'p99 us':>10s}")
    lines = [("whole step", whole)]
    if kernel:  # the fused step is on: the staged step and the kernel call beside it
        lines += [("whole step, staged (fused off)", whole_staged), ("  fused kernel call", kernel)]
    lines.append(("stages of the staged step:", []))
    for name, values in [*lines, *(("  " + k, v) for k, v in stages.items())]:
        if not values:
            print(name)
            continue
        v = np.array(values)
        print(f"{name:44s} {np.median(v):10.1f} {np.percentile(v, 99):10.1f}")


def plant_period(robot: SimulatedRobot, n_periods: int) -> None:
    """Median and p99 [us] of one control period of the plant (rod locked: nobody balances it
    here), and of MuJoCo's calls in it."""
    import mujoco

    m, d = robot.model, robot.data
    jc = robot._joint_controller  # its nominal model and data (the benchmark's view inside)
    jm, jd = jc._model, jc._data
    steps = robot.config.physics_steps_per_control_step
    q = robot.truth().q_rad
    period, floor = [], []
    for k in range(n_periods):
        robot.write(JointCommand(q + 0.01 * math.sin(0.05 * k)))
        t0 = time.perf_counter_ns()
        robot.wait_for_next_cycle()
        period.append((time.perf_counter_ns() - t0) / 1e3)
    for _ in range(n_periods):
        t0 = time.perf_counter_ns()
        for _ in range(steps):
            mujoco.mj_step1(m, d)
            mujoco.mj_inverse(jm, jd)
            mujoco.mj_step2(m, d)
        floor.append((time.perf_counter_ns() - t0) / 1e3)
    print(f"plant, one control period ({steps} physics steps)")
    for name, values in (
        ("wait_for_next_cycle", period),
        ("MuJoCo calls alone, through the bindings", floor),
    ):
        v = np.array(values)
        print(f"{name:44s} {np.median(v):10.1f} {np.percentile(v, 99):10.1f}")


if __name__ == "__main__":
    args = sys.argv[1:]
    if "--kernels" in args:
        i = args.index("--kernels")
        OVERRIDES.append(f"performance.kernels={args[i + 1]}")
        del args[i : i + 2]
    pin = "--no-pin" not in args
    args = [a for a in args if a != "--no-pin"]
    n = int(args[0]) if args else 1000
    pause = load_config(overrides=OVERRIDES).performance.pause_gc_in_loop
    cpus = allowed_cpus()
    cpu = cpus[-1] if pin and cpus else -1
    print(f"process pinned to CPU {cpu}" if cpu >= 0 else "process not pinned to a CPU")
    # as the scenario loops run (`[performance] pause_gc_in_loop`), on one core (`loop_cpu`)
    with paused_gc(pause), pinned_to_cpu(cpu):
        main(n)
        locked = load_config(overrides=["pendulum.locked=true", *OVERRIDES])
        plant_period(SimulatedRobot(locked, seed=0), n)
