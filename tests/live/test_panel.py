"""The browser control panel: its JSON API on loopback, and the live loop driven through it."""

from __future__ import annotations

import contextlib
import json
import urllib.error
import urllib.request
from collections.abc import Iterator
from typing import Any

import mujoco
import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.devices.base import fresh_value
from nullspace_balance.live.desktop import run_live
from nullspace_balance.live.panel import ControlPanel


def _post(url: str, body: dict[str, Any]) -> tuple[int, dict[str, Any]]:
    request = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST")
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read())


def test_api_validates_and_serves(tmp_path: object) -> None:
    with ControlPanel(port=0) as panel:
        with urllib.request.urlopen(panel.url, timeout=5) as page:
            assert "nullspace_balance" in page.read().decode()
        assert _post(panel.url + "api/twist", {"twist": [0, 0.1, 0, 0, 0, 0]}) == (
            200,
            {"ok": True},
        )
        code, body = _post(panel.url + "api/twist", {"twist": [5, 0, 0, 0, 0, 0]})
        assert code == 400 and "<= 0.5" in body["error"]
        code, body = _post(panel.url + "api/push", {"force": [1, 2, 3]})
        assert code == 400 and "force_n" in body["error"]
        assert _post(panel.url + "api/nothing", {})[0] == 404
        panel.inputs.publish({"t_s": 1.5, "stop_reason": "none"})
        with urllib.request.urlopen(panel.url + "api/state", timeout=5) as state:
            assert json.loads(state.read()) == {"t_s": 1.5, "stop_reason": "none"}
        # a jog is fresh right after its request and stale once the page stops sending
        assert fresh_value(panel.teach_device, 10.0, 0.1) is not None
        assert fresh_value(panel.teach_device, 10.0, -1.0) is None


class _PageViewer:
    """Stands in for the MuJoCo viewer; on each sync it does what a person on the page would do,
    over HTTP: hold "elbow +y" from sync 300 to 700, then hold "push -y 20 N" from 900 to 1230
    (away from the parked sphere, which the jog brought near: toward it, the arm would refuse)."""

    def __init__(self, panel: ControlPanel, syncs: int) -> None:
        self.panel, self.syncs, self.count = panel, syncs, 0
        self.elbow_y: list[float] = []

    def __call__(self, model: mujoco.MjModel, data: mujoco.MjData) -> _PageViewer:
        self.data = data
        return self

    def __enter__(self) -> _PageViewer:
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
        if 300 <= self.count < 700:
            _post(self.panel.url + "api/twist", {"twist": [0, 0.1, 0, 0, 0, 0]})
        if 900 <= self.count < 1230:
            _post(self.panel.url + "api/push", {"force_n": [0, -20, 0]})
        self.elbow_y.append(float(self.data.site("elbow").xpos[1]))


@pytest.mark.parametrize("syncs", [1500])
@pytest.mark.acceptance
def test_live_loop_through_the_panel(syncs: int) -> None:
    with ControlPanel(port=0) as panel:
        viewer = _PageViewer(panel, syncs)
        summary = run_live(load_config(), viewer_factory=viewer, real_time=False, panel=panel)
    y = np.array(viewer.elbow_y)
    assert summary.stop_reason == "none" and summary.tilt_max_deg < 6.0
    jog = y[699] - y[299]
    assert jog > 0.1  # 400 cycles (2.4 s) of a 0.1 m/s jog moved the elbow along +y
    # released: the jog goes stale and the elbow no longer follows it (some drift remains from the
    # avoidance of the parked sphere, which the jog brought within d0)
    assert abs(y[899] - y[720]) / 180 < 0.25 * jog / 400
    assert y[899] - y[1229] > 0.02  # the push from the page: the arm yields along -y
