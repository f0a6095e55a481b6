"""The lab's server refuses what a foreign page could send (Host / Origin, also on the websocket
upgrade, which viser itself accepts from anywhere); its teach device and weight sliders reach the
controller."""

from __future__ import annotations

import base64
import http.client
import os
import threading
import time

import numpy as np
import pytest

pytest.importorskip("viser")

from nullspace_balance.config import load_config
from nullspace_balance.errors import ConfigError
from nullspace_balance.ik.subtasks import CommandedFrameMotion, HeightHold, TouchYield
from nullspace_balance.live.lab import GizmoTeachDevice, LabApp, install_weights, refusal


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


def test_the_lqr_weights_are_redesigned_or_refused(lab: LabApp) -> None:
    """A dearer input (q_u up) gives smaller gains (eq. 4); an invalid set changes nothing."""
    bal = lab.session.controller.balance
    q0, qu0 = list(lab.lqr_weights[0]), lab.lqr_weights[1]
    k0 = bal.lqr_alpha.k.copy()
    assert lab.apply_lqr_weights(q0, 10.0 * qu0)
    k1 = bal.lqr_alpha.k.copy()
    assert np.linalg.norm(k1) < np.linalg.norm(k0)
    assert bal.lqr_alpha.spectral_radius < 1.0 and bal.lqr_beta.spectral_radius < 1.0
    for q, qu in (([-1.0, 1.0, 10.0, 1.0], qu0), (q0, 0.0), ([100.0, 1.0, 0.0, 1.0], qu0)):
        assert not lab.apply_lqr_weights(q, qu)  # negative, q_u = 0, position unweighted
        assert "refused" in lab.lqr_text.content and "control.lqr_q" in lab.lqr_message
        np.testing.assert_array_equal(bal.lqr_alpha.k, k1)  # the running design stays
    assert lab.apply_lqr_weights(q0, qu0)
    np.testing.assert_allclose(bal.lqr_alpha.k, k0)
    assert "refused" not in lab.lqr_text.content


def _scene_stream(port: int, seconds: float) -> dict[str, set[tuple[float, ...]]]:
    """A viser client over the websocket (the page's handshake and its first camera message, after
    which the server counts it as connected): the positions it was sent, by node, in `seconds`."""
    import msgspec.msgpack
    import viser
    import zstandard
    from websockets.sync.client import connect

    seen: dict[str, set[tuple[float, ...]]] = {}
    own = f"127.0.0.1:{port}"
    with connect(
        f"ws://{own}", origin=f"http://{own}", subprotocols=[f"viser-v{viser.__version__}"]
    ) as ws:
        camera = {
            "type": "ViewerCameraMessage",
            "wxyz": [1.0, 0.0, 0.0, 0.0],
            "position": [2.0, 0.0, 1.0],
            "fov": 1.0,
            "near": 0.01,
            "far": 100.0,
            "image_height": 480,
            "image_width": 640,
            "look_at": [0.0, 0.0, 0.8],
            "up_direction": [0.0, 0.0, 1.0],
        }
        ws.send(msgspec.msgpack.encode(camera))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                raw = ws.recv(timeout=max(0.01, end - time.monotonic()))
            except TimeoutError:
                break
            n, m = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
            inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + m], max_output_size=n)
            for message in msgspec.msgpack.decode(inner)["messages"]:
                if message.get("type") == "SetPositionMessage":
                    seen.setdefault(message["name"], set()).add(tuple(message["position"]))
    return seen


def test_two_tabs_both_receive_the_moving_scene(lab: LabApp) -> None:
    """Two clients at once (two browser tabs): both are sent the rod's moving pose."""
    lab._requests.reset = True  # the rod is released at its start tilt again: it moves
    port = lab.server.get_port()
    results: list[dict[str, set[tuple[float, ...]]]] = [{}, {}]

    def watch(i: int) -> None:
        results[i] = _scene_stream(port, 2.0)

    threads = [threading.Thread(target=watch, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    time.sleep(1.0)
    clients = len(lab.server.get_clients())
    for t in threads:
        t.join(timeout=20)
    assert clients == 2
    rod = f"/model/b{lab.session.robot.index.pendulum_body}"
    for seen in results:
        assert len(seen.get(rod, ())) > 5, f"a tab saw {len(seen.get(rod, ()))} rod positions"


@pytest.mark.acceptance
def test_drop_knocks_the_rod_over_and_restart_releases_it_again() -> None:
    app = LabApp(load_config(), port=0, real_time=False)
    with app:
        s = app.session
        app.run(duration_s=1.0)
        assert s.controller.supervisor.reason.value == "none"
        app._requests.drop = True
        app.run(duration_s=3.0)
        assert s.controller.supervisor.reason.value == "pendulum_fallen"
        assert np.max(np.abs(np.degrees(s.truth.tilt_rad))) > 30.0
        app._requests.reset = True
        app.run(duration_s=4.5)
        assert s.controller.supervisor.reason.value == "none"  # a new controller, balancing
        assert s.truth.t_s == pytest.approx(1.5, abs=0.01)  # a new plant (its clock from 0)
        assert np.max(np.abs(np.degrees(s.truth.tilt_rad))) < 6.0


def test_a_retuned_lqr_drives_the_next_steps() -> None:
    """After `set_balance_weights` the balance command is u = k_new^T x_hat (eq. 4's feedback)
    on both planes, with the observer's state carried on."""
    from nullspace_balance.controller.loop import NullspaceBalanceController
    from nullspace_balance.sim.plant import SimulatedRobot

    config = load_config()
    robot = SimulatedRobot(config)
    controller = NullspaceBalanceController(config, robot.description)
    controller.reset(robot.read())
    for _ in range(20):
        robot.write(controller.step(robot.read()).command)
        robot.wait_for_next_cycle()
    k_old = controller.balance.lqr_alpha.k.copy()
    controller.set_balance_weights([400.0, 2.0, 20.0, 1.0], 0.05)
    bal = controller.balance
    assert not np.allclose(bal.lqr_alpha.k, k_old)
    step = controller.step(robot.read())
    u_y, u_x = step.balance.u_unclipped_xy_m_s2[1], step.balance.u_unclipped_xy_m_s2[0]
    assert u_y == pytest.approx(float(bal.lqr_alpha.k @ step.balance.state_alpha), rel=1e-12)
    assert u_x == pytest.approx(float(bal.lqr_beta.k @ step.balance.state_beta), rel=1e-12)
    assert step.balance.step_index == 20  # the same observer, not a new one
