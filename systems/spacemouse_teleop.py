"""Teleoperation with two 3Dconnexion SpaceMice (the paper's devices, §III-A), one per hand,
both at once. The same outputs as every teleop device (TwoHandDevice).

Optional: needs `pip install -e ".[spacemouse]"` (pyspacemouse) and the devices plugged in.
Each device's six axes (x, y, z, roll, pitch, yaw in [-1, 1]) are its hand's world-frame
twist [roll, pitch, yaw, x, y, z] scaled by SPEED; the first button of the right hand's
device toggles the right hand's contact request (once per press).
"""
from __future__ import annotations

import numpy as np

from common.errors import UserError, optional_import
from systems.two_hand_device import HANDS, MEMORY, TwoHandDevice, deadzone, toggle_on_press

SPEED = (0.6, 0.15)  # rad/s and m/s at full deflection
DEADZONE = 0.05
EXTRA = "spacemouse"  # the optional extra of pyproject.toml that installs pyspacemouse


def import_pyspacemouse():
    """pyspacemouse, or a UserError naming the optional extra that installs it."""
    return optional_import("pyspacemouse", f"--device spacemouse needs the optional extra '{EXTRA}' "
                                           f"(pyspacemouse): pip install -e '.[{EXTRA}]'")


def open_devices(count: int = len(HANDS)):
    """The readers of `count` SpaceMice (left hand first): each a callable returning the
    device's state (x, y, z, roll, pitch, yaw, buttons)."""
    pyspacemouse = import_pyspacemouse()
    readers = []
    for k in range(count):
        dev = pyspacemouse.open(DeviceNumber=k)
        if not dev:
            raise UserError(f"--device spacemouse: SpaceMouse #{k} not found: expected {count} "
                            "devices plugged in (one per hand)")
        readers.append(dev.read)
    return readers


class SpaceMouseTeleop(TwoHandDevice):
    """Outputs <hand>.velocity_command (6) for each hand and right_hand.contact_request (1).

    readers: one callable per hand (left, right) returning its device's state, an object
    with x, y, z, roll, pitch, yaw and buttons (pyspacemouse's state tuple); None opens the
    plugged-in devices (open_devices)."""

    def __init__(self, readers=None, *, period: float = 0.01):
        self._readers = list(readers) if readers is not None else open_devices()
        if len(self._readers) != len(HANDS):
            raise UserError(f"SpaceMouse teleop: {len(self._readers)} device readers, expected "
                            f"{len(HANDS)} (one per hand: {', '.join(HANDS)})")
        super().__init__(memory=[0.0], period=period)   # memory: the button down at the last tick

    def _read(self, x: np.ndarray) -> None:
        w, v = SPEED
        for k, read in enumerate(self._readers):
            s = read()
            axes = deadzone([s.roll, s.pitch, s.yaw, s.x, s.y, s.z], DEADZONE)
            x[6 * k:6 * k + 6] = np.r_[w * axes[:3], v * axes[3:]]
            if HANDS[k] == "right_hand":
                toggle_on_press(x, bool(s.buttons and s.buttons[0]), MEMORY)
