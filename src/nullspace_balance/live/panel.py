"""Browser control panel of the live mode: jog the elbow (a teach device), push the arm, move the
tracked sphere, watch the balance. A small JSON API on a stdlib HTTP server (loopback by default):

    GET  /                 the panel page
    GET  /api/state        latest state of the loop (tilt, time, stop reason, elbow, distance)
    POST /api/twist        {"twist": [vx, vy, vz, wx, wy, wz]}  elbow twist [m/s, rad/s], world
    POST /api/push         {"force_n": [fx, fy, fz]}            force on link 4 [N], world
    POST /api/obstacle     {"offset_m": [dx, dy, dz]}           sphere offset from its start [m]

The page repeats a held button's request every 100 ms; an input older than `hold_s` counts as
released (the twist then goes stale and the command subtask holds the elbow still).
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import numpy as np

from nullspace_balance.devices.base import DeviceSample
from nullspace_balance.errors import ConfigError

_LIMITS = {"twist": (6, 0.5), "force_n": (3, 200.0), "offset_m": (3, 1.0)}


@dataclass
class _Input:
    value: np.ndarray
    wall_s: float = -np.inf


class PanelInputs:
    """What the page sent last, with its wall-clock time (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._inputs = {k: _Input(np.zeros(n)) for k, (n, _) in _LIMITS.items()}
        self._state: dict[str, Any] = {}

    def set(self, key: str, values: object) -> None:
        """Validate and store one input; a ConfigError names what is accepted."""
        n, limit = _LIMITS[key]
        arr = np.asarray(values, dtype=float).reshape(-1)
        if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > limit):
            raise ConfigError(f"{key}: {n} finite numbers with |value| <= {limit} accepted")
        with self._lock:
            self._inputs[key] = _Input(arr, time.monotonic())

    def get(self, key: str) -> tuple[np.ndarray, float]:
        """(value, age in seconds) of one input."""
        with self._lock:
            item = self._inputs[key]
            return item.value.copy(), time.monotonic() - item.wall_s

    def publish(self, state: dict[str, Any]) -> None:
        """The loop's latest state, for GET /api/state."""
        with self._lock:
            self._state = dict(state)

    def state(self) -> dict[str, Any]:
        """A copy of the latest state."""
        with self._lock:
            return dict(self._state)


@dataclass(frozen=True, eq=False)
class PanelTeachDevice:
    """The panel's elbow jog as a teach device (`devices.base.Device`): its sample is as old as the
    last request from the page, so a released button goes stale like an unplugged device."""

    inputs: PanelInputs
    name: str = "browser_panel"

    def latest(self, t_s: float) -> DeviceSample | None:
        twist, age_s = self.inputs.get("twist")
        if not np.isfinite(age_s):
            return None
        return DeviceSample(t_s - age_s, twist)


def _handler(inputs: PanelInputs) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, format: str, *args: Any) -> None:
            return  # quiet: the live loop owns the terminal

        def _send(self, code: int, body: bytes, kind: str = "application/json") -> None:
            self.send_response(code)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def do_GET(self) -> None:
            if self.path == "/":
                self._send(200, PAGE.encode(), "text/html; charset=utf-8")
            elif self.path == "/api/state":
                self._send(200, json.dumps(inputs.state()).encode())
            else:
                self._send(404, b'{"error": "not found"}')

        def do_POST(self) -> None:
            keys = {"/api/twist": "twist", "/api/push": "force_n", "/api/obstacle": "offset_m"}
            key = keys.get(self.path)
            if key is None:
                self._send(404, b'{"error": "not found"}')
                return
            try:
                length = int(self.headers.get("Content-Length", "0"))
                body = json.loads(self.rfile.read(min(length, 10_000)) or b"{}")
                inputs.set(key, body[key])
            except (ValueError, KeyError, TypeError, ConfigError) as exc:
                message = (
                    str(exc) if isinstance(exc, ConfigError) else f"expected {{'{key}': [...]}}"
                )
                self._send(400, json.dumps({"error": message}).encode())
                return
            self._send(200, b'{"ok": true}')

    return Handler


class ControlPanel:
    """The HTTP server in a background thread; `inputs` is what the live loop reads."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, hold_s: float = 0.25) -> None:
        self.inputs = PanelInputs()
        self.hold_s = hold_s
        self.teach_device = PanelTeachDevice(self.inputs)
        self._server = ThreadingHTTPServer((host, port), _handler(self.inputs))
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        """Where the page is served."""
        host, port = self._server.server_address[:2]
        return f"http://{host!s}:{port}/"

    def held(self, key: str) -> np.ndarray:
        """An input's value while its button is held (requests keep coming), else zeros."""
        value, age_s = self.inputs.get(key)
        return value if age_s <= self.hold_s else np.zeros_like(value)

    def __enter__(self) -> ControlPanel:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.shutdown()
        self._server.server_close()


PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>nullspace_balance live</title>
<style>
 body{font-family:system-ui,sans-serif;margin:1.5em;max-width:46em;background:#f6f7f9}
 h1{font-size:1.3em} fieldset{margin:.8em 0;border:1px solid #ccd;border-radius:6px}
 button{font-size:1em;margin:.2em;padding:.5em 1em;border-radius:5px;border:1px solid #889}
 #state{font-family:monospace;white-space:pre;background:#fff;padding:.6em;border:1px solid #ccd}
</style></head><body>
<h1>nullspace_balance: balancing while you move the nullspace</h1>
<fieldset><legend>Teach device: move the elbow (hold a button)</legend>
 <button data-twist="0,0.1,0">elbow +y</button><button data-twist="0,-0.1,0">elbow -y</button>
 <button data-twist="0,0,0.1">elbow up</button><button data-twist="0,0,-0.1">elbow down</button>
</fieldset>
<fieldset><legend>Touch: push link 4 (hold a button; the arm learns of it from its torque sensors)</legend>
 <button data-push="0,20,0">push +y 20 N</button><button data-push="0,-20,0">push -y 20 N</button>
</fieldset>
<fieldset><legend>Tracked object: sphere offset from its start [m]</legend>
 y <input id="oy" type="range" min="-0.6" max="0" step="0.01" value="0">
 z <input id="oz" type="range" min="-0.3" max="0.3" step="0.01" value="0">
</fieldset>
<div id="state">waiting for the loop ...</div>
<script>
function post(path, body){return fetch(path,{method:"POST",body:JSON.stringify(body)});}
function holdButton(b, send){let t=null;
 const start=e=>{e.preventDefault();send();t=setInterval(send,100);};
 const stop=()=>{if(t){clearInterval(t);t=null;}};
 b.addEventListener("pointerdown",start);["pointerup","pointerleave"].forEach(ev=>b.addEventListener(ev,stop));}
document.querySelectorAll("[data-twist]").forEach(b=>{const v=b.dataset.twist.split(",").map(Number);
 holdButton(b,()=>post("/api/twist",{twist:[v[0],v[1],v[2],0,0,0]}));});
document.querySelectorAll("[data-push]").forEach(b=>{const v=b.dataset.push.split(",").map(Number);
 holdButton(b,()=>post("/api/push",{force_n:v}));});
["oy","oz"].forEach(id=>document.getElementById(id).addEventListener("input",()=>post("/api/obstacle",
 {offset_m:[0,Number(document.getElementById("oy").value),Number(document.getElementById("oz").value)]})));
setInterval(async()=>{try{const s=await (await fetch("/api/state")).json();
 document.getElementById("state").textContent=Object.entries(s).map(([k,v])=>k+": "+v).join("\\n");}catch(e){}},200);
</script></body></html>
"""
