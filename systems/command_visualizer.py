"""Shows the effector commands and the operator's state in Meshcat.

In the scene: a translucent sphere at each hand's pose command; the right hand's is red
while its contact is made (SEIKO's support state), orange while it is requested but not
made yet, and blue while off (the paper's colour code, Fig. 5, with the request between);
a green halo around the hand the operator drives.

In the page's controls, read-outs marked ▸ (sliders the page shows but nothing reads back):
`driven L0 R1` the driven hand (0 left, 1 right, -1 both), `right asked` and `right made`
the right hand's contact requested and made, `left m/s` and `right m/s` each hand's
command speed.
"""
from __future__ import annotations

import numpy as np
from pydrake.geometry import Meshcat, Rgba, Sphere
from pydrake.systems.framework import BasicVector, LeafSystem

from common import signals
from systems.robot_model import BALL_RADIUS, CONTACT_EFFECTORS, HAND_EFFECTORS
from systems.velocity_integrator import vector_to_pose

ENABLED = Rgba(0.9, 0.1, 0.1, 0.6)
REQUESTED = Rgba(1.0, 0.55, 0.0, 0.6)
DISABLED = Rgba(0.1, 0.3, 0.9, 0.6)
FREE = Rgba(0.9, 0.8, 0.1, 0.5)
DRIVEN = Rgba(0.1, 0.85, 0.2, 0.25)
SELECTED_HAND = "operator.selected_hand"   # 0 left, 1 right, -1 both (a device that drives both)
READ_OUT = "▸ "                             # marks the page's read-outs (sliders nothing reads back)
SPEED_MAX = 0.5                             # m/s, the read-outs' range
DRIVEN_READ_OUT = "driven L0 R1"            # the driven hand: 0 left, 1 right, -1 both


def read_outs() -> dict:
    """{name: (min, max, step)} of the page's read-outs."""
    outs = {DRIVEN_READ_OUT: (-1.0, 1.0, 1.0)}
    for e in CONTACT_EFFECTORS:
        outs[_short(e) + " asked"] = (0.0, 1.0, 1.0)
        outs[_short(e) + " made"] = (0.0, 1.0, 1.0)
    for h in HAND_EFFECTORS:
        outs[_short(h) + " m/s"] = (0.0, SPEED_MAX, 0.001)
    return outs


def _short(effector: str) -> str:
    """'right_hand' -> 'right' (the panel shows a dozen characters of a label)."""
    return effector.split("_")[0]


class CommandVisualizer(LeafSystem):
    """Inputs <hand>.pose_command (7) per hand; <eff>.contact_state (1) and
    <eff>.contact_command (1) per contact effector; operator.selected_hand (1, optional:
    unconnected, both hands count as driven). State: the previous command positions and
    their time, for the speeds."""

    def __init__(self, meshcat: Meshcat, *, period: float = 1 / 30, prefix: str = "commands"):
        super().__init__()
        self._meshcat, self._prefix, self._period = meshcat, prefix, period
        self._pose = {h: self.DeclareVectorInputPort(signals.pose_command(h), 7) for h in HAND_EFFECTORS}
        self._contact = {e: self.DeclareVectorInputPort(signals.contact_state(e), 1) for e in CONTACT_EFFECTORS}
        self._request = {e: self.DeclareVectorInputPort(signals.contact_command(e), 1) for e in CONTACT_EFFECTORS}
        self._selected = self.DeclareVectorInputPort(SELECTED_HAND, 1)
        # previous positions (3 per hand), their time, and each hand's speed
        n = len(HAND_EFFECTORS)
        self._x = self.DeclareDiscreteState(BasicVector(np.r_[np.zeros(3 * n), -1.0, np.zeros(n)]))
        for h in HAND_EFFECTORS:
            # a contact hand's marker is larger than its ball (BALL_RADIUS), so that its colour
            # shows around the hand rather than inside it
            r = 1.2 * BALL_RADIUS if h in CONTACT_EFFECTORS else 0.03
            meshcat.SetObject(f"{prefix}/{h}", Sphere(r), DISABLED if h in CONTACT_EFFECTORS else FREE)
            meshcat.SetObject(f"{prefix}/{h}_driven", Sphere(r + 0.025), DRIVEN)
        for name, (lo, hi, step) in read_outs().items():
            meshcat.AddSlider(READ_OUT + name, lo, hi, step, lo if lo >= 0 else 0.0)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._speeds)
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)

    def _positions(self, context) -> np.ndarray:
        return np.concatenate([port.Eval(context)[:3] for port in self._pose.values()])

    def _speeds(self, context, state):
        x = context.get_discrete_state(self._x).value()
        n = len(HAND_EFFECTORS)
        p, t = self._positions(context), context.get_time()
        speeds = x[3 * n + 1:].copy()
        if x[3 * n] >= 0 and t > x[3 * n] and np.all(np.isfinite(p)):
            speeds = np.linalg.norm((p - x[:3 * n]).reshape(n, 3), axis=1) / (t - x[3 * n])
        state.get_mutable_vector(self._x).SetFromVector(np.r_[p, t, speeds])

    def _driven(self, context) -> list:
        if not self._selected.HasValue(context):
            return list(HAND_EFFECTORS)
        k = int(round(self._selected.Eval(context)[0]))
        return list(HAND_EFFECTORS) if k < 0 else [HAND_EFFECTORS[k]]

    def _publish(self, context):
        t = context.get_time()
        driven = self._driven(context)
        for h, port in self._pose.items():
            x = port.Eval(context)
            if np.all(np.isfinite(x)):
                self._meshcat.SetTransform(f"{self._prefix}/{h}", vector_to_pose(x), t)
                self._meshcat.SetTransform(f"{self._prefix}/{h}_driven", vector_to_pose(x), t)
            self._meshcat.SetProperty(f"{self._prefix}/{h}_driven", "visible", h in driven, t)
        for e, port in self._contact.items():
            made = port.Eval(context)[0] >= 0.5
            requested = self._request[e].Eval(context)[0] >= 0.5
            color = ENABLED if made else REQUESTED if requested else DISABLED
            self._meshcat.SetProperty(f"{self._prefix}/{e}", "color", list(color.rgba), t)
            self._read_out(_short(e) + " asked", float(requested))
            self._read_out(_short(e) + " made", float(made))
        self._read_out(DRIVEN_READ_OUT, -1.0 if len(driven) > 1 else float(HAND_EFFECTORS.index(driven[0])))
        speeds = context.get_discrete_state(self._x).value()[3 * len(HAND_EFFECTORS) + 1:]
        for h, v in zip(HAND_EFFECTORS, speeds):
            self._read_out(_short(h) + " m/s", float(min(v, SPEED_MAX)))

    def _read_out(self, name: str, value: float) -> None:
        self._meshcat.SetSliderValue(READ_OUT + name, value)
