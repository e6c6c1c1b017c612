"""The base of the teleoperation devices (systems/meshcat_teleop.py, systems/gamepad_teleop.py,
systems/spacemouse_teleop.py): the ports of an operator at the teleoperation interface
(docs/architecture.md §Data flow, step 1), the same as the scripted operators'
(systems/two_hand_operator.py), so that the commanders wire any of them identically
(diagrams/commanders.py); and nothing of the device."""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from common import signals
from systems.robot_model import HAND_EFFECTORS as HANDS

TWISTS = slice(0, 12)   # TwoHandDevice state: the two hands' twists [w, v], left then right
CONTACT = 12            # ... the right hand's contact request (0 or 1)
MEMORY = 13             # ... then what the device remembers between ticks


class TwoHandDevice(LeafSystem):
    """Outputs left_hand.velocity_command (6), right_hand.velocity_command (6) ([wx, wy, wz,
    vx, vy, vz] in the world frame), right_hand.contact_request (1: 0 or 1).

    One discrete state vector: both twists (TWISTS), the contact request (CONTACT), then the
    device's memory (MEMORY onwards: `memory`'s initial values, e.g. the button clicks seen
    so far). A subclass reads its device through an injectable reader (a callable returning
    the device's state, so tests feed synthetic readings) and implements `_read(x)`, which
    rewrites the twists, the request and the memory of `x` in place, every `period`."""

    def __init__(self, *, memory=(), period: float):
        super().__init__()
        self._dt = period
        x0 = np.zeros(MEMORY + len(memory))
        x0[MEMORY:] = memory
        self._x = self.DeclareDiscreteState(BasicVector(x0))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._tick)
        for k, h in enumerate(HANDS):
            self.DeclareVectorOutputPort(signals.velocity_command(h), 6,
                                         lambda c, o, k=k: o.SetFromVector(self._state(c)[6 * k:6 * k + 6]),
                                         prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("right_hand.contact_request", 1,
                                     lambda c, o: o.SetFromVector(self._state(c)[CONTACT:CONTACT + 1]),
                                     prerequisites_of_calc={self.xd_ticket()})

    def _state(self, context) -> np.ndarray:
        return context.get_discrete_state(self._x).value()

    def _tick(self, context, discrete_state):
        x = self._state(context).copy()
        self._read(x)
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)

    def _read(self, x: np.ndarray) -> None:
        raise NotImplementedError


def toggle_on_press(x: np.ndarray, pressed: bool, held: int) -> None:
    """Toggles the contact request on a button's press (its rising edge: x[held] remembers
    whether it was down at the last tick), so that holding it toggles once."""
    if pressed and x[held] < 0.5:
        x[CONTACT] = 1.0 - x[CONTACT]
    x[held] = float(pressed)


def deadzone(axes, width: float) -> np.ndarray:
    """Device axes with the readings inside ±width (the resting noise) set to zero."""
    a = np.array(axes, float)
    a[~np.isfinite(a) | (np.abs(a) < width)] = 0.0
    return a
