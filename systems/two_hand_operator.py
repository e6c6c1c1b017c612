"""Bases of the two-hand velocity sources: the ports of an operator at the teleoperation
interface (docs/architecture.md §Data flow, step 1), and nothing of the task or the device.

- `TwoHandOperator`: the scripted demonstrators (T-box/U-box pushing, dishwasher).
- `TwoHandDevice`: the teleoperation devices (systems/meshcat_teleop.py,
  systems/gamepad_teleop.py, systems/spacemouse_teleop.py), so that the commanders wire any
  of them identically (diagrams/commanders.py).

TwoHandOperator:
Inputs  tag_<id>.pose (7), tag_<id>.tau (1) for each tag the operator looks at,
        left_hand.pose_command (7), right_hand.pose_command (7) (its own commands, from the
        velocity integrator), right_hand.contact_state (1) (SEIKO's support state).
Outputs left_hand.velocity_command (6), right_hand.velocity_command (6) ([w, v]: the
        demonstrators move positions only), right_hand.contact_request (1), done (1).

A subclass keeps its whole state in one abstract value (a dataclass with fields `v` per
hand, `contact` and `done`) and implements `_update(context, state)`, run every `period`.
Drake copies that value (with deepcopy) into the `state` it hands the update, and back:
the dataclass makes its `__deepcopy__` a cheap copy of what a tick changes in place, and
the update changes the copy it is handed (no copy of its own).
"""
from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem
from common import signals

HANDS = ("left_hand", "right_hand")
TWISTS = slice(0, 12)   # TwoHandDevice state: the two hands' twists [w, v], left then right
CONTACT = 12            # ... the right hand's contact request (0 or 1)
MEMORY = 13             # ... then what the device remembers between ticks


class TwoHandOperator(LeafSystem):
    def __init__(self, *, tags, initial_state, period: float):
        super().__init__()
        self._dt = period
        self._s = self.DeclareAbstractState(AbstractValue.Make(initial_state))
        self._tag_pose = {t: self.DeclareVectorInputPort(signals.tag_pose(t), 7) for t in tags}
        self._tag_tau = {t: self.DeclareVectorInputPort(signals.tag_tau(t), 1) for t in tags}
        self._hand_in = {h: self.DeclareVectorInputPort(signals.pose_command(h), 7) for h in HANDS}
        self._contact_in = self.DeclareVectorInputPort("right_hand.contact_state", 1)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        self._deps = {self.all_state_ticket()}
        for h in HANDS:
            self.DeclareVectorOutputPort(signals.velocity_command(h), 6,
                                         lambda c, o, h=h: o.SetFromVector(np.r_[np.zeros(3), self._st(c).v[h]]),
                                         prerequisites_of_calc=self._deps)
        self.DeclareVectorOutputPort("right_hand.contact_request", 1,
                                     lambda c, o: o.SetFromVector([self._st(c).contact]),
                                     prerequisites_of_calc=self._deps)
        self.DeclareVectorOutputPort("done", 1, lambda c, o: o.SetFromVector([self._st(c).done]),
                                     prerequisites_of_calc=self._deps)

    def _st(self, context):
        return context.get_abstract_state(self._s).get_value()

    def _update(self, context, state):
        raise NotImplementedError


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
