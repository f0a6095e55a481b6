"""`run SCENARIO --video`: a playable mp4 of the run, duration x fps frames, read back with
imageio-ffmpeg; filming reads the plant and never changes the run."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")

SRC = Path(__file__).resolve().parents[2] / "src"
DURATION_S = 2.5  # the command scenario needs 2 s to settle its baseline
FPS = 30
SIZE = (320, 240)


def _run(out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    env.pop("MUJOCO_GL", None)  # the command sets it itself when filming
    cmd = [sys.executable, "-m", "nullspace_balance.cli", "run", "command"]
    cmd += ["--duration", str(DURATION_S), "--out", str(out), *extra]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)


def _frames(path: Path) -> tuple[dict[str, object], list[np.ndarray]]:
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    return meta, [np.frombuffer(f, dtype=np.uint8).reshape(h, w, 3).copy() for f in reader]


@pytest.mark.acceptance
def test_run_video_writes_a_playable_mp4_of_the_run(tmp_path: Path) -> None:
    filmed, plain = tmp_path / "filmed", tmp_path / "plain"
    sizes = [f"video.width_px={SIZE[0]}", f"video.height_px={SIZE[1]}", f"video.fps={FPS}"]
    sets = [arg for s in sizes for arg in ("--set", s)]
    done = _run(filmed, "--video", *sets)
    assert done.returncode == 0, done.stdout + done.stderr
    video = filmed / "command.mp4"
    assert video.is_file()
    meta, frames = _frames(video)
    assert meta["codec"] == "h264" and meta["fps"] == FPS and tuple(meta["size"]) == SIZE
    assert len(frames) == round(DURATION_S * FPS)
    # the scene moves (the arm jogs its elbow, the rod sways): below the text band, frames differ
    band = SIZE[1] // 30 + 12
    scene = [f[band:].astype(int) for f in frames]
    assert np.mean(np.abs(scene[-1] - scene[0])) > 0.05
    assert sum(np.any(a != b) for a, b in itertools.pairwise(scene)) >= len(frames) // 2
    # the burnt-in text changes with time even where the scene would not
    assert np.any(frames[0][:band] != frames[-1][:band])
    assert "command.mp4" in json.loads((filmed / "run.json").read_text())["files"]
    # filming only reads the plant: the same run without --video has the same metrics, no mp4
    assert _run(plain, *sets).returncode == 0
    assert not list(plain.glob("*.mp4"))
    assert (plain / "metrics.json").read_text() == (filmed / "metrics.json").read_text()
