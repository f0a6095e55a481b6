"""The keyboard as a teach device (eq. 23-24): numeric-keypad keys jog the elbow frame in 6 DOF.

The MuJoCo viewer passes every key-down event (a press, and the OS's auto-repeat while a key is
held) to `key_callback` with the GLFW key code. Every letter and most other keys are the viewer's
own shortcuts, so the jog keys are on the numeric keypad, which the viewer leaves alone:

    keypad 8 / 2   +x / -x        keypad 5   switch translate <-> rotate
    keypad 6 / 4   +y / -y        keypad 0   stop (the device falls silent at once)
    keypad 9 / 3   +z / -z

In "translate" the keys command a world-frame velocity of `teach.keyboard_speed_m_s`, in "rotate"
an angular velocity of `teach.keyboard_angular_speed_rad_s` about the same world axis (acted on
when `interaction.command_position_only = false`, else only the translation rows are commanded).
A key-down commands its motion for `teach.keyboard_hold_s` (longer than the OS's auto-repeat delay,
so a held key moves smoothly); after that the device is silent and its last sample goes stale
after `interaction.device_timeout_s`, like any other device.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping

import numpy as np

from nullspace_balance.devices.base import DeviceSample

# GLFW key codes of the numeric keypad
KP_0, KP_2, KP_3, KP_4, KP_5, KP_6, KP_8, KP_9 = 320, 322, 323, 324, 325, 326, 328, 329

# key -> (world axis 0..2, sign)
JOG_KEYS: Mapping[int, tuple[int, float]] = {
    KP_8: (0, 1.0),
    KP_2: (0, -1.0),
    KP_6: (1, 1.0),
    KP_4: (1, -1.0),
    KP_9: (2, 1.0),
    KP_3: (2, -1.0),
}
MODE_KEY = KP_5
STOP_KEY = KP_0
KEY_HELP = "keypad 8/2 x, 6/4 y, 9/3 z; 5 translate/rotate; 0 stop"


class KeyboardTeachDevice:
    """Key-down events -> a twist [v (m/s), w (rad/s)] in the world frame (`devices.base.Device`).

    `key_callback` runs on the viewer's thread; `latest` on the control loop's. A sample's time is
    the controller clock minus the wall-clock age of the key's command (as the browser panel's), so
    a released key goes stale like an unplugged device.
    """

    name = "keyboard"

    def __init__(
        self,
        speed_m_s: float,
        angular_speed_rad_s: float,
        hold_s: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.speed_m_s = speed_m_s
        self.angular_speed_rad_s = angular_speed_rad_s
        self.hold_s = hold_s
        self._clock = clock
        self._lock = threading.Lock()
        self.rotate = False  # the mode: keys translate (False) or rotate (True) the elbow frame
        self._twist = np.zeros(6)
        self._until_wall_s = -np.inf  # the last key's command lasts until then

    @property
    def mode(self) -> str:
        """ "translate" or "rotate"."""
        return "rotate" if self.rotate else "translate"

    def key_callback(self, key: int) -> None:
        """A key-down event (GLFW key code); keys other than the documented ones are ignored."""
        now = self._clock()
        with self._lock:
            if key == MODE_KEY:
                self.rotate = not self.rotate
                self._until_wall_s = -np.inf  # a switch stops the current motion
            elif key == STOP_KEY:
                self._until_wall_s = -np.inf
            elif key in JOG_KEYS:
                axis, sign = JOG_KEYS[key]
                twist = np.zeros(6)
                if self.rotate:
                    twist[3 + axis] = sign * self.angular_speed_rad_s
                else:
                    twist[axis] = sign * self.speed_m_s
                self._twist = twist
                self._until_wall_s = now + self.hold_s

    def latest(self, t_s: float) -> DeviceSample | None:
        with self._lock:
            until, twist = self._until_wall_s, self._twist
        if not np.isfinite(until):
            return None
        age_s = max(0.0, self._clock() - until)  # 0 while the command lasts, then growing
        return DeviceSample(t_s - age_s, twist.copy())
