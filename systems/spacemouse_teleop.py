"""Teleoperation with 3Dconnexion SpaceMice (the paper's devices), one per hand.

Optional: needs `pip install -e ".[spacemouse]"` (pyspacemouse) and the devices plugged in.
Same outputs as MeshcatTeleop. The left button of the right-hand device toggles the contact.
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from common.errors import UserError

SPEED = (0.6, 0.15)  # rad/s and m/s at full deflection
DEADZONE = 0.05


def open_devices(count: int):
    try:
        import pyspacemouse  # optional extra
    except ImportError:
        raise UserError("SpaceMouse teleop needs the optional extra: pip install -e '.[spacemouse]'") from None
    devices = []
    for k in range(count):
        dev = pyspacemouse.open(DeviceNumber=k)
        if not dev:
            raise UserError(f"SpaceMouse #{k} not found: expected {count} device(s) plugged in")
        devices.append(dev)
    return devices


class SpaceMouseTeleop(LeafSystem):
    """Outputs <hand>.velocity_command (6) per hand, right_hand.contact_request (1)."""

    def __init__(self, *, hands=("left_hand", "right_hand"), period: float = 0.01, devices=None):
        super().__init__()
        self._hands = list(hands)
        self._devices = devices if devices is not None else open_devices(len(self._hands))
        n = 6 * len(self._hands)
        self._state = self.DeclareDiscreteState(BasicVector(np.zeros(n + 2)))  # twists, contact, button
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        for k, h in enumerate(self._hands):
            self.DeclareVectorOutputPort(
                f"{h}.velocity_command", 6,
                lambda c, out, k=k: out.SetFromVector(c.get_discrete_state(self._state).value()[6 * k:6 * k + 6]),
                prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort(
            "right_hand.contact_request", 1,
            lambda c, out: out.SetFromVector([c.get_discrete_state(self._state).value()[n]]),
            prerequisites_of_calc={self.xd_ticket()})

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._state).value().copy()
        n = 6 * len(self._hands)
        w, v = SPEED
        for k, dev in enumerate(self._devices):
            s = dev.read()
            axes = np.array([s.roll, s.pitch, s.yaw, s.x, s.y, s.z], float)
            axes[np.abs(axes) < DEADZONE] = 0.0
            x[6 * k:6 * k + 6] = np.r_[w * axes[:3], v * axes[3:]]
            if self._hands[k] == "right_hand":
                pressed = bool(s.buttons and s.buttons[0])
                if pressed and x[n + 1] < 0.5:
                    x[n] = 1.0 - x[n]
                x[n + 1] = float(pressed)
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)
