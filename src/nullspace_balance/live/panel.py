"""The JSON API of the live mode, for scripts: jog the elbow (a teach device), push the arm, move the
tracked sphere, read the balance. The browser GUI is `nullspace-balance lab` (live/lab.py), which
replaced the hand-written page that was here; the API stays because a script (curl, a test rig, a
notebook) can drive `live` through it, which viser's internal websocket protocol does not offer.
A stdlib HTTP server on loopback:

    GET  /                 a short page that documents the API (no controls)
    GET  /api/state        latest state of the loop (tilt, time, stop reason, elbow, distance,
                           control steps, overruns, real-time factor)
    POST /api/twist        {"twist": [vx, vy, vz, wx, wy, wz]}  elbow twist [m/s, rad/s], world
    POST /api/push         {"force_n": [fx, fy, fz]}            force on link 4 [N], world
    POST /api/obstacle     {"offset_m": [dx, dy, dz]}           sphere offset from its start [m]

No other web page can drive it: every request must name a loopback `Host` (127.0.0.1, localhost,
[::1], with the port; against DNS rebinding) and, if it has an `Origin`, this server's own; a POST
must have that `Origin`, `Content-Type: application/json` and the session's token (header
`X-Panel-Token`; a random `secrets.token_urlsafe`, printed in the URL at start). Refusals are 403.
Robustness: socket timeout `SOCKET_TIMEOUT_S`, bodies up to `MAX_BODY_BYTES` (413 above) nested at
most `MAX_JSON_DEPTH` deep, a listen backlog of `LISTEN_BACKLOG`, at most `MAX_REQUESTS_PER_S` connections
accepted per second and a fixed pool of `WORKERS` handler threads (50 clients hammering the API
cannot starve the control loop of the interpreter lock), and a client that hangs up
or times out is counted (`client_errors`), never printed.

A script repeats a held input every 100 ms; an input older than `hold_s` counts as released (the
twist then goes stale and the command subtask holds the elbow still).
"""

from __future__ import annotations

import json
import math
import secrets
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, HTTPServer
from socket import socket
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from nullspace_balance.devices.base import DeviceSample
from nullspace_balance.errors import ConfigError

_LIMITS = {"twist": (6, 0.5), "force_n": (3, 200.0), "offset_m": (3, 1.0)}
_POST_KEYS = {"/api/twist": "twist", "/api/push": "force_n", "/api/obstacle": "offset_m"}

SOCKET_TIMEOUT_S = 2.0
MAX_BODY_BYTES = 4096
MAX_JSON_DEPTH = 4
LISTEN_BACKLOG = 64
WORKERS = 4
MAX_REQUESTS_PER_S = 200.0  # accepted connections per second (a page needs about 15)
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
TOKEN_HEADER = "X-Panel-Token"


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
        self._state_json: bytes | None = None

    def set(self, key: str, values: object) -> None:
        """Validate and store one input: a list of `n` finite numbers (not booleans, not strings)
        within the limit; a ConfigError names what is accepted."""
        n, limit = _LIMITS[key]
        accepted = f"{key}: a list of {n} finite numbers with |value| <= {limit:g} accepted"
        if not isinstance(values, list) or len(values) != n:
            raise ConfigError(accepted)
        try:
            numbers = [
                float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan
                for v in values
            ]
        except OverflowError:
            raise ConfigError(accepted) from None
        arr = np.array(numbers)
        if not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > limit):
            raise ConfigError(accepted)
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
            self._state_json = None

    def state(self) -> dict[str, Any]:
        """A copy of the latest state."""
        with self._lock:
            return dict(self._state)

    def state_json(self) -> bytes:
        """The latest state as JSON, serialised once per publication."""
        with self._lock:
            if self._state_json is None:
                self._state_json = json.dumps(self._state).encode()
            return self._state_json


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


