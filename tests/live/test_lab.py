"""The lab's server refuses what a foreign page could send (Host / Origin, also on the websocket
upgrade, which viser itself accepts from anywhere); its teach device and weight sliders reach the
controller."""

from __future__ import annotations

import base64
import http.client
import os
import threading
from collections.abc import Iterator

import numpy as np
import pytest

pytest.importorskip("viser")

from nullspace_balance.config import load_config
from nullspace_balance.errors import ConfigError
from nullspace_balance.ik.subtasks import CommandedFrameMotion, HeightHold, TouchYield
from nullspace_balance.live.lab import GizmoTeachDevice, LabApp, install_weights, refusal


@pytest.fixture(scope="module")
def lab() -> Iterator[LabApp]:
    app = LabApp(load_config(), port=0, real_time=True)
    stop = threading.Event()
    thread = threading.Thread(target=app.run, kwargs={"stop": stop}, daemon=True)
    thread.start()
    yield app
    stop.set()
    thread.join(timeout=10)
    app.close()


def _request(port: int, headers: dict[str, str], path: str = "/") -> int:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    conn.putrequest("GET", path, skip_host=True, skip_accept_encoding=True)
    for k, v in headers.items():
        conn.putheader(k, v)
    conn.endheaders()
    status = conn.getresponse().status
    conn.close()
    return status


def _upgrade(origin: str | None, host: str) -> dict[str, str]:
    headers = {
        "Host": host,
        "Upgrade": "websocket",
        "Connection": "Upgrade",
        "Sec-WebSocket-Key": base64.b64encode(os.urandom(16)).decode(),
        "Sec-WebSocket-Version": "13",
    }
    if origin is not None:
        headers["Origin"] = origin
    return headers


def test_the_page_and_websocket_are_served_to_loopback_only(lab: LabApp) -> None:
    port = lab.server.get_port()
    own = f"127.0.0.1:{port}"
    assert _request(port, {"Host": own}) == 200  # the page
    assert _request(port, {"Host": f"localhost:{port}"}) == 200
    assert _request(port, {"Host": f"evil.example:{port}"}) == 403  # DNS rebinding
    assert _request(port, {"Host": "127.0.0.1"}) == 403  # without the port
    assert _request(port, {"Host": own, "Origin": "http://evil.example"}) == 403
    assert _request(port, _upgrade(f"http://{own}", own)) == 101  # the page's own websocket
    assert _request(port, _upgrade("http://evil.example", own)) == 403  # cross-site websocket
    assert _request(port, _upgrade(None, own)) == 403
    assert _request(port, _upgrade(f"http://{own}", f"evil.example:{port}")) == 403


def test_refusal_names_the_reason() -> None:
    assert refusal(8080, {"Host": "127.0.0.1:8080"}) is None
    assert "Host" in (refusal(8080, {"Host": "127.0.0.1:8081"}) or "")
    assert "cross-origin" in (
        refusal(8080, {"Host": "[::1]:8080", "Origin": "http://127.0.0.1:9999"}) or ""
    )


def test_the_gizmo_device_twists_toward_the_gizmo_and_is_silent_when_released() -> None:
    dev = GizmoTeachDevice(gain_1_s=4.0, speed_max_m_s=0.15)
    dev.elbow_m = np.array([0.1, 0.2, 0.5])
    dev.target_m = np.array([0.1, 0.21, 0.5])
    assert dev.latest(1.0) is None  # not dragged: stale like an unplugged device
    dev.dragging = True
    sample = dev.latest(1.0)
    assert sample is not None and sample.t_s == 1.0
    np.testing.assert_allclose(sample.value, [0, 0.04, 0, 0, 0, 0])  # gain x 1 cm
    dev.target_m = np.array([0.1, 1.2, 0.5])  # 1 m away: clipped at the speed limit
    np.testing.assert_allclose(np.linalg.norm(dev.twist()[:3]), 0.15)


def innermost(subtask: object) -> object:
    """The subtask inside its wrappers (yield to avoidance, paused while teaching)."""
    while "inner" in vars(subtask):
        subtask = vars(subtask)["inner"]
    return subtask


def user_subtasks(lab: LabApp) -> tuple[CommandedFrameMotion, TouchYield]:
    inner = [innermost(t) for t in lab.session.controller.subtasks]
    command = next(t for t in inner if isinstance(t, CommandedFrameMotion))
    touch = next(t for t in inner if isinstance(t, TouchYield))
    return command, touch


def test_weights_rebuild_the_stack_and_keep_the_height(lab: LabApp) -> None:
    s = lab.session
    z0 = next(t.z0_m for t in s.controller.subtasks if isinstance(t, HeightHold))
    install_weights(s, {"command_weight": 7.5, "touch_gain_rad_per_nm": 0.004})
    command, touch = user_subtasks(lab)
    assert command.weight == 7.5 and np.allclose(touch.gains_rad_per_nm, 0.004)
    assert next(t.z0_m for t in s.controller.subtasks if isinstance(t, HeightHold)) == z0
    with pytest.raises(ConfigError, match="command_weight"):
        install_weights(s, {"command_weight": -1.0})
    assert user_subtasks(lab)[0].weight == 7.5  # a refused value leaves the stack as it was
