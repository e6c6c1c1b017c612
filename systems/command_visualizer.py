"""Shows the effector commands and the contact state in Meshcat.

A translucent sphere at each hand's pose command; the right hand's turns red while its
contact is enabled and blue while disabled (the paper's colour code, Fig. 5).
"""
from __future__ import annotations

import numpy as np
from pydrake.geometry import Meshcat, Rgba, Sphere
from pydrake.systems.framework import LeafSystem

from common import signals
from systems.robot_model import CONTACT_EFFECTORS, HAND_EFFECTORS
from systems.velocity_integrator import vector_to_pose

ENABLED = Rgba(0.9, 0.1, 0.1, 0.6)
DISABLED = Rgba(0.1, 0.3, 0.9, 0.6)
FREE = Rgba(0.9, 0.8, 0.1, 0.5)


class CommandVisualizer(LeafSystem):
    """Inputs <hand>.pose_command (7) per hand, <eff>.contact_state (1) per contact effector."""

    def __init__(self, meshcat: Meshcat, *, period: float = 1 / 30, prefix: str = "commands"):
        super().__init__()
        self._meshcat, self._prefix = meshcat, prefix
        self._pose = {h: self.DeclareVectorInputPort(signals.pose_command(h), 7) for h in HAND_EFFECTORS}
        self._contact = {e: self.DeclareVectorInputPort(signals.contact_state(e), 1) for e in CONTACT_EFFECTORS}
        for h in HAND_EFFECTORS:
            meshcat.SetObject(f"{prefix}/{h}", Sphere(0.03), DISABLED if h in CONTACT_EFFECTORS else FREE)
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)

    def _publish(self, context):
        for h, port in self._pose.items():
            x = port.Eval(context)
            if np.all(np.isfinite(x)):
                self._meshcat.SetTransform(f"{self._prefix}/{h}", vector_to_pose(x), context.get_time())
        for e, port in self._contact.items():
            enabled = port.Eval(context)[0] >= 0.5
            self._meshcat.SetProperty(f"{self._prefix}/{e}", "color",
                                      list((ENABLED if enabled else DISABLED).rgba), context.get_time())
