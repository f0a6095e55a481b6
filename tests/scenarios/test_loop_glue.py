"""The closed loop's per-step work around the control step, on its fast paths: the compiled row
writer (`loop_kernels.truth_into_row`) = the numpy row writer, the in-place extra columns
(`ExtraColumns`) = the per-step dict of an `ExtraLog` (the same columns, order, values, CSV), the
shadow estimator's fused kernel = its two-step and numpy paths, the precomputed obstacle script =
`obstacle_position` (and the tabulated devices' staging ran): bit for bit, on a real `interact` run (push, teach device, moving obstacle)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.errors import LogFormatError
from nullspace_balance.log import CsvLogStream, LogRow, TimeSeriesLog
from nullspace_balance.robot import SensorFrame
from nullspace_balance.scenarios import closed_loop as cl
from nullspace_balance.scenarios import interaction as inter
from nullspace_balance.scenarios.base import RunRequest
from nullspace_balance.scenarios.closed_loop import ExtraColumns, run_closed_loop

_ROW_WRITER = cl.row_writer


class _BothWriters:
    """The compiled row writer and the numpy one on the same steps (alternating which runs first),
    compared bit for bit on the row's own signals."""

    def __init__(self, *args: Any) -> None:
        robot, controller, row, _kernels, p0, R0, fall_rad, distance = args
        self.compiled = _ROW_WRITER(*args)
        self.width = sum(cl._signal_layout(robot.description.n_joints).values())
        self.numpy_row = LogRow(row.layout, row.capacity)
        self.numpy = cl._RowWriter(robot, controller, self.numpy_row, p0, R0, fall_rad, distance)
        self.row = row
        self.distance_at = None if distance is None else distance[0]
        self.steps = 0

    def write(self, frame: SensorFrame, step: Any) -> bool:
        first, second = (
            (self.compiled, self.numpy) if self.steps % 2 else (self.numpy, self.compiled)
        )
        fell = [first.write(frame, step), second.write(frame, step)]
        w = self.width
        assert np.array_equal(self.row.values[:w], self.numpy_row.values[:w])
        if self.distance_at is not None:  # the distance column (the compiled call's)
            at = self.distance_at
            assert self.row.values[at] == self.numpy_row.values[at]
        assert fell[0] == fell[1]
        self.steps += 1
        return fell[0]


class _Twin:
    """The shadow estimator (fused compiled step) beside a two-step twin and a numpy-path twin."""

    def __init__(self, fused: Any, separate: Any, numpy_path: Any) -> None:
        assert fused._fused is not None and numpy_path._fused is None
        separate._fused = None
        self.fused, self.separate, self.numpy_path = fused, separate, numpy_path
        self.statuses: list[int] = []
        call = fused._fused

        def counted(frame: SensorFrame, pack: np.ndarray) -> int:
            self.statuses.append(call(frame, pack))
            return self.statuses[-1]

        fused._fused = counted

    @property
    def estimate_nm(self) -> np.ndarray:
        return self.fused.estimate_nm

    def reset(self, frame: SensorFrame) -> None:
        for est in (self.fused, self.separate, self.numpy_path):
            est.reset(frame)

    def update(self, frame: SensorFrame) -> np.ndarray:
        out = [est.update(frame) for est in (self.fused, self.separate, self.numpy_path)]
        assert np.array_equal(out[0], out[1]) and np.array_equal(out[0], out[2])
        return out[0]


