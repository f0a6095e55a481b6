"""A 3Dconnexion SpaceMouse as a teach device (eq. 23-24), through pyspacemouse (optional extra
`nullspace_balance[spacemouse]`; hidapi underneath).

A reader thread polls the device every `teach.spacemouse_poll_period_s`; each new HID report
(pyspacemouse's state time stamp changes) becomes one sample. The six axes, in pyspacemouse's
`HID_Z_UP` convention (x right, y away from the user, z up; roll, pitch, yaw about them,
right-handed), each in [-1, 1], are mapped onto the world axes: after a dead-band of
`teach.spacemouse_deadband`, full deflection is `teach.spacemouse_speed_max_m_s` along an axis and
`teach.spacemouse_angular_speed_max_rad_s` about it. A device at rest or unplugged sends no more
reports: its last sample goes stale after `interaction.device_timeout_s` and the elbow holds still.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, Protocol

import numpy as np

from nullspace_balance.devices.base import DeviceSample
from nullspace_balance.errors import ConfigError

INSTALL_HINT = (
    "pip install 'nullspace_balance[spacemouse]' (pyspacemouse; it needs the hidapi library)"
)


class SpaceMouseStateLike(Protocol):
    """What pyspacemouse's `SpaceMouseState` has: the report's time and the six axes in [-1, 1]."""

    t: float
    x: float
    y: float
    z: float
    roll: float
    pitch: float
    yaw: float


class StateSource(Protocol):
    """pyspacemouse's `SpaceMouseDevice`: `read()` returns the state after the pending report."""

    def read(self) -> SpaceMouseStateLike: ...

    def close(self) -> None: ...


def twist_from_state(
    state: SpaceMouseStateLike,
    speed_max_m_s: float,
    angular_speed_max_rad_s: float,
    deadband: float,
) -> np.ndarray:
    """[v (m/s), w (rad/s)] in the world frame: each axis value past the dead-band, rescaled so
    full deflection (1) gives the maximum speed; values beyond [-1, 1] are clipped."""
    axes = np.clip(
        np.array([state.x, state.y, state.z, state.roll, state.pitch, state.yaw], dtype=float),
        -1.0,
        1.0,
    )
    if not np.all(np.isfinite(axes)):
        return np.zeros(6)
    live = np.sign(axes) * np.maximum(np.abs(axes) - deadband, 0.0) / (1.0 - deadband)
    scale = np.array([speed_max_m_s] * 3 + [angular_speed_max_rad_s] * 3)
    return live * scale


class SpaceMouseTeachDevice:
    """The SpaceMouse's latest report as a twist sample (`devices.base.Device`); `feed` is called
    by the reader thread (or a test) with each new state."""

    name = "spacemouse"

    def __init__(
        self,
        speed_max_m_s: float,
        angular_speed_max_rad_s: float,
        deadband: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 0.0 <= deadband < 1.0:
            raise ConfigError(f"teach.spacemouse_deadband {deadband}: [0, 1) accepted")
        self.speed_max_m_s = speed_max_m_s
        self.angular_speed_max_rad_s = angular_speed_max_rad_s
        self.deadband = deadband
        self._clock = clock
        self._lock = threading.Lock()
        self._last: tuple[float, np.ndarray] | None = None  # (wall time, twist)
        self.reports = 0

    def feed(self, state: SpaceMouseStateLike) -> None:
        """One new report."""
        twist = twist_from_state(
            state, self.speed_max_m_s, self.angular_speed_max_rad_s, self.deadband
        )
        with self._lock:
            self._last = (self._clock(), twist)
            self.reports += 1

    def latest(self, t_s: float) -> DeviceSample | None:
        with self._lock:
            last = self._last
        if last is None:
            return None
        wall_s, twist = last
        return DeviceSample(t_s - max(0.0, self._clock() - wall_s), twist.copy())


def poll_once(source: StateSource, device: SpaceMouseTeachDevice, last_t: float) -> float:
    """Read the source; feed the device if the state is new (its time stamp changed). Returns the
    time stamp seen."""
    state = source.read()
    if state.t != last_t:
        device.feed(state)
    return float(state.t)


class SpaceMouseReader:
    """The reader thread: polls `source` until closed (a context manager; closes the source)."""

    def __init__(
        self, source: StateSource, device: SpaceMouseTeachDevice, poll_period_s: float
    ) -> None:
        self.source = source
        self.device = device
        self.poll_period_s = poll_period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="spacemouse", daemon=True)
        self.error: str = ""

    def _run(self) -> None:
        last_t = float("nan")
        try:
            while not self._stop.wait(self.poll_period_s):
                last_t = poll_once(self.source, self.device, last_t)
        except Exception as exc:  # unplugged: the device falls silent and goes stale
            self.error = f"{type(exc).__name__}: {exc}"

    def __enter__(self) -> SpaceMouseReader:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        with contextlib.suppress(Exception):
            self.source.close()


def open_spacemouse() -> Any:
    """Open the first connected SpaceMouse (pyspacemouse, non-blocking reads, HID_Z_UP axes).
    Raises ImportError when pyspacemouse or hidapi is missing, OSError / RuntimeError when no
    device is found."""
    import pyspacemouse  # an optional extra: ImportError (or OSError from hidapi) if missing

    return pyspacemouse.open(nonblocking=True, axis_convention=pyspacemouse.AxisConvention.HID_Z_UP)


@contextlib.contextmanager
def spacemouse_device(
    speed_max_m_s: float,
    angular_speed_max_rad_s: float,
    deadband: float,
    poll_period_s: float,
    opener: Callable[[], StateSource] = open_spacemouse,
) -> Iterator[SpaceMouseTeachDevice]:
    """The teach device with its reader thread running for the `with` block."""
    device = SpaceMouseTeachDevice(speed_max_m_s, angular_speed_max_rad_s, deadband)
    with SpaceMouseReader(opener(), device, poll_period_s):
        yield device
