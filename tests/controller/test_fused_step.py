"""The fused control step (`controller.kernels.control_step`) equals the staged step bit for bit.

Frames recorded from short runs of `stabilize`, `equilibrium` and `hold` (as in
test_step_reference.py) are replayed into two controllers with the default stack and numba
kernels: one takes the fused path, the other has it switched off (`_fused = None`: the staged
step, each stage on its own compiled path). Faults are injected into the replay so that steps fall
back: a stale and a repeated tilt reading, a NaN encoder, a NaN torque, an infinite velocity, and
at the end a supervisor stop (a torque spike: reflex; or a large tilt: fallen). Two more
fallbacks are forced by handing the kernel a settings pack that its IK or its supervisor refuses
(`F_EQ_TOL`, `F_MAX_PREDICT`): the staged calls then finish the step. Between two steps the
equilibrium and the LQR weights are changed (the arrays the kernel addresses are replaced). Every
field of every step and the controllers' state after it must be equal, and the kernel must have
decided most steps.
With the touch subtask in the stack (its rows in the IK's interaction program, `ik.kernels`) the
kernel stages nothing but tau_ext itself: the stepper's stagers fill the program's other inputs
before the call (`IkStepper.fused_stage`). The whole interaction stack (a teach device that falls
silent, touch, a tracker whose obstacle appears late and whose sample the stager refuses for a
while) is replayed on recorded `interact` frames: a refused stager sends that step's IK to the
staged step (the Python writers), two targets 30 cm off make the HARD step infeasible (the
checked solve after the kernel: SOFT), and both controllers must agree step by step.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from test_step_reference import _record_frames

from nullspace_balance.config import load_config
from nullspace_balance.controller.loop import ControlStep, NullspaceBalanceController
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.kernels import numba_available
from nullspace_balance.robot import SensorFrame

pytestmark = pytest.mark.skipif(not numba_available(), reason="numba is not installed")

# (scenario, seconds recorded, config overrides of the replayed controllers, the stop injected,
# the touch subtask in the stack: its rows are written in Python, the kernel stops before the IK)
CASES = (
    ("stabilize", 1.0, (), "reflex", False),
    ("equilibrium", 4.2, (), "fallen", False),
    ("hold", 1.0, (), "reflex", False),
    (
        "stabilize",
        1.0,
        ("compensation.enabled=false", "interaction.touch_rest_offset=off"),
        "fallen",
        False,
    ),
    ("interact", 3.2, (), "reflex", True),
)


def _controller(
    overrides: tuple[str, ...], first: SensorFrame, touch: bool
) -> NullspaceBalanceController:
    from nullspace_balance.sim.plant import SimulatedRobot

    config = load_config(overrides=["performance.kernels=numba", *overrides])
    controller = NullspaceBalanceController(config, SimulatedRobot(config).description)
    controller.reset(first)
    controller.install(StackRequest(touch=touch))
    return controller


def _faulty(frames: list[SensorFrame], stop: str) -> list[SensorFrame]:
    """The replay with faults injected (module text); the stop in the last 20 frames."""
    out = list(frames)
    replace = dataclasses.replace
    for k, change in (
        (40, lambda f: replace(f, tilt_fresh=False)),
        (41, lambda f: replace(f, tilt_rad=out[40].tilt_rad.copy())),  # a hung sensor
        (70, lambda f: replace(f, q_rad=np.where(np.arange(f.q_rad.size) == 3, np.nan, f.q_rad))),
        (90, lambda f: replace(f, tau_sensed_nm=f.tau_sensed_nm + np.array([np.nan] + [0.0] * 6))),
        (110, lambda f: replace(f, qd_rad_s=np.full_like(f.qd_rad_s, np.inf))),
    ):
        out[k] = change(out[k])
    for k in range(len(out) - 20, len(out)):
        f = out[k]
        if stop == "reflex":
            out[k] = replace(f, tau_sensed_nm=f.tau_sensed_nm + 300.0)
        else:  # a rod past the fall threshold, each reading fresh
            out[k] = replace(f, tilt_rad=np.array([0.6 + 1e-3 * k, 0.0]), tilt_fresh=True)
    return out


def _step_fields(step: ControlStep) -> dict[str, Any]:
    bal, ik = step.balance, step.ik
    fields = {f.name: getattr(bal, f.name) for f in dataclasses.fields(bal)}
    return {
        **{f"balance.{k}": v for k, v in fields.items()},
        "command": step.command.q_target_rad, "dq": ik.dq_rad, "mode": ik.mode,
        "residual": ik.main_task_residual, "status": ik.solver_status,
        "iterations": ik.iterations, "x_d_xy_m": step.x_d_xy_m, "stopped": step.stopped,
        "stop_reason": step.stop_reason, "tau_ext_nm": step.tau_ext_nm,
    }  # fmt: skip


def _state(c: NullspaceBalanceController) -> dict[str, Any]:
    b, sup, est = c.balance, c.supervisor, c.external_torque
    inner = getattr(est, "inner", est)
    comp = c._compensator
    state = {
        "q_cmd": c.q_cmd_rad, "x_d_now": c._x_d_now, "last_tilt": c._last_tilt,
        "kin.q": c.kinematics.q_rad, "x_alpha": b._obs_alpha._x, "x_beta": b._obs_beta._x,
        "x_d": b._x_d, "xd_dot": b._xd_dot, "u_prev": b._u_prev, "step_index": b._step_index,
        "clip_count": b.clip_count, "non_finite_count": b.non_finite_count,
        "predict_only": b.consecutive_predict_only,
        "used": (b._obs_alpha.last_measurement_used, b._obs_beta.last_measurement_used),
        "comp": None if comp is None else (tuple(comp._z0), tuple(comp._z1)),
        "estimate": est.estimate_nm, "r": inner._r, "sigma": inner._sigma,
        "t_prev": inner._t_prev, "rejected": inner.rejected_frames,
        "last_good": sup._last_good, "reason": sup.reason, "non_finite": sup._non_finite,
        "mode_counts": dict(c.mode_counts),
    }  # fmt: skip
    if est is not inner:
        state.update(
            offset=est._offset, q_learned=est._q_learned, learned=est.learned_count,
            startup=est._startup_count, ring=est._ring, rest_state=est._state,
        )  # fmt: skip
    return state


def _assert_same(a: dict[str, Any], b: dict[str, Any], where: str) -> None:
    assert a.keys() == b.keys()
    for key, value in a.items():
        other = b[key]
        if isinstance(value, np.ndarray) or isinstance(other, np.ndarray):
            assert isinstance(value, np.ndarray) and isinstance(other, np.ndarray), (where, key)
            assert value.dtype == other.dtype and value.shape == other.shape, (where, key)
            np.testing.assert_array_equal(value, other, err_msg=f"{where}: {key}")
        else:
            assert value == other or (value != value and other != other), (where, key)


def _counting(kernel: Callable[..., int], codes: Counter[int], force: dict[int, str]) -> Any:
    """`kernel`, counting its codes; at the replay's steps in `force` its float pack makes the
    IK ("ik") or the supervisor ("supervisor") refuse the step."""
    from nullspace_balance.controller import kernels as k

    calls = [0]

    def counted(*args: Any) -> int:
        which = force.get(calls[0])
        calls[0] += 1
        if which is not None:
            fpack = args[6].copy()
            if which == "ik":
                fpack[k.F_EQ_TOL] = -1.0  # no residual is accepted
            else:
                fpack[k.F_MAX_PREDICT] = -1.0  # the kernel's check says stale
            args = (*args[:6], fpack, *args[7:])
        code = kernel(*args)
        codes[code & 15] += 1
        return code

    return counted


@pytest.mark.acceptance
@pytest.mark.parametrize(("scenario", "duration_s", "overrides", "stop", "touch"), CASES)
def test_fused_step_equals_staged_step(
    monkeypatch: pytest.MonkeyPatch,
    scenario: str,
    duration_s: float,
    overrides: tuple[str, ...],
    stop: str,
    touch: bool,
) -> None:
    from nullspace_balance.controller import kernels as k

    frames = _record_frames(monkeypatch, scenario, duration_s)
    assert len(frames) > 150
    replay = _faulty(frames, stop)
    fused = _controller(overrides, replay[0], touch)
    if fused._fused is None:
        pytest.skip("libmujoco's functions not found: no fused step")
    staged = _controller(overrides, replay[0], touch)
    staged._fused = None
    codes: Counter[int] = Counter()
    force = {c: "ik" for c in range(130, 135)} | {c: "supervisor" for c in range(135, 140)}
    monkeypatch.setattr(k, "control_step", _counting(k.control_step, codes, force))
    for i, frame in enumerate(replay[1:]):
        where = f"{scenario} step {i}"
        for c in (fused, staged):  # between two steps: what the scenarios and the lab change
            if i == 60:  # a new equilibrium (the observers' estimates shift: new arrays)
                c.balance.set_equilibrium(c.balance.r0_xy_m + np.array([1e-3, -1e-3]))
            if i == 100:  # new LQR gains
                c.set_balance_weights([120.0, 1.0, 10.0, 1.0], 0.1)
        _assert_same(_step_fields(fused.step(frame)), _step_fields(staged.step(frame)), where)
        _assert_same(_state(fused), _state(staged), where)
    assert staged.fused_steps == staged.fused_partial_steps == 0
    assert fused.supervisor.stopped, fused.supervisor.reason
    n = len(replay) - 1
    assert fused.fused_steps == codes[k.DONE_PASSED] + codes[k.DONE_CLIPPED]
    assert codes[k.STAGED] >= 5, codes  # the injected faults
    partial = sum(codes[c] for c in (*range(k.REST, k.SUPERVISOR + 1), k.IK_SOLVE))
    # decided in one call but the faults, the stop and the forced fallbacks
    assert fused.fused_steps > n - 60, codes
    assert codes[k.IK_SOLVE] >= 5 and codes[k.SUPERVISOR] >= 6, codes
    assert fused.fused_partial_steps == partial
    stepper, reference = fused.ik._stepper, staged.ik._stepper
    if touch:  # the program ran in the fused kernel as often as in the staged IK
        assert stepper.native_program_steps == reference.native_program_steps > n - 60
        assert stepper.native_program_fallbacks == reference.native_program_fallbacks == 0


@pytest.mark.parametrize("touch", [False, True])
def test_first_step_is_fused_on_packs_filled_ahead(
    monkeypatch: pytest.MonkeyPatch, touch: bool
) -> None:
    """`reset` and `install` plan the IK's arrays and fill the kernel's packs: the first step
    after them is decided by the kernel, with nothing planned or filled inside it (no 0.2-0.5 ms
    first step)."""
    from nullspace_balance.ik.stepper import IkStepper
    from nullspace_balance.sim.plant import SimulatedRobot

    config = load_config(overrides=["performance.kernels=numba"])
    robot = SimulatedRobot(config, seed=0)
    controller = _controller((), robot.read(), touch)
    if controller._fused is None:
        pytest.skip("libmujoco's functions not found: no fused step")
    assert controller._fused_refs is not None and controller.ik._stepper._plan is not None

    def refused(*args: object) -> None:
        raise AssertionError("planned or filled inside the first step")

    monkeypatch.setattr(NullspaceBalanceController, "_fill_packs", refused)
    monkeypatch.setattr(IkStepper, "_plan_for", refused)
    robot.wait_for_next_cycle()
    step = controller.step(robot.read())
    assert controller.fused_steps == 1 and controller.fused_partial_steps == 0
    assert not step.stopped and np.all(np.isfinite(step.command.q_target_rad))


class _RefusedSample:
    """A device whose samples inside [t_on, t_off) are an ndarray subclass (`_obstacle_stager`
    and `_device_stager` refuse them: the Python writers decide those steps)."""

    def __init__(self, inner: Any, t_on_s: float, t_off_s: float) -> None:
        self.inner, self.t_on_s, self.t_off_s = inner, t_on_s, t_off_s

    def latest(self, t_s: float) -> Any:
        sample = self.inner.latest(t_s)
        if sample is None or not self.t_on_s <= t_s < self.t_off_s:
            return sample
        return dataclasses.replace(sample, value=sample.value.view(_Sub))


class _Sub(np.ndarray):
    pass


@pytest.mark.acceptance
def test_fused_interaction_step_equals_staged_step(monkeypatch: pytest.MonkeyPatch) -> None:
    """The interaction stack's program in the fused kernel (module text)."""
    from nullspace_balance.controller import kernels as k
    from nullspace_balance.devices.base import ScriptedDevice

    frames = _record_frames(monkeypatch, "interact", 3.2)
    replay = _faulty(frames, "reflex")
    t0 = replay[0].t_s
    n = len(replay) - 1
    T = 0.006

    def controller() -> NullspaceBalanceController:
        from nullspace_balance.sim.plant import SimulatedRobot

        config = load_config(overrides=["performance.kernels=numba"])
        c = NullspaceBalanceController(config, SimulatedRobot(config).description)
        c.reset(replay[0])
        center = c.kinematics.flange.p_world_m + np.array([0.08, 0.08, 0.0])
        twist = np.array([0.0, 0.02, 0.0, 0.0, 0.0, 0.0])
        teach = ScriptedDevice("teach", lambda t: twist, period_s=0.02, stop_s=t0 + 250 * T)
        tracker = ScriptedDevice(
            "tracker", lambda t: center + 1e-3 * t, period_s=0.01, start_s=t0 + 20 * T
        )
        refused = _RefusedSample(tracker, t0 + 150 * T, t0 + 160 * T)
        c.install(StackRequest(teach_device=teach, touch=True, tracker=refused))  # type: ignore[arg-type]
        return c

    fused = controller()
    if fused._fused is None:
        pytest.skip("libmujoco's functions not found: no fused step")
    staged = controller()
    staged._fused = None
    stepper, reference = fused.ik._stepper, staged.ik._stepper
    codes: Counter[int] = Counter()
    force = {c: "ik" for c in range(130, 135)} | {c: "supervisor" for c in range(135, 140)}
    monkeypatch.setattr(k, "control_step", _counting(k.control_step, codes, force))
    factors = set()
    for i, frame in enumerate(replay[1:]):
        where = f"interact step {i}"
        if i in (120, 121):  # a target 30 cm off: the HARD step is infeasible (SOFT or HOLD)
            for c in (fused, staged):
                c._x_d_now = c._x_d_now + np.array([0.3, 0.0])
        _assert_same(_step_fields(fused.step(frame)), _step_fields(staged.step(frame)), where)
        _assert_same(_state(fused), _state(staged), where)
        for a, b in zip(fused.ik.subtasks, staged.ik.subtasks, strict=True):
            for name in ("last_factor", "last_tau_ext_nm"):
                x, y = getattr(a, name, None), getattr(b, name, None)
                assert (x is None) == (y is None), (where, name)
                if x is not None:
                    np.testing.assert_array_equal(x, y, err_msg=f"{where}: {name}")
                    if name == "last_factor":
                        factors.add(float(x))
    assert stepper._program is not None and stepper._program[4]  # the obstacle query too
    assert fused.supervisor.stopped, fused.supervisor.reason
    assert len(factors) > 1  # the obstacle came near: the avoidance yielded
    assert fused.fused_steps == codes[k.DONE_PASSED] + codes[k.DONE_CLIPPED] > n - 80, codes
    assert codes[k.IK_SOLVE] >= 5 + 2 and codes[k.SUPERVISOR] >= 6, codes  # forced, infeasible
    assert codes[k.IK] >= 10, codes  # the refused samples: the IK's own step
    counts = fused.mode_counts
    assert counts["soft"] + counts["hold"] >= 2, counts  # the infeasible targets' checked solves
    # the program ran in the kernel (counted as in the staged IK); the refused steps fell back
    assert stepper.native_program_steps == reference.native_program_steps > n - 80
    assert stepper.native_program_fallbacks == reference.native_program_fallbacks >= 10
