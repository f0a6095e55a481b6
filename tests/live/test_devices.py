"""The keyboard and SpaceMouse teach devices: what a key or a HID report commands (signs, units,
dead-band), that a silent device goes stale, and that the keypad moves the simulated elbow while
the rod stays up."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass

import mujoco
import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.devices.base import fresh_value
from nullspace_balance.devices.keyboard import KP_0, KP_2, KP_5, KP_6, KP_8, KeyboardTeachDevice
from nullspace_balance.devices.spacemouse import (
    SpaceMouseReader,
    SpaceMouseTeachDevice,
    poll_once,
    twist_from_state,
)
from nullspace_balance.live.desktop import run_live

TIMEOUT_S = load_config().interaction.device_timeout_s


class Clock:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


def test_keypad_keys_command_the_documented_twist_and_go_stale() -> None:
    clock = Clock()
    kb = KeyboardTeachDevice(0.03, 0.2, hold_s=0.7, clock=clock)
    assert kb.latest(5.0) is None  # no key yet
    kb.key_callback(87)  # "W": the viewer's wireframe shortcut, not a jog key
    assert kb.latest(5.0) is None
    kb.key_callback(KP_8)
    np.testing.assert_allclose(fresh_value(kb, 5.0, TIMEOUT_S), [0.03, 0, 0, 0, 0, 0])
    clock.now_s += 0.69  # still within the key's hold (a held key repeats before it ends)
    np.testing.assert_allclose(fresh_value(kb, 5.69, TIMEOUT_S), [0.03, 0, 0, 0, 0, 0])
    clock.now_s += 0.01 + TIMEOUT_S + 0.01  # no key since: stale
    assert fresh_value(kb, 5.8 + TIMEOUT_S, TIMEOUT_S) is None
    kb.key_callback(KP_2)
    np.testing.assert_allclose(fresh_value(kb, 7.0, TIMEOUT_S), [-0.03, 0, 0, 0, 0, 0])
    kb.key_callback(KP_5)  # rotate: the switch also stops the motion
    assert kb.mode == "rotate" and fresh_value(kb, 7.0, TIMEOUT_S) is None
    kb.key_callback(KP_6)
    np.testing.assert_allclose(fresh_value(kb, 7.0, TIMEOUT_S), [0, 0, 0, 0, 0.2, 0])
    kb.key_callback(KP_0)  # stop: silent at once
    assert fresh_value(kb, 7.0, TIMEOUT_S) is None


class KeypadViewer:
    """A stand-in viewer that holds keypad 6 (+y) from sync 300 to 800, auto-repeating every
    40 ms of simulated time, and moves the keyboard's clock with the simulation."""

    def __init__(self, data: mujoco.MjData, kb: KeyboardTeachDevice, clock: Clock) -> None:
        self.data, self.kb, self.clock, self.count = data, kb, clock, 0
        self.texts: list[object] = []

    def __enter__(self) -> KeypadViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def is_running(self) -> bool:
        return self.count < 1100

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        yield

    def set_texts(self, texts: list[object]) -> None:
        self.texts = texts

    def sync(self) -> None:
        self.count += 1
        self.clock.now_s = float(self.data.time)
        if 300 <= self.count < 800 and self.count % 7 == 0:  # 42 ms at 6 ms per step
            self.kb.key_callback(KP_6)


@pytest.mark.acceptance
def test_the_keypad_moves_the_elbow_along_y_while_the_rod_stays_up() -> None:
    config = load_config()
    clock = Clock()
    kb = KeyboardTeachDevice(0.03, 0.2, hold_s=0.2, clock=clock)
    viewers: list[KeypadViewer] = []
    elbow: dict[str, np.ndarray] = {}

    def factory(model: mujoco.MjModel, data: mujoco.MjData) -> KeypadViewer:
        elbow["start"] = data.site("elbow").xpos.copy()
        viewers.append(KeypadViewer(data, kb, clock))
        elbow["data"] = data  # type: ignore[assignment]
        return viewers[-1]

    summary = run_live(
        config, viewer_factory=factory, real_time=False, teach_device=kb, key_help="keys"
    )
    moved = elbow["data"].site("elbow").xpos - elbow["start"]  # type: ignore[attr-defined]
    assert summary.stop_reason == "none" and summary.tilt_max_deg < 6.0
    # held 3 s at 0.03 m/s: about 9 cm along +y (the height hold and balance take some)
    assert moved[1] > 0.04, moved
    assert abs(moved[0]) < 0.5 * moved[1]
    labels = viewers[0].texts[0][2]  # type: ignore[index]
    assert "supervisor" in labels and "IK mode" in labels and "obstacle" in labels