def json_depth_within(raw: bytes, limit: int) -> bool:
    """True if no array/object in `raw` is nested deeper than `limit` (strings skipped); checked
    before parsing, so a deeply nested body cannot exhaust the parser's recursion."""
    depth = 0
    in_string = escaped = False
    for byte in raw:
        if in_string:
            if escaped:
                escaped = False
            elif byte == 0x5C:  # backslash
                escaped = True
            elif byte == 0x22:  # quote
                in_string = False
        elif byte == 0x22:
            in_string = True
        elif byte in (0x5B, 0x7B):  # [ {
            depth += 1
            if depth > limit:
                return False
        elif byte in (0x5D, 0x7D):
            depth -= 1
    return True


def _allowed_hosts(port: int) -> frozenset[str]:
    names = {f"{name}:{port}" for name in LOOPBACK_NAMES}
    if port == 80:  # browsers leave the default port out
        names.update(LOOPBACK_NAMES)
    return frozenset(names)


class _RefusedError(Exception):
    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


def _handler(inputs: PanelInputs, token: str, port: int) -> type[BaseHTTPRequestHandler]:
    hosts = _allowed_hosts(port)
    origins = frozenset(f"http://{h}" for h in hosts)

    class Handler(BaseHTTPRequestHandler):
        timeout = SOCKET_TIMEOUT_S  # socket timeout: a slow or silent client frees its worker

        def log_message(self, format: str, *args: Any) -> None:
            return  # quiet: the live loop owns the terminal

        def _send(self, code: int, body: bytes, kind: str = "application/json") -> None:
            self.send_response(code)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.send_header("X-Frame-Options", "DENY")
            self.end_headers()
            self.wfile.write(body)

        def _error(self, code: int, message: str) -> None:
            self._send(code, json.dumps({"error": message}).encode())

        def _check_origin(self, post: bool) -> None:
            host = (self.headers.get("Host") or "").strip().lower()
            if host not in hosts:
                raise _RefusedError(403, "Host must be a loopback name with the port")
            origin = self.headers.get("Origin")
            if origin is None and post:
                raise _RefusedError(403, "a POST needs the Origin of this page")
            if origin is not None and origin.strip().lower() not in origins:
                raise _RefusedError(403, "cross-origin requests are refused")

        def do_GET(self) -> None:
            try:
                self._check_origin(post=False)
            except _RefusedError as exc:
                self._error(exc.code, str(exc))
                return
            path = urlsplit(self.path).path
            if path == "/":
                self._send(200, PAGE.encode(), "text/html; charset=utf-8")
            elif path == "/api/state":
                self._send(200, inputs.state_json())
            else:
                self._error(404, "not found")

        def do_POST(self) -> None:
            try:
                self._check_origin(post=True)
                if not secrets.compare_digest(self.headers.get(TOKEN_HEADER, ""), token):
                    raise _RefusedError(403, f"a POST needs the session's token ({TOKEN_HEADER})")
                key = _POST_KEYS.get(urlsplit(self.path).path)
                if key is None:
                    raise _RefusedError(404, "not found")
                kind = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
                if kind != "application/json":
                    raise _RefusedError(415, "Content-Type: application/json expected")
                inputs.set(key, self._body(key))
            except _RefusedError as exc:
                self._error(exc.code, str(exc))
                return
            except ConfigError as exc:
                self._error(400, str(exc))
                return
            self._send(200, b'{"ok": true}')

        def _body(self, key: str) -> object:
            raw_length = self.headers.get("Content-Length")
            if raw_length is None:
                raise _RefusedError(411, "Content-Length required")
            try:
                length = int(raw_length)
            except ValueError:
                raise _RefusedError(400, "Content-Length must be a number of bytes") from None
            if not 0 <= length <= MAX_BODY_BYTES:
                raise _RefusedError(413, f"bodies up to {MAX_BODY_BYTES} bytes accepted")
            raw = self.rfile.read(length)  # a short body ends in the socket timeout
            expected = f'expected {{"{key}": [...]}}'
            if len(raw) != length:
                raise _RefusedError(400, "the body is shorter than its Content-Length")
            if not json_depth_within(raw, MAX_JSON_DEPTH):
                raise _RefusedError(400, f"{expected}: nested at most {MAX_JSON_DEPTH} deep")
            try:
                body = json.loads(raw)
            except (ValueError, RecursionError):
                raise _RefusedError(400, f"{expected}: not valid JSON") from None
            if not isinstance(body, dict) or set(body) != {key}:
                raise _RefusedError(400, expected)
            return body[key]

    return Handler


