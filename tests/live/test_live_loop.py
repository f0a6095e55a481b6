"""The live loop with a stand-in viewer that does what the MuJoCo viewer does on `sync()`: it
rewrites `xfrc_applied` from the mouse (a push on link 4) and moves the dragged mocap sphere."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import mujoco
import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.live.desktop import OBSTACLE_START_OFFSET_M, run_live

pytestmark = pytest.mark.acceptance  # closed-loop runs in the simulator


class ScriptedViewer:
    """Pushes link 4 along +y from sync 400 to 730 (2 s), then drags the sphere to the elbow."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, syncs: int) -> None:
        self.model, self.data, self.syncs, self.count = model, data, syncs, 0
        self.link4 = model.body("link4").id
        self.elbow0 = data.site("elbow").xpos.copy()

    def __enter__(self) -> ScriptedViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def is_running(self) -> bool:
        return self.count < self.syncs

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        yield

    def sync(self) -> None:
        self.count += 1
        self.data.xfrc_applied[:] = 0.0  # as the real viewer: perturbations are rewritten each sync
        if 400 <= self.count < 730:
            self.data.xfrc_applied[self.link4, :3] = [0.0, 20.0, 0.0]
        if self.count >= 900:  # drag the tracked sphere from its start toward the elbow's side
            s = min(1.0, (self.count - 900) / 600)
            target = self.elbow0 + np.array([0.05, 0.06, 0.05])
            start = self.elbow0 + OBSTACLE_START_OFFSET_M
            self.data.mocap_pos[0] = start + s * (target - start)


def test_live_loop_yields_to_the_mouse_and_avoids_the_dragged_sphere() -> None:
    config = load_config()
    viewers: list[ScriptedViewer] = []

    def factory(model: mujoco.MjModel, data: mujoco.MjData) -> ScriptedViewer:
        viewers.append(ScriptedViewer(model, data, syncs=1800))
        return viewers[-1]

    summary = run_live(config, viewer_factory=factory, real_time=False)
    assert summary.control_steps == 1800
    assert summary.stop_reason == "none"
    assert summary.tilt_max_deg < 6.0  # the 5 deg start, then balanced through push and drag
    assert summary.elbow_displacement_max_m > 0.05  # yielded to the mouse push
    assert summary.min_obstacle_distance_m > 0.02  # the dragged sphere never reached the arm
