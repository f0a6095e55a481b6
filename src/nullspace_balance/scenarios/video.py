"""`run SCENARIO --video`: an mp4 of the plant's true state, rendered offscreen by MuJoCo.

The closed loop hands the plant to `VideoRecorder.observe` after every control step; a frame is
rendered whenever a multiple of 1/fps of simulated time has passed (frame k at t = k/fps, k >= 1),
so a run of T seconds has round(T x fps) frames whatever the control period. Simulated time and the rod's true tilt are
burnt into each frame (Pillow, which matplotlib ships with). Only the first closed-loop run of a
scenario is filmed (a baseline run after it is not).

Headless rendering needs `MUJOCO_GL=egl` (or `osmesa`) in the environment before `mujoco` is first
imported; the command line sets it (`cli._run`). The encoder is imageio-ffmpeg's own ffmpeg
(the `[video]` extra).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.errors import OutputError
from nullspace_balance.sim.plant import PlantTruth, SimulatedRobot


def _encoder_module() -> Any:
    try:
        import imageio_ffmpeg
    except ImportError:
        raise OutputError(
            "--video needs imageio-ffmpeg: pip install 'nullspace_balance[video]'"
        ) from None
    return imageio_ffmpeg


def check_video_available() -> None:
    """Refuse (OutputError) before a run when the encoder is not installed."""
    _encoder_module()


class VideoRecorder:
    """Renders the plant every 1/fps of simulated time and encodes an H.264 mp4 (yuv420p)."""

    def __init__(self, path: Path, config: Config) -> None:
        self.path = path
        self.settings = config.video
        self._rod_length_m = config.pendulum.length_m
        self.frames_written = 0
        self._renderer: mujoco.Renderer | None = None
        self._camera = mujoco.MjvCamera()
        self._writer: Any = None
        self._closed = False
        self._robot: SimulatedRobot | None = None

    # called by scenarios.closed_loop.run_closed_loop --------------------------------------
    def begin(self, robot: SimulatedRobot) -> None:
        """A closed-loop run starts on `robot` (a second run of the same scenario is not filmed)."""
        if self._robot is not None or self._closed:
            return
        s = self.settings
        model = robot.model
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), s.width_px)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), s.height_px)
        try:
            self._renderer = mujoco.Renderer(model, s.height_px, s.width_px)
        except Exception as exc:  # no GL context: MUJOCO_GL unset or no EGL/OSMesa
            raise OutputError(
                f"--video: MuJoCo cannot render offscreen ({exc}); set MUJOCO_GL=egl (or osmesa) "
                "before starting"
            ) from None
        self._robot = robot
        truth = robot.truth()
        # frame the arm and the rod: look at the point between the base and the rod's tip
        base = robot.data.xpos[1]
        tip = truth.p_world_flange_m + np.array([0.0, 0.0, self._rod_length_m])
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._camera.lookat[:] = 0.5 * (base + tip)
        self._camera.distance = s.camera_distance_m
        self._camera.azimuth = s.camera_azimuth_deg
        self._camera.elevation = s.camera_elevation_deg
        encoder = _encoder_module()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = encoder.write_frames(
            str(self.path),
            (s.width_px, s.height_px),
            fps=s.fps,
            codec="libx264",
            pix_fmt_out="yuv420p",
            macro_block_size=16,
            quality=6,
            output_params=["-movflags", "+faststart"],
        )
        self._writer.send(None)  # start the encoder process

    def observe(self, robot: SimulatedRobot, truth: PlantTruth, control_period_s: float) -> None:
        """After a control step: render the frames that are due by `truth.t_s`."""
        if robot is not self._robot or self._closed:
            return
        due_s = (self.frames_written + 1) / self.settings.fps  # frame k shows t = k / fps
        if truth.t_s + 0.5 * control_period_s >= due_s:
            self._render(truth)

    def end(self, robot: SimulatedRobot) -> None:
        """The filmed run ended: finish the file."""
        if robot is self._robot:
            self.close()

    def close(self) -> None:
        """Flush the encoder and free the renderer (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------------------------------
    def _render(self, truth: PlantTruth) -> None:
        if self._renderer is None or self._robot is None:
            return
        renderer = self._renderer
        renderer.update_scene(self._robot.data, camera=self._camera)
        # software GL (llvmpipe): shadows and floor reflections cost ~100 ms per 640x480 frame
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        rgb = renderer.render()
        tilt_deg = np.degrees(truth.tilt_rad)
        text = (
            f"t {truth.t_s:6.2f} s   tilt {tilt_deg[0]:+6.2f} {tilt_deg[1]:+6.2f} deg   "
            f"|tilt| {math.hypot(*tilt_deg):5.2f} deg"
        )
        frame = burn_text(rgb, text)
        self._writer.send(np.ascontiguousarray(frame))
        self.frames_written += 1


def burn_text(rgb: np.ndarray, text: str) -> np.ndarray:
    """`rgb` with `text` in white on a dark band along the top (Pillow's built-in font)."""
    from PIL import Image, ImageDraw, ImageFont

    image = Image.fromarray(rgb)
    draw = ImageDraw.Draw(image)
    size = max(12, rgb.shape[0] // 30)
    try:
        font: Any = ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: a fixed bitmap font
        font = ImageFont.load_default()
    draw.rectangle((0, 0, rgb.shape[1], size + 10), fill=(20, 20, 28))
    draw.text((8, 5), text, fill=(255, 255, 255), font=font)
    return np.asarray(image)