@pytest.mark.acceptance
def test_interact_fast_paths_equal_the_reference_paths(monkeypatch: pytest.MonkeyPatch) -> None:
    """3 s of `interact`'s run (push from 2.5 s, teach device and obstacle from 2 s): every step's
    row from the compiled writer = the numpy writer's; the shadow's fused step = the two-step and
    numpy paths; the fused step and the compiled writer did run."""
    pytest.importorskip("numba")
    config = load_config(overrides=["performance.kernels=numba"])
    python = load_config(overrides=["performance.kernels=python"])
    writers: list[_BothWriters] = []
    twins: list[_Twin] = []
    make_estimator = inter.external_torque_estimator_from_config

    def both(*args: Any) -> _BothWriters:
        writers.append(_BothWriters(*args))
        return writers[-1]

    def twin(config_: Any, kind: str) -> _Twin:
        twins.append(
            _Twin(
                make_estimator(config_, kind),
                make_estimator(config_, kind),
                make_estimator(python, kind),
            )
        )
        return twins[-1]

    tables: list[tuple[set[float], list[float]]] = []  # (times computed beforehand, read)

    def recorded(make: Any) -> Any:
        def made(what: Any, times: Any, kernels: str) -> Any:
            times = list(times)
            read: list[float] = []
            tables.append((set(times), read))
            inner = make(what, times, kernels)

            def value(t: float) -> Any:
                read.append(t)
                return inner(t)

            return value

        return made

    monkeypatch.setattr(inter, "_obstacle_script", recorded(inter._obstacle_script))
    monkeypatch.setattr(inter, "_teach_script", recorded(inter._teach_script))
    monkeypatch.setattr(cl, "row_writer", both)
    monkeypatch.setattr(inter, "external_torque_estimator_from_config", twin)
    from nullspace_balance.ik import stepper as ik_stepper

    stagers: list[Any] = []  # the tabulated devices' stagers (teach device, tracker)

    def spy(make: Any) -> Any:
        def made(*args: Any) -> Any:
            stagers.append(make(*args))
            return stagers[-1]

        return made

    for name in ("_tabulated_device", "_tabulated_obstacles"):
        monkeypatch.setattr(ik_stepper, name, spy(getattr(ik_stepper, name)))
    plan = inter.InteractionPlan(
        command=True, touch=True, avoid_obstacle_moves=True, avoid_subtask=True
    )
    result = inter.run_plan(RunRequest(config, 0, 3.0), plan)
    assert len(result.log) == 500
    (writer,) = writers
    assert isinstance(writer.compiled, cl._CompiledRowWriter) and writer.steps == 500
    assert writer.compiled.compiled_distance and writer.distance_at is not None
    distances = result.log["obstacle_distance_m"]
    assert 0.0 < np.min(distances) < np.max(distances) - 0.03 < 1.0  # the obstacle approached
    (shadow,) = twins
    assert shadow.fused.inner.__class__.__name__ == "InverseDynamicsEstimator"
    assert shadow.statuses.count(0) > 400 and set(shadow.statuses) <= {-1, 0, 1}
    assert np.max(np.abs(result.log["tau_ext_true_nm"])) > 1.0  # the push happened
    # the scripts were read at the times computed beforehand only (the tables' lookups ran)
    assert len(tables) == 2 and all(len(read) > 250 for _, read in tables)
    assert all(set(read) <= times for times, read in tables)
    # the devices were tabulated and their stagers staged the fresh samples (no sample objects)
    steps = sorted(getattr(stage, "tabulated_steps", [0])[0] for stage in stagers)
    assert len(steps) == 2 and steps[0] > 100, steps


def test_python_kernels_use_the_numpy_row_writer() -> None:
    """`performance.kernels = "python"`: the numpy writer (the reference path stays in use)."""
    config = load_config(overrides=["performance.kernels=python"])
    made: list[object] = []
    original = cl.row_writer

    def spy(*args: Any) -> object:
        made.append(original(*args))
        return made[-1]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cl, "row_writer", spy)
        run_closed_loop(RunRequest(config, 0, 0.06))
    assert type(made[0]) is cl._RowWriter


