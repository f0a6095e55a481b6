"""A tabulated `ScriptedDevice` (`tabulated`: its samples computed before the run) publishes what
the device computing `signal(t)` on every call publishes: the same sample times, the same values
bit for bit (read-only), the same silences, before the table's start, after the device's stop and
past the table's end (computed on the call, as before)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nullspace_balance.devices.base import ScriptedDevice, fresh_value, published_at


def _twist(t_s: float) -> np.ndarray:
    value = np.array([math.sin(3.0 * t_s), 0.1 * t_s, -0.2, 0.0, math.cos(t_s), 1e-3])
    if math.sin(11.0 * t_s) > 0.8:
        value[2] = math.nan
    return value


TIMES = [
    -1.0, 0.0, 0.1, 0.25, 0.2500000001, 0.2499999999, 0.3, 0.31, 0.6, 0.606, 0.89, 0.9, 0.95,
    1.1, 2.0, 5.0, *[k * 0.006 for k in range(300)],
    *[0.05 + k * 0.012 for k in range(100)],
]  # fmt: skip


@pytest.mark.parametrize(
    ("start_s", "stop_s", "until_s"),
    [(0.0, math.inf, 1.0), (0.25, math.inf, 1.0), (0.0, 0.6, 1.0), (0.1, 0.9, 3.0)],
)
def test_tabulated_latest_equals_the_script(start_s: float, stop_s: float, until_s: float) -> None:
    calls: list[float] = []

    def signal(t_s: float) -> np.ndarray:
        calls.append(t_s)
        return _twist(t_s)

    device = ScriptedDevice("teach", _twist, period_s=0.012, start_s=start_s, stop_s=stop_s)
    table = ScriptedDevice("teach", signal, 0.012, start_s, stop_s).tabulated(until_s)
    assert table.table is not None and device.table is None
    built = len(calls)
    assert built == table.table.count > 10
    for t in TIMES:
        a, b = device.latest(t), table.latest(t)
        if a is None:
            assert b is None, t
            continue
        assert b is not None
        assert a.t_s == b.t_s, t
        np.testing.assert_array_equal(a.value, b.value, err_msg=str(t))
        a_fresh, b_fresh = fresh_value(device, t, 0.05), fresh_value(table, t, 0.05)
        assert (a_fresh is None) == (b_fresh is None), t
    # past the table's end the script is called (as an untabulated device does), never before
    late = [t for t in calls[built:] if t > until_s]
    assert len(late) == len(calls) - built
    assert bool(late) == (stop_s > until_s)
    row = table.latest(0.5)
    assert row is not None and not row.value.flags.writeable


def test_published_at_is_latest_s_rule() -> None:
    device = ScriptedDevice("d", _twist, period_s=0.01, start_s=0.003, stop_s=0.5)
    assert published_at(0.0, 0.01, math.inf, math.inf) == (math.inf, math.inf)
    assert math.isnan(published_at(0.0, 0.01, math.inf, math.nan)[1])
    for t in TIMES:
        sample = device.latest(t)
        if sample is None:
            continue
        k, t_k = published_at(0.003, 0.01, 0.5, t)
        assert t_k == sample.t_s
        if type(k) is int:
            assert t_k == float(0.003 + k * 0.01)


def test_tabulated_refuses_what_it_cannot_table() -> None:
    """Samples of changing shape, a time before the start: the device itself (no table)."""
    ragged = ScriptedDevice("r", lambda t: np.zeros(3 if t < 0.05 else 2), period_s=0.01)
    assert ragged.tabulated(0.2) is ragged
    late = ScriptedDevice("l", _twist, period_s=0.01, start_s=1.0)
    assert late.tabulated(0.5) is late
    scalar = ScriptedDevice("s", lambda t: np.float64(t), period_s=0.01).tabulated(0.1)
    assert scalar.table is not None and scalar.table.width == 1
    sample = scalar.latest(0.055)
    assert sample is not None and float(sample.value) == sample.t_s == 0.05


def _script(t_s: float) -> np.ndarray:
    return np.array([t_s, 2.0 * t_s, 0.5])


def test_a_tabulated_device_pickles_and_copies() -> None:
    import copy
    import pickle

    device = ScriptedDevice("tracker", _script, period_s=0.01).tabulated(0.5)
    for other in (pickle.loads(pickle.dumps(device)), copy.deepcopy(device)):
        assert other.table is not None and other.table.count == device.table.count  # type: ignore[union-attr]
        for t in (0.0, 0.123, 0.49, 0.8):
            a, b = device.latest(t), other.latest(t)
            assert a is not None and b is not None and a.t_s == b.t_s
            np.testing.assert_array_equal(a.value, b.value)
