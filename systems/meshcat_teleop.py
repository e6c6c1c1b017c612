"""Teleoperation from the Meshcat page: keyboard buttons and a gamepad.

Produces the same velocity interface as every other command source (a 6-D world-frame twist
per hand and a contact request per contact effector); VelocityCommandIntegrator turns it into
pose commands. One hand is driven at a time; H switches hands, Space toggles the right-hand
contact request.

Keyboard (each key press, or auto-repeat while held, moves the selected hand one step):
  W/S +x/-x   A/D +y/-y   R/F +z/-z   J/L yaw   I/K pitch   U/O roll
Gamepad (standard mapping): left stick x/y, right stick z/yaw, A toggles contact,
LB/RB select the left/right hand.
"""
from __future__ import annotations

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.framework import BasicVector, LeafSystem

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
STEP_M = 0.005  # m per key press
STEP_RAD = 0.03  # rad per key press
GAMEPAD_SPEED = (0.6, 0.15)  # rad/s and m/s at full stick
DEADZONE = 0.12


class MeshcatTeleop(LeafSystem):
    """Outputs <hand>.velocity_command (6) for each hand and right_hand.contact_request (1)."""

    def __init__(self, meshcat: Meshcat, *, hands=("left_hand", "right_hand"), period: float = 0.01):
        super().__init__()
        self._meshcat = meshcat
        self._hands = list(hands)
        self._dt = period
        self._buttons = list(KEYS) + [SWITCH_HAND[0], TOGGLE_CONTACT[0]]
        for label, (code, _, _) in KEYS.items():
            meshcat.AddButton(label, code)
        meshcat.AddButton(*SWITCH_HAND)
        meshcat.AddButton(*TOGGLE_CONTACT)
        # State: click counts seen so far, selected hand, contact request, gamepad buttons
        # pressed at the last tick (A, LB, RB), the twist of each hand.
        n = len(self._buttons)
        self._layout = {"clicks": slice(0, n), "hand": n, "contact": n + 1,
                        "pad": slice(n + 2, n + 5),
                        "twist": slice(n + 5, n + 5 + 6 * len(self._hands))}
        x0 = np.zeros(n + 5 + 6 * len(self._hands))
        x0[n] = self._hands.index("left_hand") if "left_hand" in self._hands else 0
        self._state = self.DeclareDiscreteState(BasicVector(x0))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        for k, h in enumerate(self._hands):
            self.DeclareVectorOutputPort(f"{h}.velocity_command", 6,
                                         lambda c, out, k=k: out.SetFromVector(self._twist(c, k)),
                                         prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort(
            "right_hand.contact_request", 1,
            lambda c, out: out.SetFromVector([c.get_discrete_state(self._state).value()[self._layout["contact"]]]),
            prerequisites_of_calc={self.xd_ticket()})

    def _twist(self, context, k):
        x = context.get_discrete_state(self._state).value()
        return x[self._layout["twist"]][6 * k:6 * k + 6]

    def _update(self, context, discrete_state):
        L = self._layout
        x = context.get_discrete_state(self._state).value().copy()
        clicks = np.array([self._meshcat.GetButtonClicks(b) for b in self._buttons], float)
        new = np.maximum(clicks - x[L["clicks"]], 0.0)
        x[L["clicks"]] = clicks
        twist = np.zeros(6)
        for i, (code, axis, sign) in enumerate(KEYS.values()):
            twist[axis] += sign * new[i] * (STEP_RAD if axis < 3 else STEP_M) / self._dt
        if new[len(KEYS)] % 2 == 1:
            x[L["hand"]] = (x[L["hand"]] + 1) % len(self._hands)
        if new[len(KEYS) + 1] % 2 == 1:
            x[L["contact"]] = 1.0 - x[L["contact"]]

        pad = self._meshcat.GetGamepad()
        if pad.index is not None and len(pad.axes) >= 4:
            ax = np.array(pad.axes, float)
            ax[np.abs(ax) < DEADZONE] = 0.0
            w, v = GAMEPAD_SPEED
            twist += np.array([0, 0, -w * ax[2], -v * ax[1], -v * ax[0], -v * ax[3]])
            buttons = np.array([pad.button_values[i] if i < len(pad.button_values) else 0
                                for i in (0, 4, 5)]) > 0.5
            pressed = buttons & ~(x[L["pad"]] > 0.5)  # rising edges only
            if pressed[0]:
                x[L["contact"]] = 1.0 - x[L["contact"]]
            if pressed[1] and "left_hand" in self._hands:
                x[L["hand"]] = self._hands.index("left_hand")
            if pressed[2] and "right_hand" in self._hands:
                x[L["hand"]] = self._hands.index("right_hand")
            x[L["pad"]] = buttons
        twists = np.zeros(6 * len(self._hands))
        k = int(x[L["hand"]])
        twists[6 * k:6 * k + 6] = twist
        x[L["twist"]] = twists
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)