class _PanelServer(HTTPServer):
    """An HTTP server with a listen backlog for 64 clients and a fixed pool of handler threads;
    errors of clients (hang-ups, timeouts) are counted, not printed."""

    request_queue_size = LISTEN_BACKLOG

    def __init__(self, address: tuple[str, int], handler: type[BaseHTTPRequestHandler]) -> None:
        super().__init__(address, handler)
        self._pool = ThreadPoolExecutor(max_workers=WORKERS, thread_name_prefix="panel")
        self._errors_lock = threading.Lock()
        self.client_errors = 0
        self._next_s = -math.inf

    def process_request(self, request: Any, client_address: Any) -> None:
        # pace the accept loop: beyond MAX_REQUESTS_PER_S the clients wait in the kernel's listen
        # queue, where they cost the control loop nothing (no thread, no interpreter lock)
        now = time.monotonic()
        self._next_s = max(self._next_s + 1.0 / MAX_REQUESTS_PER_S, now)
        if self._next_s > now:
            time.sleep(self._next_s - now)
        self._pool.submit(self._work, request, client_address)

    def _work(self, request: socket, client_address: Any) -> None:
        try:
            self.finish_request(request, client_address)
        except Exception:
            self.handle_error(request, client_address)
        finally:
            self.shutdown_request(request)

    def handle_error(self, request: Any, client_address: Any) -> None:
        with self._errors_lock:
            self.client_errors += 1

    def server_close(self) -> None:
        super().server_close()
        self._pool.shutdown(wait=False, cancel_futures=True)


class ControlPanel:
    """The HTTP server in a background thread; `inputs` is what the live loop reads."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8765,
        hold_s: float = 0.25,
        token: str | None = None,
    ) -> None:
        if host not in ("127.0.0.1", "localhost", "::1"):
            raise ConfigError(f"panel host {host!r}: loopback only (127.0.0.1, localhost, ::1)")
        self.inputs = PanelInputs()
        self.hold_s = hold_s
        self.token = token if token is not None else secrets.token_urlsafe(16)
        self.teach_device = PanelTeachDevice(self.inputs)
        self._server = _PanelServer((host, port), _handler(self.inputs, self.token, 0))
        bound_port = int(self._server.server_address[1])
        self._server.RequestHandlerClass = _handler(self.inputs, self.token, bound_port)
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    @property
    def base_url(self) -> str:
        """Where the page and the API are served."""
        address, port = self._server.server_address[:2]
        name = address.decode() if isinstance(address, bytes) else str(address)
        name = f"[{name}]" if ":" in name else name
        return f"http://{name}:{port}/"

    @property
    def url(self) -> str:
        """The page with the session's token (what to open in the browser)."""
        return f"{self.base_url}?token={self.token}"

    @property
    def client_errors(self) -> int:
        """Requests that ended in a client error (hang-up, timeout, garbage)."""
        return self._server.client_errors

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
<html><head><meta charset="utf-8"><title>nullspace_balance live: JSON API</title></head><body>
<h1>nullspace_balance live: the JSON API for scripts</h1>
<p>The browser GUI is <code>nullspace-balance lab</code> (a 3D scene, gizmos, sliders, plots).
This server takes the requests of scripts, on loopback only:</p>
<pre>
GET  /api/state       the loop's latest state (JSON)
POST /api/twist       {"twist": [vx, vy, vz, wx, wy, wz]}   elbow twist [m/s, rad/s], world
POST /api/push        {"force_n": [fx, fy, fz]}             force on the push link [N], world
POST /api/obstacle    {"offset_m": [dx, dy, dz]}            sphere offset from its start [m]
</pre>
<p>A POST needs <code>Content-Type: application/json</code>, this page's <code>Origin</code> and the
session token (printed at start) in <code>X-Panel-Token</code>; repeat a held input every 100 ms
(older than 0.25 s it counts as released).</p>
</body></html>
"""
