"""The estimators' compiled steps (`sensing.kernels`, `[performance] kernels`): libmujoco called
from the kernels computes what the numpy path computes.

`momentum_step` does `_NominalDynamics.evaluate_into`'s MuJoCo calls (the same C functions on the
same MjData: bitwise the bindings' results) and `momentum_update`'s arithmetic, so it equals the
numba path without it bitwise and the numpy path (BLAS products) to round-off; the rest offset's
step (alone or in the same call, `momentum_rest_step`) and the inverse-dynamics estimator's step
(mj_inverse) do entry-wise arithmetic only: bit for bit. Non-finite frames are rejected untouched,
other inputs take the general path, and without libmujoco's functions the bindings' path runs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import mujoco
import numpy as np
import pytest

from nullspace_balance.config import EXACT_PLANT_OVERRIDES, Config, load_config
from nullspace_balance.model.build import build_model
from nullspace_balance.robot import JointCommand, SensorFrame
from nullspace_balance.sensing.external_torque import InverseDynamicsEstimator, MomentumObserver
from nullspace_balance.sensing.rest_offset import RestOffsetEstimator
from nullspace_balance.sim.plant import SimulatedRobot

pytest.importorskip("numba")

K_O_1_S = 50.0
PUSH_N = np.array([0.0, 20.0, 0.0])
PUSH_POINT_M = np.array([0.0, 0.1, 0.0])


@pytest.fixture(scope="module")
def locked() -> Config:
    return load_config(overrides=[*EXACT_PLANT_OVERRIDES, "pendulum.locked=true"])


@pytest.fixture(scope="module")
def nominal(locked: Config) -> mujoco.MjModel:
    return build_model(locked, rod_as_pivot_load=True)


@pytest.fixture(scope="module")
def frames(locked: Config) -> list[SensorFrame]:
    """A moving arm (0.2 rad at 0.5 Hz on joints 1, 2, 4), pushed from 0.3 s on, with dt jitter."""
    robot = SimulatedRobot(locked, seed=5)
    q_home = robot.truth().q_rad
    out = [robot.read()]
    T = locked.control.sample_time_s
    for k in range(200):
        t = (k + 1) * T
        q = q_home.copy()
        q[[0, 1, 3]] += 0.2 * min(t / 0.3, 1.0) * np.sin(np.pi * t)
        if t >= 0.3:
            robot.apply_force("push", "link4", PUSH_N, PUSH_POINT_M)
        robot.write(JointCommand(q))
        robot.wait_for_next_cycle()
        out.append(robot.read())
    # a repeated time stamp and a longer period: the dt fallback and K_d(dt) in the compiled step
    out[50] = dataclasses.replace(out[50], t_s=out[49].t_s)
    out[80] = dataclasses.replace(out[80], t_s=out[80].t_s + 0.003)
    return out


def _run(observer: MomentumObserver, frames: list[SensorFrame]) -> np.ndarray:
    observer.reset(frames[0])
    return np.array([observer.update(f) for f in frames[1:]])


def test_compiled_step_is_used(nominal: mujoco.MjModel) -> None:
    observer = MomentumObserver(nominal, 0.006, K_O_1_S, kernels="numba")
    assert observer._step_kernel is not None
    assert MomentumObserver(nominal, 0.006, K_O_1_S, kernels="python")._step_kernel is None


def test_compiled_step_equals_numpy_path(
    nominal: mujoco.MjModel, frames: list[SensorFrame]
) -> None:
    numpy_path = _run(MomentumObserver(nominal, 0.006, K_O_1_S, kernels="python"), frames)
    compiled = _run(MomentumObserver(nominal, 0.006, K_O_1_S, kernels="numba"), frames)
    assert np.max(np.abs(numpy_path)) > 1.0  # the push and the motion: a real signal
    scale = np.max(np.abs(numpy_path))
    np.testing.assert_allclose(compiled, numpy_path, rtol=0, atol=1e-10 * scale)


def test_compiled_step_equals_kernel_without_native_bitwise(
    nominal: mujoco.MjModel, frames: list[SensorFrame]
) -> None:
    """The MuJoCo calls from the kernel give the bindings' values bit for bit."""
    plain = MomentumObserver(nominal, 0.006, K_O_1_S, kernels="numba")
    plain._step_kernel = None  # `momentum_update` after the bindings' calls
    compiled = MomentumObserver(nominal, 0.006, K_O_1_S, kernels="numba")
    assert np.array_equal(_run(compiled, frames), _run(plain, frames))
    for name in ("_sigma", "_r", "_bias_prev", "_m_prev", "_qd_prev", "_p0"):
        assert np.array_equal(getattr(compiled, name), getattr(plain, name)), name
    assert compiled._t_prev == plain._t_prev


