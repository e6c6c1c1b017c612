"""Teleoperation from the keyboard (or the buttons) of the Meshcat page.

The same outputs as every teleop device (systems/two_hand_device.TwoHandDevice): a 6-D
world-frame twist per hand and the right hand's contact request; VelocityCommandIntegrator
turns them into pose commands. A keyboard drives one hand at a time: H switches hands,
Space toggles the right-hand contact request. Both hands at once: systems/gamepad_teleop.py
and systems/spacemouse_teleop.py (`run.py sim --device`).

Keyboard (each key press, or auto-repeat while held, moves the selected hand one step of
STEP_M = 5 mm or STEP_RAD = 0.03 rad):
  W/S +x/-x   A/D +y/-y   R/F +z/-z   J/L yaw   I/K pitch   U/O roll

A step is longer than the command integrator lets a hand move in one tick (its speed
limits), so the presses go into a pending displacement, kept in the context, that the
device pays out over the next ticks at just under those limits: every press moves the hand
its whole step.
"""
from __future__ import annotations

import numpy as np

from systems.command_visualizer import SELECTED_HAND
from systems.two_hand_device import CONTACT, MEMORY, TwoHandDevice
from systems.velocity_integrator import MAX_ANGULAR_SPEED, MAX_LINEAR_SPEED

# Button label -> (key code, twist index, sign). Twist = [wx, wy, wz, vx, vy, vz].
KEYS = {
    "+x (W)": ("KeyW", 3, +1), "-x (S)": ("KeyS", 3, -1),
    "+y (A)": ("KeyA", 4, +1), "-y (D)": ("KeyD", 4, -1),
    "+z (R)": ("KeyR", 5, +1), "-z (F)": ("KeyF", 5, -1),
    "yaw+ (J)": ("KeyJ", 2, +1), "yaw- (L)": ("KeyL", 2, -1),
    "pitch+ (I)": ("KeyI", 1, +1), "pitch- (K)": ("KeyK", 1, -1),
    "roll+ (U)": ("KeyU", 0, +1), "roll- (O)": ("KeyO", 0, -1),
}
SWITCH_HAND = ("Switch hand (H)", "KeyH")
TOGGLE_CONTACT = ("Toggle right-hand contact (Space)", "Space")
BUTTONS = (*KEYS, SWITCH_HAND[0], TOGGLE_CONTACT[0])  # the labels a reader counts clicks of
STEP_M = 0.005  # m per key press
STEP_RAD = 0.03  # rad per key press
PAY_OUT = 0.99   # share of the integrator's speed limits a pending step is paid out at


def meshcat_clicks(meshcat):
    """Adds the keyboard's buttons to the Meshcat page; returns their reader: a callable
    giving {label: clicks so far} (Meshcat counts the clicks and the bound key presses)."""
    for label, (code, _, _) in KEYS.items():
        meshcat.AddButton(label, code)
    meshcat.AddButton(*SWITCH_HAND)
    meshcat.AddButton(*TOGGLE_CONTACT)
    return lambda: {b: meshcat.GetButtonClicks(b) for b in BUTTONS}


def _counts(clicks) -> np.ndarray:
    return np.array([float(clicks.get(b, 0)) for b in BUTTONS])


class MeshcatTeleop(TwoHandDevice):
    """Outputs <hand>.velocity_command (6) for each hand and right_hand.contact_request (1).

    meshcat: the page whose buttons and keys it reads (meshcat_clicks), or read_clicks: a
    callable returning {button label (BUTTONS): clicks so far}, for tests. The clicks made
    before the system exists are not commands: it starts from the counts it reads first."""

    def __init__(self, meshcat=None, *, read_clicks=None, period: float = 0.01):
        if read_clicks is None:
            read_clicks = meshcat_clicks(meshcat)
        self._read_clicks = read_clicks
        # memory: the click counts seen so far, the selected hand (0 left, 1 right), then its
        # pending displacement (rotation 3, translation 3) not yet paid out
        super().__init__(memory=np.r_[_counts(read_clicks()), 0.0, np.zeros(6)], period=period)
        hand = MEMORY + len(BUTTONS)
        # which hand the keys drive, for the page's read-outs (systems/command_visualizer.py)
        self.DeclareVectorOutputPort(SELECTED_HAND, 1, lambda c, o: o.SetFromVector([self._state(c)[hand]]),
                                     prerequisites_of_calc={self.xd_ticket()})

    def _read(self, x: np.ndarray) -> None:
        n = len(BUTTONS)
        seen = slice(MEMORY, MEMORY + n)
        clicks = _counts(self._read_clicks())
        new = np.maximum(clicks - x[seen], 0.0)
        x[seen] = clicks
        hand = MEMORY + n
        pending = slice(hand + 1, hand + 7)
        if new[len(KEYS)] % 2 == 1:
            x[hand] = 1.0 - x[hand]
            x[pending] = 0.0       # a step belongs to the hand it was pressed for
        for i, (_, axis, sign) in enumerate(KEYS.values()):
            x[hand + 1 + axis] += sign * new[i] * (STEP_RAD if axis < 3 else STEP_M)
        if new[len(KEYS) + 1] % 2 == 1:
            x[CONTACT] = 1.0 - x[CONTACT]
        step = x[pending].copy()
        for part, limit in ((slice(0, 3), MAX_ANGULAR_SPEED), (slice(3, 6), MAX_LINEAR_SPEED)):
            d = np.linalg.norm(step[part])
            cap = PAY_OUT * limit * self._dt
            if d > cap:
                step[part] *= cap / d
        x[pending] = x[pending] - step
        x[0:12] = 0.0
        k = int(x[hand])
        x[6 * k:6 * k + 6] = step / self._dt
