"""`nullspace-balance live`: balance the rod in real time in the MuJoCo viewer and interact with the
arm as in the paper: push it with the mouse (Ctrl + right-drag on a link applies a force that only
the joint torque sensors report) and it yields through its nullspace; drag the green sphere (Ctrl +
right-drag on it, a tracked object) toward the elbow and the arm avoids it; the rod stays up.

With a teach device (`--device keyboard`: keypad keys, `devices.keyboard`; `--device spacemouse`)
the elbow frame follows it (eq. 23-24). The viewer shows tilt, IK mode, |tau_ext|, the obstacle
distance and the supervisor state as on-screen text.

The loop is the same controller as the headless scenarios; the viewer is injected, so tests drive
it with a stand-in. The real viewer renders in its own thread; `passive_viewer` closes it and
waits for that thread to finish before the plant (model, data) can be freed or the process exits
(otherwise X reports GLXBadDrawable on the last buffer swap, or the interpreter's exit tears GLFW
down under the running render loop: a segmentation fault).
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from typing import Any

import mujoco
import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.controller.loop import ControlStep
from nullspace_balance.controller.stack import StackRequest
from nullspace_balance.devices.base import Device
from nullspace_balance.live.loop import OBSTACLE_START_OFFSET_M, LiveSummary, RealTimeSession
from nullspace_balance.live.panel import ControlPanel
from nullspace_balance.sim.devices import SimulatedTracker
from nullspace_balance.sim.plant import SimulatedRobot, true_obstacle_distance_m

__all__ = [
    "OBSTACLE_START_OFFSET_M",
    "LiveSummary",
    "NullViewer",
    "live_stack",
    "passive_viewer",
    "run_live",
]

ViewerFactory = Callable[[mujoco.MjModel, mujoco.MjData], AbstractContextManager[Any]]
TEXT_PERIOD_STEPS = 20  # the on-screen text is refreshed every this many control steps
VIEWER_JOIN_TIMEOUT_S = 10.0  # how long closing waits for the viewer's render thread


def live_stack(robot: SimulatedRobot, teach_device: Device | None = None) -> StackRequest:
    """The default stack plus touch (eq. 25), avoidance of the tracked sphere (eq. 26-28) and, with
    a teach device, the elbow command (eq. 23-24); touch pauses while the elbow is jogged."""
    return StackRequest(
        teach_device=teach_device,
        touch=True,
        tracker=SimulatedTracker(robot),
        pause_touch_while_teaching=True,
    )


def _apply_panel(panel: ControlPanel, robot: SimulatedRobot, obstacle0_m: np.ndarray) -> None:
    """The panel's push (a physical force, sensed only by the torque sensors) and sphere offset."""
    spec = robot.spec
    robot.apply_force("panel_push", spec.push_body, panel.held("force_n"), spec.push_point_m)
    offset, age_s = panel.inputs.get("offset_m")
    if np.isfinite(age_s):
        robot.set_obstacle_position(obstacle0_m + offset)


class NullViewer:
    """No window: the loop runs until `duration_s` (or Ctrl+C), e.g. with only the browser panel."""

    def __enter__(self) -> NullViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def is_running(self) -> bool:
        return True

    def sync(self) -> None:
        return None

    def lock(self) -> AbstractContextManager[Any]:
        return contextlib.nullcontext()


@contextlib.contextmanager
def passive_viewer(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    key_callback: Callable[[int], None] | None = None,
) -> Iterator[Any]:
    """MuJoCo's passive viewer (a clean view: Tab / Shift+Tab bring its panels back), closed
    cleanly: `close()` asks the render loop to end, then the render thread is joined, so neither
    the model nor GLFW goes away under it."""
    import mujoco.viewer

    before = set(threading.enumerate())
    handle = mujoco.viewer.launch_passive(
        model, data, key_callback=key_callback, show_left_ui=False, show_right_ui=False
    )
    render_threads = [t for t in threading.enumerate() if t not in before]
    try:
        yield handle
    finally:
        handle.close()
        for thread in render_threads:
            thread.join(timeout=VIEWER_JOIN_TIMEOUT_S)


