"""Property tests (hypothesis) on the panel API: any body is accepted only if it is what the API
documents (an oracle written from the docstring), else refused with 400/413 and a one-line JSON
error; the nesting check agrees with the JSON parser's depth."""

from __future__ import annotations

import http.client
import json
import math
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nullspace_balance.live.panel import MAX_BODY_BYTES, ControlPanel, json_depth_within

BOUNDED = settings(
    max_examples=80,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
LIMITS = {"/api/twist": ("twist", 6, 0.5), "/api/push": ("force_n", 3, 200.0)}

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**30), max_value=10**30)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=7) | st.dictionaries(st.text(max_size=8), inner),
    max_leaves=12,
)


def _depth(value: object) -> int:
    if isinstance(value, list):
        return 1 + max((_depth(v) for v in value), default=0)
    if isinstance(value, dict):
        return 1 + max((_depth(v) for v in value.values()), default=0)
    return 0


def _valid(path: str, body: object) -> bool:
    """The documented API: {"<key>": [n numbers]}, finite, |v| <= limit, no booleans."""
    key, n, limit = LIMITS[path]
    if not isinstance(body, dict) or set(body) != {key}:
        return False
    v = body[key]
    return (
        isinstance(v, list)
        and len(v) == n
        and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
        and all(math.isfinite(float(x)) and abs(float(x)) <= limit for x in v)
        and _depth(body) <= 4
    )


@pytest.fixture(scope="module")
def panel() -> Iterator[ControlPanel]:
    with ControlPanel(port=0) as served:
        yield served


def _post(panel: ControlPanel, path: str, raw: bytes) -> tuple[int, bytes]:
    host, port = panel.base_url.removeprefix("http://").rstrip("/").rsplit(":", 1)
    conn = http.client.HTTPConnection(host, int(port), timeout=10)
    try:
        conn.request(
            "POST",
            path,
            body=raw,
            headers={
                "Origin": panel.base_url.rstrip("/"),
                "Content-Type": "application/json",
                "X-Panel-Token": panel.token,
            },
        )
        response = conn.getresponse()
        return response.status, response.read()
    finally:
        conn.close()


def _one_line_error(reply: bytes) -> None:
    body: Any = json.loads(reply)
    assert set(body) == {"error"} and "\n" not in body["error"] and len(body["error"]) < 300


@BOUNDED
@given(path=st.sampled_from(sorted(LIMITS)), body=json_values, wrap=st.booleans())
def test_json_bodies_are_accepted_exactly_when_valid(
    panel: ControlPanel, path: str, body: object, wrap: bool
) -> None:
    if wrap:  # mostly the right key, with anything inside
        body = {LIMITS[path][0]: body}
    raw = json.dumps(body).encode()
    code, reply = _post(panel, path, raw)
    if len(raw) > MAX_BODY_BYTES:
        assert code == 413
    elif _valid(path, body):
        assert code == 200, reply
    else:
        assert code == 400, (body, reply)
    if code != 200:
        _one_line_error(reply)


@BOUNDED
@given(raw=st.binary(max_size=600))
def test_random_bytes_are_refused_in_one_line(panel: ControlPanel, raw: bytes) -> None:
    code, reply = _post(panel, "/api/twist", raw)
    try:
        valid = _valid("/api/twist", json.loads(raw))
    except (ValueError, RecursionError):
        valid = False
    assert code == (200 if valid else 400)
    if code != 200:
        _one_line_error(reply)


@settings(max_examples=100, deadline=None)
@given(value=json_values, limit=st.integers(min_value=0, max_value=6))
def test_the_nesting_check_agrees_with_the_parsed_depth(value: object, limit: int) -> None:
    raw = json.dumps(value).encode()
    assert json_depth_within(raw, limit) == (_depth(value) <= limit)
