"""One interface for every input device: the latest timestamped sample, and when it is stale.

A device is polled by its subtask once per control step with the controller's clock. A sample older
than the configured timeout is stale: the subtask then goes to zero (DESIGN.md section 10).
Backends: scripted (scenarios, tests), the keyboard (`keyboard.py`), a 3Dconnexion SpaceMouse
(`spacemouse.py`), the JSON API's and the lab's elbow jog (`live/`). The keyboard, the SpaceMouse and the
JSON API are fed from other threads (a key callback, a HID reader, web requests): each dates its
sample with the controller clock minus the wall-clock age of its last input, so it goes stale as the
controller's time passes.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np


@dataclass(frozen=True, eq=False)
class DeviceSample:
    """A device reading and the time it was taken [s, controller clock]."""

    t_s: float
    value: np.ndarray


class Device(Protocol):
    """Anything that reports timestamped samples (twist [m/s, rad/s] or position [m])."""

    @property
    def name(self) -> str:
        """Identifier in logs."""
        ...

    def latest(self, t_s: float) -> DeviceSample | None:
        """The newest sample published at or before `t_s`, or None if there never was one."""
        ...


def fresh_value(device: Device, t_s: float, timeout_s: float) -> np.ndarray | None:
    """The device's latest value if it is at most `timeout_s` old and finite, else None (stale)."""
    sample = device.latest(t_s)
    if sample is None or t_s - sample.t_s > timeout_s:
        return None
    value = sample.value
    # v.v is finite iff every entry is (an overflowing sum falls back to the entry-wise test)
    if not (math.isfinite(np.vdot(value, value)) or np.all(np.isfinite(value))):
        return None
    return value


def published_at(start_s: float, period_s: float, stop_s: float, t_s: float) -> tuple[Any, float]:
    """(k, t_k): the index and time of the last sample published at or before `t_s` by a device
    publishing every `period_s` from `start_s` until `stop_s` (t_s >= start_s); k an int, or
    inf / NaN where the time is. t_k = start_s + k period_s, as `ScriptedDevice.latest` dates it."""
    t_pub = min(t_s, stop_s)
    x = (t_pub - start_s) / period_s + 1e-9
    # np.floor's value: math.floor's integer is exact in the product (|k| < 2**53); inf and
    # NaN stay what they are
    k = math.floor(x) if math.isfinite(x) else x
    return k, float(start_s + k * period_s)


@dataclass(frozen=True, eq=False)
class SampleTable:
    """A scripted device's samples computed before a run: `values[k]` = signal(t_k) (read-only,
    float64, one row per sample k < `count`), as `ScriptedDevice.latest` would return them;
    `rows` their views, `flat` a memoryview of all values in row order (`width` per row, for
    item copies without numpy calls) and `finite[k]` `fresh_value`'s finiteness test of row k.
    No memoryview is kept: a tabulated device pickles and copies like the device."""

    values: np.ndarray
    rows: tuple[np.ndarray, ...]
    finite: tuple[bool, ...]
    width: int

    @property
    def count(self) -> int:
        """The number of samples."""
        return len(self.rows)

    @property
    def flat(self) -> memoryview:
        """All values in row order, a read-only memoryview (made per access: take it once)."""
        return self.values.reshape(-1).data

    @staticmethod
    def of(samples: list[np.ndarray]) -> SampleTable | None:
        """The table of `samples` (None: none, or not all float64 of one shape)."""
        if not samples:
            return None
        shape = samples[0].shape
        if any(s.dtype != np.float64 or s.shape != shape for s in samples):
            return None
        values = np.array(samples, dtype=float)
        values.setflags(write=False)
        rows = tuple(values[k] for k in range(values.shape[0]))
        finite = tuple(_is_finite(row) for row in rows)
        return SampleTable(values, rows, finite, int(np.prod(shape, dtype=int)))


def _is_finite(value: np.ndarray) -> bool:
    """`fresh_value`'s finiteness test."""
    return bool(math.isfinite(np.vdot(value, value)) or np.all(np.isfinite(value)))


@dataclass(frozen=True, eq=False)
class ScriptedDevice:
    """A device that publishes `signal(t)` every `period_s`, from `start_s` until `stop_s`.

    After `stop_s` it falls silent (its last sample grows stale): that is how tests and scenarios
    emulate a teach device or tracker that drops out. `tabulated(until_s)`: the same device with
    its samples up to `until_s` computed beforehand (`table`), for a `signal` that is a function
    of t alone (a script); `latest` then returns the table's rows (the same values), and the IK's
    staging copies them without a sample object (`ik.stepper`).
    """

    name: str
    signal: Callable[[float], np.ndarray]
    period_s: float = 0.02
    start_s: float = 0.0
    stop_s: float = float("inf")
    table: SampleTable | None = field(default=None, repr=False)

    def latest(self, t_s: float) -> DeviceSample | None:
        if t_s < self.start_s:
            return None
        k, t_sample = published_at(self.start_s, self.period_s, self.stop_s, t_s)
        table = self.table
        if table is not None and type(k) is int and 0 <= k < len(table.rows):
            value = table.rows[k]
        else:
            value = np.asarray(self.signal(t_sample), dtype=float)
        sample = object.__new__(DeviceSample)  # = DeviceSample(...) without the frozen __init__
        sample.__dict__.update(t_s=t_sample, value=value)
        return sample

    def tabulated(self, until_s: float) -> ScriptedDevice:
        """This device with `table`: signal(t_k) for every sample published at or before
        `until_s` (its value as `latest` computes it, then read-only); itself when there is
        none, or the samples are not float64 arrays of one shape (`latest` as before)."""
        if not until_s >= self.start_s:
            return self
        last, _ = published_at(self.start_s, self.period_s, self.stop_s, until_s)
        if type(last) is not int:
            return self
        samples = [
            np.asarray(self.signal(float(self.start_s + k * self.period_s)), dtype=float)
            for k in range(last + 1)
        ]
        table = SampleTable.of(samples)
        return self if table is None else dataclasses.replace(self, table=table)