def test_without_libmujoco_functions_the_bindings_path_runs(
    monkeypatch: pytest.MonkeyPatch, nominal: mujoco.MjModel, frames: list[SensorFrame]
) -> None:
    import nullspace_balance.native as native

    monkeypatch.setattr(native, "mujoco_c", lambda: None)
    fallback = MomentumObserver(nominal, 0.006, K_O_1_S, kernels="numba")
    monkeypatch.undo()
    assert fallback._step_kernel is None and fallback._kernel is not None
    compiled = MomentumObserver(nominal, 0.006, K_O_1_S, kernels="numba")
    assert np.array_equal(_run(fallback, frames), _run(compiled, frames))


def _with(frame: SensorFrame, field: str, value: object) -> SensorFrame:
    return dataclasses.replace(frame, **{field: value})


@pytest.mark.parametrize("field", ["q_rad", "qd_rad_s", "tau_sensed_nm", "t_s"])
def test_compiled_step_rejects_non_finite_frames_untouched(
    nominal: mujoco.MjModel, frames: list[SensorFrame], field: str
) -> None:
    """A non-finite entry anywhere: the last estimate held, counted, no state changed; then the
    same as an observer that never saw the frame."""
    compiled = MomentumObserver(nominal, 0.006, K_O_1_S, kernels="numba")
    reference = MomentumObserver(nominal, 0.006, K_O_1_S, kernels="numba")
    compiled.reset(frames[0])
    reference.reset(frames[0])
    for f in frames[1:60]:
        compiled.update(f)
        reference.update(f)
    if field == "t_s":
        bad = _with(frames[60], field, float("inf"))
    else:
        values = np.array(getattr(frames[60], field))
        values[3] = np.nan
        bad = _with(frames[60], field, values)
    held = compiled.update(bad)
    assert np.array_equal(held, reference.estimate_nm) and compiled.rejected_frames == 1
    for f in frames[61:]:
        assert np.array_equal(compiled.update(f), reference.update(f))


def test_other_inputs_take_the_general_path(
    nominal: mujoco.MjModel, frames: list[SensorFrame]
) -> None:
    """A list (the general path's conversions) and a strided view (the kernel's other layout):
    the estimate of the plain float64 arrays; the compiled step resumes afterwards."""
    compiled = MomentumObserver(nominal, 0.006, K_O_1_S, kernels="numba")
    reference = MomentumObserver(nominal, 0.006, K_O_1_S, kernels="numba")
    compiled.reset(frames[0])
    reference.reset(frames[0])
    for k, f in enumerate(frames[1:], start=1):
        expected = reference.update(f)
        if k % 3 == 0:
            g = _with(f, "tau_sensed_nm", f.tau_sensed_nm.tolist())
        elif k % 3 == 1:
            qd = np.zeros(2 * f.qd_rad_s.size)
            qd[::2] = f.qd_rad_s
            g = _with(f, "qd_rad_s", qd[::2])
        else:
            g = f
        np.testing.assert_allclose(compiled.update(g), expected, rtol=0, atol=1e-12)


def _rest_script() -> list[tuple[np.ndarray, SensorFrame]]:
    """Start-up while moving, rests, a push at rest, moves, non-finite and odd frames, rests."""
    rng = np.random.default_rng(2)
    out: list[tuple[np.ndarray, SensorFrame]] = []
    q = np.zeros(7)
    for k in range(900):
        phase = k // 50
        speed = 0.3 if phase in (0, 5, 11) else 0.01 * rng.standard_normal()
        if phase in (5, 11):
            q = q + 0.01
        raw = np.full(7, 4.0) + 0.05 * rng.standard_normal(7) + (3.0 if phase in (3, 4) else 0.0)
        qd = np.full(7, speed)
        q_k: object = q + 1e-4 * rng.standard_normal(7)
        if k in (300, 420):
            qd = qd.copy()
            qd[2] = np.nan
        if k in (310, 615):
            q_k = np.array(q_k)
            q_k[1] = np.inf  # type: ignore[index]
        if 700 <= k < 760 and k % 2:
            q_k = list(np.asarray(q_k))  # a list: the general path
        frame = SensorFrame(
            t_s=k * 0.006, q_rad=q_k, qd_rad_s=qd, tau_sensed_nm=np.zeros(7),  # type: ignore[arg-type]
            tilt_rad=np.zeros(2), tilt_fresh=True,
        )  # fmt: skip
        out.append((raw, frame))
    return out


