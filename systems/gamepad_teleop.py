"""Teleoperation of both hands at once from a gamepad, through Meshcat's gamepad support
(`Meshcat.GetGamepad()`: the browser's Gamepad API, standard layout, read while the Meshcat
page has the focus). The same outputs as every teleop device (TwoHandDevice).

Mapping (world frame; the operator stands behind the robot, +x ahead, +y to the left):
  left stick              left hand: push = +x, left = +y
  right stick             right hand: push = +x, left = +y
  LB / LT (0..1)          left hand up (+z) / down (-z)
  RB / RT (0..1)          right hand up / down
  hold Y                  the sticks turn their hand instead: left/right = yaw (+ to the
                          left), push/pull = pitch (+ when pulled)
  A                       toggle the right hand's contact request (once per press)
Speeds at full deflection: GAMEPAD_SPEED. Axes inside ±DEADZONE are the sticks' rest.
"""
from __future__ import annotations

import numpy as np

from systems.two_hand_device import MEMORY, TwoHandDevice, deadzone, toggle_on_press

GAMEPAD_SPEED = (0.6, 0.15)  # rad/s and m/s at full deflection
DEADZONE = 0.12
A, Y, LB, RB, LT, RT = 0, 3, 4, 5, 6, 7   # the standard layout's button indices


def _button(pad, i: int) -> float:
    values = pad.button_values
    return float(values[i]) if i < len(values) and np.isfinite(values[i]) else 0.0


def gamepad_twists(pad) -> np.ndarray:
    """Both hands' twists (12: left [w, v], right [w, v]) from one gamepad reading."""
    axes = deadzone(list(pad.axes)[:4], DEADZONE)
    w, v = GAMEPAD_SPEED
    turn = _button(pad, Y) > 0.5
    out = np.zeros(12)
    for k, (sx, sy, up, down) in enumerate(((axes[0], axes[1], LB, LT), (axes[2], axes[3], RB, RT))):
        twist = out[6 * k:6 * k + 6]
        if turn:
            twist[2], twist[1] = -w * sx, w * sy      # stick y is + when pulled
        else:
            twist[3], twist[4] = -v * sy, -v * sx     # pushed = y < 0, left = x < 0
        twist[5] = v * (_button(pad, up) - _button(pad, down))
    return out


class GamepadTeleop(TwoHandDevice):
    """Outputs <hand>.velocity_command (6) for each hand and right_hand.contact_request (1).

    read_pad: a callable returning the gamepad's state, an object with `index` (None when no
    gamepad is connected), `axes` (4 floats in [-1, 1]: left x, left y, right x, right y)
    and `button_values` (floats in [0, 1]) — `meshcat.GetGamepad` in a run. Without a
    gamepad the hands hold still."""

    def __init__(self, read_pad, *, period: float = 0.01):
        self._read_pad = read_pad
        super().__init__(memory=[0.0], period=period)   # memory: A down at the last tick

    def _read(self, x: np.ndarray) -> None:
        pad = self._read_pad()
        if pad.index is None or len(pad.axes) < 4:
            x[0:12] = 0.0
            return
        x[0:12] = gamepad_twists(pad)
        toggle_on_press(x, _button(pad, A) > 0.5, MEMORY)