def _extra_pair(n: int) -> tuple[ExtraColumns, Any]:
    """The same extra signals as `ExtraColumns` and as a dict-returning `ExtraLog`."""

    def signals(robot: Any, step: Any) -> dict[str, Any]:
        return {
            "elbow_z_m": float(robot.truth_views().p_world_elbow_m[2]),
            "tau_ext_copy_nm": np.array(step.tau_ext_nm),
            "pair": np.array([robot.time_s, -robot.time_s]),
        }

    def bind(row: LogRow) -> Any:
        def write(robot: Any, controller: Any, frame: Any, step: Any) -> None:
            for name, value in signals(robot, step).items():
                where = row.slot(name)
                row.values[where] = value

        return write

    columns = ExtraColumns({"elbow_z_m": 1, "tau_ext_copy_nm": n, "pair": 2}, bind)
    return columns, lambda robot, controller, frame, step: signals(robot, step)


class _Recorder:
    def __init__(self, path: Path) -> None:
        self.stream = CsvLogStream(path)

    def new_log(self) -> TimeSeriesLog:
        return TimeSeriesLog(stream=self.stream)


@pytest.mark.parametrize("kernels", ["python", "numba"])
def test_extra_columns_equal_the_dict_extra_log(kernels: str, tmp_path: Path) -> None:
    """An `ExtraColumns` logs what the equivalent dict `ExtraLog` logs: the same arrays in the same
    order, in memory and in the streamed CSV (byte for byte)."""
    if kernels == "numba":
        pytest.importorskip("numba")
    config = load_config(overrides=[f"performance.kernels={kernels}"])
    columns, as_dict = _extra_pair(7)
    logs, files = [], []
    for i, extra in enumerate((columns, as_dict)):
        path = tmp_path / f"log{i}.csv"
        recorder = _Recorder(path)
        result = run_closed_loop(RunRequest(config, 0, 0.12, recorder=recorder), extra_log=extra)
        recorder.stream.close()
        logs.append(result.log.signals)
        files.append(path.read_text())
    assert list(logs[0]) == list(logs[1])
    assert list(logs[0])[-3:] == ["elbow_z_m", "tau_ext_copy_nm", "pair"]
    for name in logs[0]:
        if name != "step_time_us":  # the wall clock's
            assert np.array_equal(logs[0][name], logs[1][name]), name
    tables = [[line.split(",") for line in text.splitlines()] for text in files]
    assert tables[0][0] == tables[1][0] and len(tables[0]) == 21
    clock = tables[0][0].index("step_time_us")
    for a, b in zip(*tables, strict=True):
        assert a[:clock] + a[clock + 1 :] == b[:clock] + b[clock + 1 :]


def test_extra_columns_may_not_reuse_the_loop_signals() -> None:
    config = load_config(overrides=["performance.kernels=python"])
    clash = ExtraColumns({"t_s": 1}, lambda row: lambda *a: None)
    with pytest.raises(LogFormatError, match="t_s"):
        run_closed_loop(RunRequest(config, 0, 0.06), extra_log=clash)