@dataclass
class State:
    """Shaped like pyspacemouse's SpaceMouseState."""

    t: float = -1.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0


def test_spacemouse_axes_map_to_a_world_twist_with_a_deadband() -> None:
    v = twist_from_state(State(x=1.0, y=-0.5, z=0.04, yaw=-2.0), 0.1, 0.5, 0.05)
    np.testing.assert_allclose(v, [0.1, -0.1 * 0.45 / 0.95, 0.0, 0.0, 0.0, -0.5])
    assert np.all(twist_from_state(State(x=np.nan), 0.1, 0.5, 0.05) == 0.0)


class ScriptedSource:
    """A device that reports `states` (one per read, time stamps changing), then nothing new."""

    def __init__(self, states: list[State]) -> None:
        self.states, self.reads, self.closed = states, 0, False

    def read(self) -> State:
        i = min(self.reads, len(self.states) - 1)
        self.reads += 1
        return self.states[i]

    def close(self) -> None:
        self.closed = True


def test_a_spacemouse_that_stops_sending_goes_stale() -> None:
    clock = Clock()
    device = SpaceMouseTeachDevice(0.1, 0.5, 0.05, clock=clock)
    source = ScriptedSource([State(t=1.0, z=1.0), State(t=1.1, z=0.5)])
    last = float("nan")
    for _ in range(5):  # two reports, then the same state again and again: not new
        last = poll_once(source, device, last)
        clock.now_s += 0.01
    assert device.reports == 2
    np.testing.assert_allclose(device.latest(10.0).value, [0, 0, 0.1 * 0.45 / 0.95, 0, 0, 0])  # type: ignore[union-attr]
    assert fresh_value(device, 10.0, TIMEOUT_S) is not None  # 30 ms old
    clock.now_s += TIMEOUT_S
    assert fresh_value(device, 10.0, TIMEOUT_S) is None  # silent: stale
    with SpaceMouseReader(source, device, 0.001):  # the thread polls, and closes the source
        pass
    assert source.closed


def test_raw_hid_reports_through_pyspacemouse_become_the_twist() -> None:
    """A synthetic HID stream of a SpaceNavigator (report 1: translation, report 2: rotation,
    little-endian int16, full scale 350) through pyspacemouse's own decoding."""
    try:
        import pyspacemouse
    except (ImportError, OSError) as exc:  # not installed, or hidapi missing (easyhid's dlopen)
        if os.environ.get("CI"):
            pytest.fail(f"CI must have pyspacemouse and hidapi (.ci/run installs them): {exc}")
        pytest.skip(f"pyspacemouse unusable ({exc}): pip install 'nullspace_balance[spacemouse]'")

    def report(channel: int, a: int, b: int, c: int) -> bytes:
        return bytes([channel]) + b"".join(v.to_bytes(2, "little", signed=True) for v in (a, b, c))

    class FakeHid:
        def __init__(self, reports: list[bytes]) -> None:
            self.reports = list(reports)

        def read(self, size: int) -> bytes:
            return self.reports.pop(0) if self.reports else b""

        def close(self) -> None:
            return None

    info = pyspacemouse.apply_axis_convention(
        pyspacemouse.get_device_specs()["SpaceNavigator"], pyspacemouse.AxisConvention.HID_Z_UP
    )
    # HID: +x right, +y toward the user, +z down; HID_Z_UP flips y and z (away, up)
    hid = FakeHid([report(1, 350, 175, -350), report(2, 0, 0, 350)])
    source = pyspacemouse.SpaceMouseDevice(info, hid)  # type: ignore[arg-type]
    clock = Clock()
    device = SpaceMouseTeachDevice(0.1, 0.5, 0.05, clock=clock)
    last = float("nan")
    for _ in range(4):
        last = poll_once(source, device, last)
    assert device.reports == 2
    twist = device.latest(0.0).value  # type: ignore[union-attr]
    live = (0.5 - 0.05) / 0.95
    np.testing.assert_allclose(twist[:3], [0.1, -0.1 * live, 0.1], atol=1e-12)
    np.testing.assert_allclose(twist[3:], [0.0, 0.0, -0.5], atol=1e-12)  # HID +Rz: clockwise