def status_texts(session: RealTimeSession, step: ControlStep, keys: str = "") -> list[Any]:
    """The viewer's overlay (font, grid position, labels, values): tilt, IK mode, |tau_ext|,
    obstacle distance, supervisor state; the teach keys at the bottom."""
    truth = session.truth
    tilt = np.degrees(truth.tilt_rad)
    state = step.stop_reason.value
    labels = "t\ntilt alpha, beta\nIK mode\n|tau_ext|\nobstacle distance\nsupervisor\nreal-time"
    values = (
        f"{truth.t_s:.2f} s\n{tilt[0]:+.2f}, {tilt[1]:+.2f} deg\n{step.ik.mode.name}\n"
        f"{float(np.linalg.norm(step.tau_ext_nm)):.2f} Nm\n"
        f"{true_obstacle_distance_m(session.robot):.3f} m\n"
        f"{'running' if state == 'none' else 'STOP: ' + state}\n"
        f"{session.real_time_factor():.2f} x, {session.overruns} overruns"
    )
    font = mujoco.mjtFontScale.mjFONTSCALE_150
    texts = [(font, mujoco.mjtGridPos.mjGRID_TOPLEFT, labels, values)]
    if keys:
        texts.append((font, mujoco.mjtGridPos.mjGRID_BOTTOMLEFT, "teach keys", keys))
    return texts


def _frame_the_scene(viewer: object) -> None:
    """Point the viewer's free camera at arm and rod (a stand-in viewer may have no camera)."""
    cam = getattr(viewer, "cam", None)
    if cam is None:
        return
    cam.lookat[:] = (0.35, 0.0, 0.95)
    cam.distance = 2.4
    cam.azimuth = 125.0
    cam.elevation = -12.0


def run_live(
    config: Config,
    *,
    seed: int = 0,
    duration_s: float | None = None,
    viewer_factory: ViewerFactory | None = None,
    real_time: bool = True,
    on_stop: Callable[[str], None] | None = None,
    panel: ControlPanel | None = None,
    teach_device: Device | None = None,
    key_callback: Callable[[int], None] | None = None,
    key_help: str = "",
) -> LiveSummary:
    """Run until the viewer closes (or `duration_s` of simulated time passes). With a `panel`, the
    browser's elbow jog is a teach device, its push a force on link 4, its slider the sphere;
    otherwise `teach_device` (e.g. the keyboard, whose `key_callback` the viewer calls) moves the
    elbow. `key_help` is shown in the viewer."""
    if viewer_factory is None:
        viewer_factory = lambda m, d: passive_viewer(m, d, key_callback)  # noqa: E731
    teach = panel.teach_device if panel is not None else teach_device
    session = RealTimeSession(
        config, lambda robot: live_stack(robot, teach), seed=seed, real_time=real_time
    )
    robot = session.robot
    reported = False
    interrupted_by = ""
    with viewer_factory(robot.model, robot.data) as viewer:
        _frame_the_scene(viewer)
        session.start_clock()  # the window's start-up is not the loop's time
        try:
            while viewer.is_running() and (duration_s is None or robot.data.time < duration_s):
                with viewer.lock():
                    if panel is not None:
                        _apply_panel(panel, robot, session.obstacle0_m)
                    step = session.step()
                if session.steps % TEXT_PERIOD_STEPS == 1 and hasattr(viewer, "set_texts"):
                    viewer.set_texts(status_texts(session, step, key_help))
                viewer.sync()
                truth = session.truth
                if panel is not None and session.steps % 10 == 0:
                    panel.inputs.publish(
                        {
                            "t_s": round(truth.t_s, 3),
                            "tilt_deg": np.round(np.degrees(truth.tilt_rad), 3).tolist(),
                            "stop_reason": step.stop_reason.value,
                            "elbow_displacement_m": round(session.elbow_max_m, 4),
                            "obstacle_distance_m": round(true_obstacle_distance_m(robot), 4),
                            "ik_mode": step.ik.mode.name,
                            "control_steps": session.steps,
                            "overruns": session.overruns,
                            "real_time_factor": round(session.real_time_factor(), 3),
                        }
                    )
                if step.stopped and not reported:
                    reported = True
                    if on_stop is not None:
                        on_stop(step.stop_reason.value)
                session.pace()
        except KeyboardInterrupt as exc:  # Ctrl+C, or SIGTERM through the CLI's signal guard
            interrupted_by = getattr(exc, "signal_name", "SIGINT")
    return session.summary(interrupted_by)