@pytest.mark.parametrize("kernels", ["python", "numba"])
def test_script_tables_equal_the_scripts(kernels: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The precomputed obstacle and teach scripts = `obstacle_position` / `teach_twist` at their
    times and off them (read-only), bit for bit; with numba the rotations in one kernel call."""
    if kernels == "numba":
        pytest.importorskip("numba")
    from nullspace_balance.scenarios import loop_kernels
    from nullspace_balance.sim.kernels import matvec3_matches_numpy

    config = load_config(overrides=[f"performance.kernels={kernels}"])
    plane = inter.arm_plane(config)
    events = inter._event_times_s(11.0, config.control.sample_time_s)
    samples = inter._sample_times_s(11.0, inter.TRACKER_PERIOD_S)
    assert 1832 * 0.006 in events and 0.0 + 1100 * 0.01 in samples
    rotated: list[int] = []
    kernel = loop_kernels.rotate_rows

    def counted(rotation: np.ndarray, vectors: np.ndarray, out: np.ndarray) -> None:
        rotated.append(len(vectors))
        kernel(rotation, vectors, out)

    monkeypatch.setattr(loop_kernels, "rotate_rows", counted)
    obstacle = inter._obstacle_script(plane, [*events, *samples], kernels)
    twist = inter._teach_script(plane, samples, kernels)
    if kernels == "numba" and matvec3_matches_numpy():
        assert len(rotated) == 2 and rotated[0] > 1000 and rotated[1] == len(samples)
    else:
        assert not rotated
    off_grid = [0.0031, 2.5007, 5.55555, 6.9999, 9.123, 12.0]
    for t in [*events, *samples, *off_grid]:
        value = obstacle(t)
        assert np.array_equal(value, inter.obstacle_position(t, plane)), t
        assert not value.flags.writeable
    for t in [*samples, *off_grid]:
        assert np.array_equal(twist(t), inter.teach_twist(t, plane)), t
    assert not twist(3.0).flags.writeable and np.any(twist(3.0) != 0.0)


@pytest.mark.parametrize(
    ("kernels", "query_kernels"), [("python", "python"), ("numba", "numba"), ("numba", "python")]
)
def test_distance_column_equals_the_true_obstacle_distance(
    kernels: str, query_kernels: str
) -> None:
    """`ExtraColumns.distance` (the row writer fills it: in its compiled call with a compiled
    query, else by the query's call) logs `true_obstacle_distance_m` of every step, bit for bit,
    with the obstacle moving through the arm's reach; the same columns as the dict `ExtraLog`."""
    if "numba" in (kernels, query_kernels):
        pytest.importorskip("numba")
    from nullspace_balance.ik.distance import MinimumGeomDistance
    from nullspace_balance.sim.plant import SimulatedRobot, true_obstacle_distance_m

    config = load_config(overrides=[f"performance.kernels={kernels}"])
    queries: list[MinimumGeomDistance] = []
    writers: list[Any] = []

    def stack(robot: SimulatedRobot, frame: SensorFrame) -> Any:
        ix = robot.index
        queries[:] = [
            MinimumGeomDistance(
                robot.model, robot.data, ix.arm_geoms[1:], ix.obstacle_geom, 1.0,
                kernels=query_kernels,
            )
        ]  # fmt: skip
        return cl.base_stack(robot, frame)

    def events(t_s: float, robot: SimulatedRobot, controller: Any) -> None:
        elbow = robot.truth_views().p_world_elbow_m
        robot.set_obstacle_position(elbow + np.array([0.0, 0.6 - 4.0 * t_s, 0.02]))

    def spy(*args: Any) -> Any:
        writers.append(_ROW_WRITER(*args))
        return writers[-1]

    columns = ExtraColumns(
        {"obstacle_distance_m": 1},
        lambda row: lambda *a: None,
        distance=("obstacle_distance_m", lambda: queries[0]),
    )

    def as_dict(robot: Any, controller: Any, frame: Any, step: Any) -> dict[str, Any]:
        return {"obstacle_distance_m": true_obstacle_distance_m(robot)}

    logs = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cl, "row_writer", spy)
        for extra in (columns, as_dict):
            request = RunRequest(config, 0, 0.3)
            logs.append(run_closed_loop(request, stack=stack, events=events, extra_log=extra))
    a, b = logs[0].log["obstacle_distance_m"], logs[1].log["obstacle_distance_m"]
    assert np.array_equal(a, b)
    assert np.min(a) < 0.05 < 0.3 < np.max(a)  # far, then at the arm
    assert list(logs[0].log.signals) == list(logs[1].log.signals)
    compiled = getattr(writers[0], "compiled_distance", False)
    assert compiled == (kernels == query_kernels == "numba")


def test_distance_column_must_be_a_scalar_extra_column() -> None:
    config = load_config(overrides=["performance.kernels=python"])
    for layout in ({"d": 2}, {"other": 1}):
        columns = ExtraColumns(layout, lambda row: lambda *a: None, distance=("d", lambda: None))  # type: ignore[arg-type,return-value]
        with pytest.raises(LogFormatError, match="distance column"):
            run_closed_loop(RunRequest(config, 0, 0.06), extra_log=columns)
