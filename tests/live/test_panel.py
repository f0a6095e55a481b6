"""The browser control panel: its JSON API on loopback, and the live loop driven through it."""

from __future__ import annotations

import contextlib
import http.client
import json
import socket
import time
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
from nullspace_balance.live.panel import MAX_BODY_BYTES, ControlPanel


def _post(panel: ControlPanel, path: str, body: dict[str, Any]) -> tuple[int, dict[str, Any]]:
    """A POST as the panel's page sends it: same Origin, JSON, the session's token."""
    request = urllib.request.Request(
        panel.base_url + path,
        data=json.dumps(body).encode(),
        method="POST",
        headers={
            "Origin": panel.base_url.rstrip("/"),
            "Content-Type": "application/json",
            "X-Panel-Token": panel.token,
        },
    )
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read())


def test_api_validates_and_serves(tmp_path: object) -> None:
    with ControlPanel(port=0) as panel:
        assert panel.url == f"{panel.base_url}?token={panel.token}" and len(panel.token) >= 20
        with urllib.request.urlopen(panel.url, timeout=5) as page:
            assert "nullspace_balance" in page.read().decode()
        assert _post(panel, "api/twist", {"twist": [0, 0.1, 0, 0, 0, 0]}) == (200, {"ok": True})
        code, body = _post(panel, "api/twist", {"twist": [5, 0, 0, 0, 0, 0]})
        assert code == 400 and "<= 0.5" in body["error"]
        code, body = _post(panel, "api/push", {"force": [1, 2, 3]})
        assert code == 400 and "force_n" in body["error"]
        code, body = _post(panel, "api/push", {"force_n": [1, True, 3]})  # a bool is no number
        assert code == 400 and "force_n" in body["error"]
        code, body = _post(panel, "api/push", {"force_n": ["1", 2, 3]})  # nor is a string
        assert code == 400 and "force_n" in body["error"]
        assert _post(panel, "api/nothing", {})[0] == 404
        panel.inputs.publish({"t_s": 1.5, "stop_reason": "none"})
        with urllib.request.urlopen(panel.base_url + "api/state", timeout=5) as state:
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
            _post(self.panel, "api/twist", {"twist": [0, 0.1, 0, 0, 0, 0]})
        if 700 <= self.count < 720:
            # the page's inputs age in wall time: pace 20 released syncs at the real 6 ms (0.12 s >
            # interaction.device_timeout_s = 0.1 s), as the real-time loop would, so the jog is stale by
            # sync 720 however much faster than real time this loop runs
            time.sleep(0.006)
        if 900 <= self.count < 1230:
            _post(self.panel, "api/push", {"force_n": [0, -20, 0]})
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


def _raw(
    panel: ControlPanel, method: str, path: str, body: bytes | None, headers: dict[str, str]
) -> tuple[int, bytes]:
    """A request with exactly these headers (http.client sends our Host if we give one)."""
    host, port = panel.base_url.removeprefix("http://").rstrip("/").rsplit(":", 1)
    conn = http.client.HTTPConnection(host, int(port), timeout=10)
    try:
        conn.request(method, path, body=body, headers=headers)
        response = conn.getresponse()
        return response.status, response.read()
    finally:
        conn.close()


@pytest.mark.parametrize(
    ("method", "headers", "why"),
    [
        # a web page elsewhere posting a "simple" request (no preflight): refused by its Origin
        ("POST", {"Origin": "http://evil.example", "Content-Type": "text/plain"}, "cross-origin"),
        ("POST", {"Origin": "http://evil.example", "token": "yes"}, "cross-origin with token"),
        ("POST", {"Origin": "null", "token": "yes"}, "opaque origin"),
        ("POST", {"Host": "evil.example", "token": "yes"}, "foreign Host (DNS rebinding)"),
        ("GET", {"Host": "evil.example:{port}"}, "foreign Host on GET"),
        ("GET", {"Host": "127.0.0.1:1"}, "loopback Host, another port"),
        ("GET", {"Origin": "http://evil.example"}, "cross-origin GET"),
        ("POST", {}, "same origin, no token"),
        ("POST", {"X-Panel-Token": "guess"}, "same origin, wrong token"),
        ("POST", {"Origin": None, "token": "yes"}, "no Origin on a POST"),
    ],
)
def test_other_origins_hosts_and_tokenless_posts_are_refused(
    method: str, headers: dict[str, str | None], why: str
) -> None:
    with ControlPanel(port=0) as panel:
        port = panel.base_url.rstrip("/").rsplit(":", 1)[1]
        sent = {"Host": f"127.0.0.1:{port}", "Origin": f"http://127.0.0.1:{port}"}
        sent["Content-Type"] = "application/json"
        for key, value in headers.items():
            if key == "token":
                sent["X-Panel-Token"] = panel.token
            elif value is None:
                del sent[key]
            else:
                sent[key] = value.replace("{port}", port)
        if method == "GET" and "Origin" not in headers:
            del sent["Origin"]
        body = json.dumps({"force_n": [0, 200, 0]}).encode() if method == "POST" else None
        code, reply = _raw(panel, method, "/api/push" if body else "/api/state", body, sent)
        assert code == 403, why
        assert "error" in json.loads(reply)
        # nothing reached the loop
        assert not np.isfinite(panel.inputs.get("force_n")[1])


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "LOCALHOST", "[::1]"])
def test_loopback_names_with_the_port_are_served(host: str) -> None:
    with ControlPanel(port=0) as panel:
        port = panel.base_url.rstrip("/").rsplit(":", 1)[1]
        origin = f"http://{host}:{port}"
        code, _ = _raw(panel, "GET", "/api/state", None, {"Host": f"{host}:{port}"})
        assert code == 200  # a non-browser client: no Origin on a GET
        headers = {
            "Host": f"{host}:{port}",
            "Origin": origin,
            "Content-Type": "application/json",
            "X-Panel-Token": panel.token,
        }
        code, _ = _raw(panel, "POST", "/api/twist", b'{"twist": [0, 0, 0, 0, 0, 0]}', headers)
        assert code == 200


