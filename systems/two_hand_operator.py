"""The base of the scripted two-hand operators (the T-box/U-box pushing and dishwasher
demonstrators): the ports of an operator at the teleoperation interface (docs/architecture.md
§Data flow, step 1), and nothing of the task. The teleoperation devices have theirs in
systems/two_hand_device.py.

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
from pydrake.systems.framework import LeafSystem

from common import signals
from systems.robot_model import HAND_EFFECTORS as HANDS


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
