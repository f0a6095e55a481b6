"""The interaction subtasks' rows in the native IK step (`ik.kernels.interaction_rows`) equal
their `write_rows` (eq. 19-28).

Two `RedundantIk` with the same stack shape step side by side on the same configurations,
targets, torque estimates and devices: one takes the native step with the subtasks' program
(`IkStepper._plan_program`: the rows, the obstacle query and daqp in one kernel call, inputs
staged by `IkStepper._stage_inputs`), the other the native step with the subtasks' Python
`write_rows` between two kernel calls (the path the program replaces, which stays). Every step's
rows W, Ws, the step dq, the touch's low-pass state and the wrappers' outputs must be equal bit
for bit, through inactive, yielding, paused, stale-device and no-obstacle steps; the counters
show which path ran.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from nullspace_balance.config import Config, load_config
from nullspace_balance.controller.ik_stage import RedundantIk
from nullspace_balance.controller.stack import StackRequest, build_stack
from nullspace_balance.devices.base import DeviceSample, ScriptedDevice
from nullspace_balance.ik.subtasks import TouchYield, YieldToAvoidance
from nullspace_balance.kernels import numba_available
from nullspace_balance.native import mujoco_c
from nullspace_balance.robot import RobotDescription, SensorFrame

pytestmark = pytest.mark.skipif(
    not numba_available() or mujoco_c() is None, reason="the native step needs numba, libmujoco"
)

T_S = 0.006
STEPS = 160


@dataclass(frozen=True, eq=False)
class ListTracker:
    """A tracker whose samples are not float64 arrays from `start_s` on (the stager refuses
    them: the Python writers decide those steps)."""

    name: str
    inner: ScriptedDevice
    start_s: float

    def latest(self, t_s: float) -> DeviceSample | None:
        sample = self.inner.latest(t_s)
        if sample is None or t_s < self.start_s:
            return sample
        return DeviceSample(sample.t_s, sample.value.astype(np.float32))


def _config(*extra: str) -> Config:
    return load_config(
        overrides=["interaction.joint_limit_weight=0.05", "performance.kernels=numba", *extra]
    )


def _description(config: Config) -> RobotDescription:
    from nullspace_balance.sim.plant import SimulatedRobot

    return SimulatedRobot(config).description


def _frame(t_s: float, n: int) -> SensorFrame:
    z = np.zeros(n)
    return SensorFrame(t_s, z, z, z, np.zeros(2), False)


def _ik(config: Config, description: RobotDescription, q0: np.ndarray,
        request: StackRequest, python_writers: bool) -> RedundantIk:  # fmt: skip
    ik = RedundantIk(config, description)
    if python_writers:  # the native step with the subtasks' write_rows in Python
        ik._stepper._plan_program = lambda *args: None  # type: ignore[method-assign]
    ik.reset(q0)
    ik.subtasks = build_stack(config, ik.kinematics, description, request)
    ik.tracker = request.tracker
    return ik


def _obstacle_path(p_elbow_m: np.ndarray, k: int) -> Callable[[float], np.ndarray]:
    """k obstacles moving around the elbow: inside d0 (yielding, down to a factor 0), beyond it."""

    def positions(t_s: float) -> np.ndarray:
        rows = []
        for i in range(k):
            r = 0.08 + 0.3 * (0.5 + 0.5 * math.sin(9.0 * t_s + 2.0 * i))
            a = 3.0 * t_s + 1.7 * i
            rows.append(p_elbow_m + np.array([r * math.cos(a), r * math.sin(a), 0.02 * i]))
        return np.array(rows)

    return positions


CASES = {
    # every subtask, touch paused while the teach device is fresh; the teach device falls
    # silent at 0.3 s (stale: the command holds the frame, touch resumes), the tracker at 0.6 s
    # (no obstacles: avoidance inactive, nothing yields)
    "paused_stale": dict(pause=True, teach_stop_s=0.3, tracker_stop_s=0.6, obstacles=1),
    # command and touch yield to two obstacles (the factor between 0 and 1)
    "yielding": dict(pause=False, teach_stop_s=math.inf, tracker_stop_s=math.inf, obstacles=2),
    # no tracker: no avoidance and no wrappers in the stack
    "no_tracker": dict(pause=False, teach_stop_s=math.inf, tracker_stop_s=None, obstacles=0),
    # the teach device starts late (no sample: stale), no touch estimate on some steps
    "late_teach": dict(
        pause=True, teach_stop_s=math.inf, tracker_stop_s=math.inf, obstacles=1, teach_start_s=0.25
    ),
    # non-finite samples now and then (`fresh_value`: stale): the teach device's twist, the
    # tracker's positions
    "non_finite": dict(
        pause=True, teach_stop_s=math.inf, tracker_stop_s=math.inf, obstacles=2, nan=True
    ),
    # avoidance only, no wrappers (avoidance has no priority)
    "avoid_only": dict(
        pause=False, teach_stop_s=None, tracker_stop_s=math.inf, obstacles=1, touch=False
    )
    | {"priority": False},
}


def _request(ik: RedundantIk, case: dict[str, object], tracker_type: str = "") -> StackRequest:
    kin = ik.kinematics
    kin.update(ik.q_cmd_rad)
    p_elbow = kin.data.site_xpos[kin.index.elbow_site].copy()
    teach = None
    nan = bool(case.get("nan", False))

    def twist(t_s: float) -> np.ndarray:
        value = np.array([0.01, 0.03 * math.sin(5.0 * t_s), -0.01, 0.1, 0.0, 0.2])
        if nan and math.sin(17.0 * t_s) > 0.5:
            value[3] = math.nan
        return value

    if case["teach_stop_s"] is not None:
        teach = ScriptedDevice(
            "teach",
            twist,
            period_s=0.012,
            start_s=float(case.get("teach_start_s", 0.0)),  # type: ignore[arg-type]
            stop_s=float(case["teach_stop_s"]),  # type: ignore[arg-type]
        )
    tracker = None
    if case["tracker_stop_s"] is not None:
        k = int(case["obstacles"])  # type: ignore[call-overload]
        path = _obstacle_path(p_elbow, k)

        def positions(t_s: float) -> np.ndarray:
            value = path(t_s)
            if nan and math.cos(13.0 * t_s) > 0.6:
                value[-1, 2] = math.inf
            return value

        scripted = ScriptedDevice("tracker", positions, period_s=0.012,
                                  stop_s=float(case["tracker_stop_s"]))  # type: ignore[arg-type]  # fmt: skip
        tracker = ListTracker("tracker", scripted, 0.45) if tracker_type == "list" else scripted
    return StackRequest(
        teach_device=teach,
        touch=bool(case.get("touch", True)),
        tracker=tracker,
        pause_touch_while_teaching=bool(case["pause"]),
    )


def _states(ik: RedundantIk, tau: np.ndarray | None, seen: set[str]) -> None:
    """Which states this step's rows show (from the Python writers' side)."""
    plan = ik._stepper._plan
    assert plan is not None
    for s, wA, wa in plan.writers:
        name = str(getattr(s, "name", ""))
        base = name.split("_")[0]
        if base in ("avoid", "command", "touch"):
            seen.add(f"{base}_{'rows' if np.any(wA != 0.0) else 'zero'}")
            if base == "command" and np.any(wA != 0.0):
                seen.add(f"command_{'moving' if np.any(wa != 0.0) else 'holding'}")
            if base == "touch" and tau is not None and not np.any(wA != 0.0):
                seen.add("touch_zero_with_estimate")  # paused, or yielded to a factor 0
        if isinstance(s, YieldToAvoidance):
            f = s.last_factor
            seen.add("factor_one" if f == 1.0 else "factor_zero" if f == 0.0 else "factor_partial")


def _run_pair(
    case_name: str,
    tracker_type: str = "",
    seen: set[str] | None = None,
    tabulate_until_s: float | None = None,
    before_step: Callable[[int, RedundantIk, StackRequest], None] | None = None,
) -> tuple[RedundantIk, RedundantIk]:
    case = CASES[case_name]
    extra = () if case.get("priority", True) else ("interaction.avoidance_has_priority=false",)
    config = _config(*extra)
    description = _description(config)
    n = description.n_joints
    q0 = np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.9, 0.0])[:n]
    native = _ik(config, description, q0, StackRequest(), python_writers=False)
    python = _ik(config, description, q0, StackRequest(), python_writers=True)
    request = _request(native, case, tracker_type)
    requests = [request, request]
    if tabulate_until_s is not None:  # the native stepper's devices tabulated, the other's not
        teach, tracker = request.teach_device, request.tracker
        requests[0] = dataclasses.replace(
            request,
            teach_device=teach.tabulated(tabulate_until_s) if teach is not None else None,  # type: ignore[attr-defined]
            tracker=tracker.tabulated(tabulate_until_s) if tracker is not None else None,  # type: ignore[attr-defined]
        )
    for ik, req in zip((native, python), requests, strict=True):
        ik.subtasks = build_stack(config, ik.kinematics, description, req)
        ik.tracker = req.tracker
    rng = np.random.default_rng(7)
    p0 = native.flange_position(q0)
    for k in range(STEPS):
        t_s = k * T_S
        q = q0 + rng.normal(0.0, 0.05, n)  # a recorded-like configuration near the start
        native.q_cmd_rad = q.copy()
        python.q_cmd_rad = q.copy()
        x_d = p0[:2] + rng.normal(0.0, 0.002, 2)
        v = rng.normal(0.0, 0.01, 2)
        # the estimate: none on some steps, below and beyond the dead-band
        tau = None if k % 7 == 3 else rng.normal(0.0, 3.0, n)
        frame = _frame(t_s, n)
        if before_step is not None:
            before_step(k, native, request)
        if k == STEPS // 2:  # `TouchYield.reset` makes new low-pass arrays: re-pointed
            for s in (*native.subtasks, *python.subtasks):
                s.reset()
        a = native.step(frame, x_d, v, tau)
        b = python.step(frame, x_d, v, None if tau is None else tau.copy())
        plan_a, plan_b = native._stepper._plan, python._stepper._plan
        assert plan_a is not None and plan_b is not None
        np.testing.assert_array_equal(plan_a.W, plan_b.W, err_msg=f"{case_name} step {k}: W")
        np.testing.assert_array_equal(plan_a.Ws, plan_b.Ws, err_msg=f"{case_name} step {k}: Ws")
        np.testing.assert_array_equal(a.dq_rad, b.dq_rad, err_msg=f"{case_name} step {k}: dq")
        assert a.mode == b.mode
        if seen is not None:
            _states(python, tau, seen)
        for s, r in zip(native.subtasks, python.subtasks, strict=True):
            if isinstance(s, YieldToAvoidance):
                assert s.last_factor == r.last_factor, (case_name, k, s.name)  # type: ignore[attr-defined]
                assert type(s.last_factor) is float
            leaf, other = s, r
            while hasattr(leaf, "inner"):
                leaf, other = leaf.inner, other.inner  # type: ignore[attr-defined]
            if isinstance(leaf, TouchYield):
                assert isinstance(other, TouchYield)
                np.testing.assert_array_equal(leaf._a, other._a)
                np.testing.assert_array_equal(leaf.last_tau_ext_nm, other.last_tau_ext_nm)
    return native, python


@pytest.mark.parametrize("case_name", sorted(CASES))
def test_native_rows_equal_write_rows(case_name: str) -> None:
    """Bit for bit, every step; the program ran every step, the other stepper never."""
    native, python = _run_pair(case_name)
    assert native._stepper._stage_inputs  # the per-step inputs are staged by Python
    assert native._stepper._fused and native._stepper._program is not None
    assert native._stepper.native_program_steps == STEPS
    assert native._stepper.native_program_fallbacks == 0
    assert python._stepper.native_program_steps == 0
    assert python._stepper._program is None and not python._stepper._fused


EXPECTED = {
    "paused_stale": {
        "touch_rows",
        "touch_zero_with_estimate",
        "command_moving",
        "command_holding",
        "avoid_rows",
        "avoid_zero",
        "factor_one",
    },
    "yielding": {"touch_rows", "avoid_rows", "factor_partial", "factor_zero", "factor_one"},
    "no_tracker": {"touch_rows", "command_moving"},  # no avoidance, no wrappers
    "late_teach": {"touch_rows", "touch_zero_with_estimate", "command_holding", "command_moving"},
    "avoid_only": {"avoid_rows", "avoid_zero"},
    "non_finite": {
        "command_moving",
        "command_holding",
        "touch_rows",
        "avoid_rows",
        "avoid_zero",
        "factor_one",
    },
}


@pytest.mark.parametrize("case_name", sorted(CASES))
def test_the_cases_reach_their_states(case_name: str) -> None:
    """The cases are not vacuous: the rows they were compared on were active, zero, yielding
    (0 < factor < 1, 0), paused and stale as the case says."""
    seen: set[str] = set()
    _run_pair(case_name, seen=seen)
    assert EXPECTED[case_name] <= seen, (case_name, sorted(seen))


@pytest.mark.parametrize("case_name", sorted(CASES))
def test_tabulated_devices_stage_the_same_inputs(case_name: str) -> None:
    """The native stepper's teach device and tracker tabulated up to 0.7 s (`ScriptedDevice.
    tabulated`; the run lasts 0.96 s), the Python writers' computing every sample: the same rows
    bit for bit every step; the tabulated stagers (`_tabulated_device`, `_tabulated_obstacles`)
    staged the steps of the table and handed the later ones to the general stagers."""
    native, _ = _run_pair(case_name, tabulate_until_s=0.7)
    stepper = native._stepper
    assert stepper.native_program_steps == STEPS
    assert stepper.native_program_fallbacks == 0
    counts = [getattr(s, "tabulated_steps", None) for s in stepper._stage_inputs]
    tabulated = [c[0] for c in counts if c is not None]
    case = CASES[case_name]
    devices = (case["teach_stop_s"] is not None) + (case["tracker_stop_s"] is not None)
    assert len(tabulated) == devices
    for steps in tabulated:  # the table's steps (to 0.7 s + one period), fresh ones only
        assert 0 < steps <= round((0.7 + 0.012) / T_S) + 1 < STEPS
    # the fused control step stages with the same stagers (`fused_stage`)
    staged = [s for s in stepper._pre_stage if hasattr(s, "tabulated_steps")]
    assert len(staged) == devices


def test_a_tracker_swapped_in_and_out_of_the_table() -> None:
    """The native stepper's tracker replaced by the untabulated one from step 40 to 80 (the
    same samples; `IkStepper` keeps its plan): those steps take the general stager, the others
    the table's; the rows equal the Python writers' bit for bit throughout."""
    tabulated: list[object] = []

    def swap(k: int, native: RedundantIk, request: StackRequest) -> None:
        if k == 0:
            tabulated.append(native.tracker)
        native.tracker = request.tracker if 40 <= k < 80 else tabulated[0]  # type: ignore[assignment]

    native, _ = _run_pair("yielding", tabulate_until_s=10.0, before_step=swap)
    stepper = native._stepper
    assert stepper.native_program_steps == STEPS and stepper.native_program_fallbacks == 0
    (obstacles,) = [s for s in stepper._stage_inputs if "obstacles" in s.__qualname__]
    assert obstacles.tabulated_steps[0] == STEPS - 40  # type: ignore[attr-defined]


def test_refused_inputs_fall_back_to_the_python_writers() -> None:
    """A tracker sample that is not float64 (from 0.45 s on): those steps take the Python
    writers (counted), with the same rows as the other stepper."""
    native, _ = _run_pair("yielding", tracker_type="list")
    stepper = native._stepper
    fallbacks = stepper.native_program_fallbacks
    assert 0 < fallbacks < STEPS
    assert stepper.native_program_steps + fallbacks == STEPS


def test_default_stack_stages_nothing() -> None:
    """The default stack (minimum norm, height hold): the kernel writes every row itself, no
    inputs to stage, no program."""
    config = load_config(overrides=["performance.kernels=numba"])
    description = _description(config)
    q0 = np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.9, 0.0])
    ik = _ik(config, description, q0, StackRequest(), python_writers=False)
    p0 = ik.flange_position(q0)
    ik.step(_frame(0.0, 7), p0[:2], np.zeros(2), np.zeros(7))
    stepper = ik._stepper
    assert stepper._fused and stepper._stage_inputs == () and stepper._program is None
    assert stepper.native_program_steps == 0
