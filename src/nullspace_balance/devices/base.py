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

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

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


@dataclass(frozen=True, eq=False)
class ScriptedDevice:
    """A device that publishes `signal(t)` every `period_s`, from `start_s` until `stop_s`.

    After `stop_s` it falls silent (its last sample grows stale): that is how tests and scenarios
    emulate a teach device or tracker that drops out.
    """

    name: str
    signal: Callable[[float], np.ndarray]
    period_s: float = 0.02
    start_s: float = 0.0
    stop_s: float = float("inf")

    def latest(self, t_s: float) -> DeviceSample | None:
        if t_s < self.start_s:
            return None
        t_pub = min(t_s, self.stop_s)
        x = (t_pub - self.start_s) / self.period_s + 1e-9
        # np.floor's value: math.floor's integer is exact in the product (|k| < 2**53); inf and
        # NaN stay what they are
        k = math.floor(x) if math.isfinite(x) else x
        t_sample = float(self.start_s + k * self.period_s)
        sample = object.__new__(DeviceSample)  # = DeviceSample(...) without the frozen __init__
        sample.__dict__.update(t_s=t_sample, value=np.asarray(self.signal(t_sample), dtype=float))
        return sample
