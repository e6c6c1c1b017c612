"""A minimal effector command source: held poses (settable) plus an optional slow sway.

Commands SEIKO where no operator or policy does: in diagrams/whole_body.build_whole_body,
which `run.py bench seiko` and the SEIKO tests script. Outputs `<hand>.pose_command` (7: x,
y, z, qw, qx, qy, qz, world) for each hand and `right_hand.contact_command` (1). The held
commands live in the context's discrete state, so a script may change them between
simulation steps with `set_pose` / `set_contact`.
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from common import signals
from systems.robot_model import CONTACT_EFFECTORS, HAND_EFFECTORS


class PoseCommandSource(LeafSystem):
    def __init__(self, initial_poses: dict, *, contact: dict | None = None,
                 sway: dict | None = None):
        """initial_poses: {hand: 7-vector}; contact: {contact effector: 0/1};
        sway: {hand: (amplitude 3-vector in m, period s)} added as a sinusoid in time."""
        super().__init__()
        self._hands = list(HAND_EFFECTORS)
        self._contacts = list(CONTACT_EFFECTORS)
        x0 = np.concatenate([np.asarray(initial_poses[h], float) for h in self._hands] +
                            [[float((contact or {}).get(e, 0.0)) for e in self._contacts]])
        self._x = self.DeclareDiscreteState(x0)
        self._sway = {h: (np.asarray(a, float), float(T)) for h, (a, T) in (sway or {}).items()}
        for k, h in enumerate(self._hands):
            self.DeclareVectorOutputPort(signals.pose_command(h), 7,
                                         lambda c, o, k=k, h=h: o.SetFromVector(self._pose(c, k, h)))
        for k, e in enumerate(self._contacts):
            self.DeclareVectorOutputPort(
                signals.contact_command(e), 1,
                lambda c, o, k=k: o.SetAtIndex(0, c.get_discrete_state(self._x).value()[7 * len(self._hands) + k]))

    def _pose(self, context, k, h):
        x = context.get_discrete_state(self._x).value()[7 * k:7 * k + 7].copy()
        if h in self._sway:
            a, T = self._sway[h]
            x[:3] += a * np.sin(2 * np.pi * context.get_time() / T)
        return x

    def set_pose(self, context, hand: str, pose7) -> None:
        k = self._hands.index(hand)
        x = context.get_mutable_discrete_state(self._x).get_mutable_value()
        x[7 * k:7 * k + 7] = pose7

    def set_contact(self, context, effector: str, value: float) -> None:
        k = self._contacts.index(effector)
        x = context.get_mutable_discrete_state(self._x).get_mutable_value()
        x[7 * len(self._hands) + k] = value

    def pose(self, context, hand: str) -> np.ndarray:
        k = self._hands.index(hand)
        return context.get_discrete_state(self._x).value()[7 * k:7 * k + 7].copy()