def test_rest_offset_compiled_step_equals_numpy_path_bitwise(replay_estimator: type) -> None:
    """The same learner decisions and values bit for bit (the subtraction and the window's mean,
    `learn_window` in the kernel, `np.mean` on the numpy path, are the only arithmetic)."""
    from nullspace_balance.sensing.rest_offset import RestOffsetEstimator, RestOffsetSettings

    settings = RestOffsetSettings(window_s=0.3, speed_rad_s=0.05, relearn_rad=0.05)
    script = _rest_script()
    runs = {}
    for kernels in ("python", "numba"):
        est = RestOffsetEstimator(
            replay_estimator([s[0] for s in script]), settings, 0.006, kernels=kernels
        )
        assert (est._kernel is not None) == (kernels == "numba")
        est.reset(script[0][1])
        out = [est.update(frame) for _, frame in script[1:]]
        runs[kernels] = (np.array(out), est)
    (a, pa), (b, nb) = runs["python"], runs["numba"]
    assert np.array_equal(a, b)
    assert pa.learned_count == nb.learned_count >= 4  # start-up, first rest, two new poses
    assert np.array_equal(pa.offset_nm, nb.offset_nm)
    assert np.array_equal(np.asarray(pa.q_learned_rad), np.asarray(nb.q_learned_rad))
    assert np.array_equal(pa._state, nb._state) and np.array_equal(pa._ring, nb._ring)