def _page_headers(panel: ControlPanel) -> dict[str, str]:
    return {
        "Origin": panel.base_url.rstrip("/"),
        "Content-Type": "application/json",
        "X-Panel-Token": panel.token,
    }


def test_hostile_bodies_get_one_line_errors_and_no_traceback(
    capfd: pytest.CaptureFixture[str],
) -> None:
    with ControlPanel(port=0) as panel:
        h = _page_headers(panel)
        deep = b'{"twist": ' + b"[" * 2000 + b"]" * 2000 + b"}"  # fits, once a RecursionError
        assert _raw(panel, "POST", "/api/twist", deep, h)[0] == 400
        deeper = b'{"twist": ' + b"[" * 4000 + b"]" * 4000 + b"}"  # the issue's: too long now
        code, reply = _raw(panel, "POST", "/api/twist", deeper, h)
        assert code == 413 and b"4096 bytes" in reply
        big = b'{"twist": [' + b"0, " * MAX_BODY_BYTES + b"0]}"
        assert _raw(panel, "POST", "/api/twist", big, h)[0] == 413
        assert _raw(panel, "POST", "/api/twist", b"\xff\xfe\x00garbage", h)[0] == 400
        assert _raw(panel, "POST", "/api/twist", b'{"twist": [1e999, 0, 0, 0, 0, 0]}', h)[0] == 400
        code, reply = _raw(panel, "POST", "/api/twist", b'{"twist": [0,0,0,0,0,0], "x": 1}', h)
        assert code == 400 and b"\n" not in reply.strip()
        wrong_kind = {**h, "Content-Type": "text/plain"}
        assert _raw(panel, "POST", "/api/twist", b'{"twist": [0,0,0,0,0,0]}', wrong_kind)[0] == 415
        # clients that hang up early, or promise a body they never send
        addr = panel.base_url.removeprefix("http://").rstrip("/").rsplit(":", 1)
        for request in (b"GET /api/st", b"POST /api/twist HTTP/1.1\r\nContent-Length: 100\r\n"):
            with socket.create_connection((addr[0], int(addr[1])), timeout=5) as s:
                s.sendall(request)
        with socket.create_connection((addr[0], int(addr[1])), timeout=10) as s:
            s.sendall(
                b"POST /api/twist HTTP/1.1\r\nHost: "
                + f"{addr[0]}:{addr[1]}".encode()
                + b"\r\nContent-Length: 100\r\n\r\n{"
            )
            t0 = time.monotonic()
            reply = s.recv(1000)  # the socket timeout frees the worker: it answers or closes
            assert time.monotonic() - t0 < 8.0
        # still serving
        assert _raw(panel, "GET", "/api/state", None, {})[0] == 200
    captured = capfd.readouterr()
    assert "Traceback" not in captured.err + captured.out


def test_fifty_clients_are_all_served_without_a_client_error() -> None:
    """Bounded load (50 threads x 8 requests, loopback): every request answered, none lost;
    the overrun figure under load is measured by benchmarks/bench_panel_load.py."""
    import threading

    with ControlPanel(port=0) as panel:
        panel.inputs.publish({"t_s": 0.0, "overruns": 0})
        codes: list[int] = []
        lock = threading.Lock()

        def client() -> None:
            for k in range(8):
                if k % 2:
                    code, _ = _post(panel, "api/twist", {"twist": [0, 0, 0, 0, 0, 0]})
                else:
                    with urllib.request.urlopen(panel.base_url + "api/state", timeout=30) as r:
                        code = r.status
                with lock:
                    codes.append(code)

        threads = [threading.Thread(target=client) for _ in range(50)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
        assert codes == [200] * 400
        assert panel.client_errors == 0


def test_the_state_reports_overruns_and_the_real_time_factor() -> None:
    with ControlPanel(port=0) as panel:

        class Viewer(_PageViewer):
            def sync(self) -> None:
                self.count += 1

        summary = run_live(
            load_config(), viewer_factory=Viewer(panel, 40), real_time=False, panel=panel
        )
        with urllib.request.urlopen(panel.base_url + "api/state", timeout=5) as r:
            state = json.loads(r.read())
    assert summary.control_steps == 40 and summary.real_time_factor > 0
    assert state["control_steps"] == 40 and state["overruns"] <= 40
    assert state["real_time_factor"] > 0