def test_learn_window_is_numpy_mean_of_the_rows_oldest_first_bitwise() -> None:
    """The kernel's window mean = `RestOffsetEstimator._window_mean` (np.mean over the rows from
    the oldest, row `head`, on) bit for bit, a column of -0.0 too; the pose copied, the offset no longer
    provisional, one more offset counted."""
    from nullspace_balance.sensing import kernels as k

    rng = np.random.default_rng(3)
    for rows in (1, 2, 9, 50, 333):
        for head in {0, 1, rows // 2, rows - 1}:
            ring = rng.normal(size=(rows, 7)) * 10.0 ** rng.uniform(-3, 3, size=7)
            ring[:, 6] = -0.0
            q = rng.normal(size=7)
            offset, q_learned = np.full(7, np.nan), np.zeros(7)
            state = np.array([rows, head, 1.0, 0.05, 0.05, 2.0])
            k.learn_window(ring, head, q, q_learned, offset, state)
            expected = np.mean(np.concatenate((ring[head:], ring[:head])), axis=0)
            assert offset.tobytes() == expected.tobytes(), (rows, head)
            assert np.array_equal(q_learned, q)
            assert state[k.S_PROVISIONAL] == 0.0 and state[k.S_LEARNED] == 3.0


def _inverse_dynamics(nominal: mujoco.MjModel, kernels: str) -> InverseDynamicsEstimator:
    return InverseDynamicsEstimator(nominal, 0.006, 15.0, kernels=kernels)


def test_inverse_dynamics_compiled_step_equals_numpy_path_bitwise(
    nominal: mujoco.MjModel, frames: list[SensorFrame]
) -> None:
    """Entry-wise arithmetic only (the low-passes, the trapezoid of b) and the same mj_inverse on
    the same data: bit for bit."""
    compiled = _inverse_dynamics(nominal, "numba")
    assert compiled._step_kernel is not None
    assert _inverse_dynamics(nominal, "python")._step_kernel is None
    numpy_path = _inverse_dynamics(nominal, "python")
    a, b = _run(numpy_path, frames), _run(compiled, frames)  # type: ignore[arg-type]
    assert np.max(np.abs(a)) > 1.0
    assert np.array_equal(a, b)
    for name in ("_qd_prev", "_bias_prev", "_estimate"):
        assert np.array_equal(getattr(numpy_path, name), getattr(compiled, name)), name
    for lp in ("_acc_lp", "_meas_lp"):
        for z in ("_z1", "_z2"):
            x, y = getattr(getattr(numpy_path, lp), z), getattr(getattr(compiled, lp), z)
            assert np.array_equal(x, y), (lp, z)


@pytest.mark.parametrize("field", ["q_rad", "tau_sensed_nm", "t_s"])
def test_inverse_dynamics_compiled_step_rejects_and_falls_back(
    nominal: mujoco.MjModel, frames: list[SensorFrame], field: str
) -> None:
    """A non-finite frame: held, counted, nothing changed; a list: the general path; the same as
    the numpy path throughout."""
    compiled, reference = _inverse_dynamics(nominal, "numba"), _inverse_dynamics(nominal, "python")
    compiled.reset(frames[0])
    reference.reset(frames[0])
    for k, f in enumerate(frames[1:], start=1):
        if k == 60:
            if field == "t_s":
                bad = _with(f, field, float("nan"))
            else:
                values = np.array(getattr(f, field))
                values[0] = np.inf
                bad = _with(f, field, values)
            assert np.array_equal(compiled.update(bad), reference.update(bad))
            assert compiled.rejected_frames == reference.rejected_frames == 1
        g = _with(f, "q_rad", f.q_rad.tolist()) if k % 4 == 0 else f
        assert np.array_equal(compiled.update(g), reference.update(f))


@pytest.fixture(scope="module")
def rest_frames(locked: Config) -> list[SensorFrame]:
    """Held at home 1.2 s, moved for 0.6 s, held 1.2 s (pushed from 2.4 s); a NaN torque, a NaN
    velocity and an infinite encoder while held; some frames with list arrays."""
    robot = SimulatedRobot(locked, seed=7)
    q_home = robot.truth().q_rad.copy()
    q_other = q_home + np.array([0.2, 0.15, 0.1, -0.2, 0.1, 0.1, 0.0])
    T = locked.control.sample_time_s
    out = [robot.read()]
    for k in range(500):
        t = (k + 1) * T
        s = min(max((t - 1.2) / 0.6, 0.0), 1.0)
        if t >= 2.4:
            robot.apply_force("push", "link4", PUSH_N, PUSH_POINT_M)
        robot.write(JointCommand(q_home + s * s * (3 - 2 * s) * (q_other - q_home)))
        robot.wait_for_next_cycle()
        out.append(robot.read())
    for k, field in ((150, "tau_sensed_nm"), (160, "qd_rad_s"), (170, "q_rad"), (420, "qd_rad_s")):
        values = np.array(getattr(out[k], field))
        values[4] = np.nan if field != "q_rad" else np.inf
        out[k] = _with(out[k], field, values)
    for k in range(330, 345):
        out[k] = _with(out[k], "qd_rad_s", out[k].qd_rad_s.tolist())
    return out


def _fused_separate_numpy(
    make: Callable[[str], RestOffsetEstimator], rest_frames: list[SensorFrame]
) -> tuple[RestOffsetEstimator, RestOffsetEstimator, RestOffsetEstimator, list[np.ndarray]]:
    """Three rest-offset estimators run on `rest_frames`: the fused compiled call (its statuses
    counted: it ran, learned a window inside the call and fell back), the two compiled steps one
    after the other, and the numpy path; with their estimates per frame."""
    fused, separate, numpy_path = make("numba"), make("numba"), make("python")
    assert fused._fused is not None and numpy_path._fused is None
    separate._fused = None
    statuses: list[int] = []
    learned_in_call = []
    call = fused._fused

    def counted(frame: SensorFrame, pack: np.ndarray) -> int:
        before = fused.learned_count
        statuses.append(call(frame, pack))
        learned_in_call.append(fused.learned_count - before)
        return statuses[-1]

    fused._fused = counted
    runs = []
    for est in (fused, separate, numpy_path):
        est.reset(rest_frames[0])
        runs.append(np.array([est.update(f) for f in rest_frames[1:]]))
    assert statuses.count(0) > 300 and statuses.count(-1) >= 15
    assert sum(learned_in_call) >= 2 and set(learned_in_call) == {0, 1}  # windows learned inside
    return fused, separate, numpy_path, runs


def test_observer_and_rest_offset_in_one_call(
    nominal: mujoco.MjModel, rest_frames: list[SensorFrame]
) -> None:
    """`momentum_rest_step` (one call) = the two compiled steps one after the other, bit for bit;
    = the numpy path to round-off; the same offsets learned and frames rejected."""
    from nullspace_balance.sensing.rest_offset import RestOffsetEstimator, RestOffsetSettings

    settings = RestOffsetSettings(window_s=0.3, speed_rad_s=0.05, relearn_rad=0.05)

    def make(kernels: str) -> RestOffsetEstimator:
        observer = MomentumObserver(nominal, 0.006, K_O_1_S, kernels=kernels)
        return RestOffsetEstimator(observer, settings, 0.006, kernels=kernels)

    fused, separate, numpy_path, runs = _fused_separate_numpy(make, rest_frames)
    assert np.array_equal(runs[0], runs[1])
    scale = np.max(np.abs(runs[2]))
    assert scale > 1.0  # the push
    np.testing.assert_allclose(runs[0], runs[2], rtol=0, atol=1e-10 * scale)
    assert fused.learned_count == separate.learned_count == numpy_path.learned_count >= 3
    assert fused.rejected_frames == numpy_path.rejected_frames == 4
    assert np.array_equal(fused.offset_nm, separate.offset_nm)
    np.testing.assert_allclose(fused.offset_nm, numpy_path.offset_nm, rtol=0, atol=1e-10 * scale)


def test_inverse_dynamics_kernel_is_loaded_by_its_owner(nominal: mujoco.MjModel) -> None:
    """Constructing the estimator loads its kernel (tests/scenarios/test_kernel_warm_up.py checks
    `sensing.kernels`, whose kernels the default momentum estimator loads)."""
    from nullspace_balance.sensing.inverse_kernels import inverse_dynamics_step

    _inverse_dynamics(nominal, "numba")
    assert inverse_dynamics_step.signatures


def test_inverse_dynamics_and_rest_offset_in_one_call(
    nominal: mujoco.MjModel, rest_frames: list[SensorFrame]
) -> None:
    """`inverse_kernels.inverse_rest_step` (one call) = the two compiled steps one after the other
    = the numpy path, bit for bit (entry-wise arithmetic and mj_inverse on the same data); the same
    offsets learned and frames rejected; the fused call runs (and falls back on list frames)."""
    from nullspace_balance.sensing.rest_offset import RestOffsetEstimator, RestOffsetSettings

    settings = RestOffsetSettings(window_s=0.3, speed_rad_s=0.05, relearn_rad=0.05)

    def make(kernels: str) -> RestOffsetEstimator:
        return RestOffsetEstimator(
            _inverse_dynamics(nominal, kernels), settings, 0.006, kernels=kernels
        )

    fused, separate, numpy_path, runs = _fused_separate_numpy(make, rest_frames)
    assert np.max(np.abs(runs[2])) > 1.0  # the push
    assert np.array_equal(runs[0], runs[1])
    assert np.array_equal(runs[0], runs[2])
    assert fused.learned_count == separate.learned_count == numpy_path.learned_count >= 3
    assert fused.rejected_frames == separate.rejected_frames == numpy_path.rejected_frames == 4
    assert np.array_equal(fused.offset_nm, numpy_path.offset_nm)
    assert np.array_equal(fused.inner.estimate_nm, numpy_path.inner.estimate_nm)


def test_nominal_inverse_without_sensors_equals_mj_inverse_bitwise(
    nominal: mujoco.MjModel,
) -> None:
    """The inverse-dynamics estimator's mj_inverseSkip(m, d, mjSTAGE_NONE, skipsensor=1) (both
    paths) gives mj_inverse's qfrc_inverse, qfrc_bias and qfrc_passive bit for bit: random states
    of the nominal model, joint limits among them."""
    from nullspace_balance.sensing.external_torque import _NominalDynamics

    dyn = _NominalDynamics(nominal)
    reference = mujoco.MjData(nominal)
    rng = np.random.default_rng(1)
    lo, hi = nominal.jnt_range[:, 0], nominal.jnt_range[:, 1]
    limits = 0
    n = dyn.index.n_joints
    dof = dyn.index.arm_dof
    for _ in range(1000):
        q = nominal.qpos0 + rng.uniform(-3.0, 3.0, nominal.nq) * (rng.random() < 0.5)
        if rng.random() < 0.3:
            q = np.clip(q, lo - 0.05, hi + 0.05)
        qd = 2.0 * rng.standard_normal(nominal.nv)
        qdd = 50.0 * rng.standard_normal(n)
        dyn.data.qpos[:] = reference.qpos[:] = q
        dyn.data.qvel[:] = reference.qvel[:] = qd
        tau_nom, bias = dyn.inverse(qdd)
        reference.qacc[:] = 0.0
        reference.qacc[dof] = qdd
        mujoco.mj_inverse(nominal, reference)
        assert np.array_equal(tau_nom.view(np.int64), reference.qfrc_inverse[dof].view(np.int64))
        ref_bias = reference.qfrc_bias[dof] - reference.qfrc_passive[dof]
        assert np.array_equal(bias.view(np.int64), ref_bias.view(np.int64))
        limits += reference.nl > 0
    assert limits > 50
