"""Effector velocity commands → effector pose commands (the operator's interface).

As on the real robot (paper §IV: a 6-DoF device per hand commands the hand's velocity),
every teleop source and the scripted demonstrator produce a twist per hand and a contact
request; this system integrates the twists into world-frame pose commands and turns the
requests into contact switch commands. The pose commands then go to SEIKO, which filters
and clamps them.
"""
from __future__ import annotations

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import BasicVector, LeafSystem

from common import signals
from systems.poses import pose_to_vector, vector_to_pose

MAX_LINEAR_SPEED = 0.3  # m/s: beyond SEIKO's own 0.2 m/s filter, so SEIKO stays in charge
MAX_ANGULAR_SPEED = 1.5  # rad/s


class VelocityCommandIntegrator(LeafSystem):
    """Inputs  <hand>.velocity_command (6: [wx, wy, wz, vx, vy, vz] in world) per hand,
               <eff>.contact_request (1: desired contact, 0 or 1) per contact effector.
    Outputs <hand>.pose_command (7: x, y, z, qw, qx, qy, qz in world),
            <eff>.contact_command (1: 0 or 1).
    The pose starts at `initial_poses[hand]`; the contact commands start at 0."""

    def __init__(self, *, initial_poses: dict, contact_effectors=signals.SUPPORT_HANDS, period=0.01):
        super().__init__()
        self._hands = list(initial_poses)
        self._contacts = list(contact_effectors)
        self._dt = period
        x0 = np.concatenate([pose_to_vector(initial_poses[h]) for h in self._hands]
                            + [np.zeros(len(self._contacts))])
        self._state = self.DeclareDiscreteState(BasicVector(x0))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self._vel_ports = [self.DeclareVectorInputPort(signals.velocity_command(h), 6) for h in self._hands]
        self._req_ports = [self.DeclareVectorInputPort(signals.contact_request(e), 1) for e in self._contacts]
        for k, h in enumerate(self._hands):
            self.DeclareVectorOutputPort(
                signals.pose_command(h), 7,
                lambda c, out, k=k: out.SetFromVector(c.get_discrete_state(self._state).value()[7 * k:7 * k + 7]),
                prerequisites_of_calc={self.xd_ticket()})
        n = 7 * len(self._hands)
        for k, e in enumerate(self._contacts):
            self.DeclareVectorOutputPort(
                signals.contact_command(e), 1,
                lambda c, out, k=k: out.SetFromVector(c.get_discrete_state(self._state).value()[n + k:n + k + 1]),
                prerequisites_of_calc={self.xd_ticket()})

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._state).value().copy()
        for k, port in enumerate(self._vel_ports):
            twist = port.Eval(context) if port.HasValue(context) else np.zeros(6)
            if not np.all(np.isfinite(twist)):
                continue  # a broken device must not move the hand; the last pose is held
            w = _clip_norm(twist[:3], MAX_ANGULAR_SPEED)
            v = _clip_norm(twist[3:], MAX_LINEAR_SPEED)
            X = vector_to_pose(x[7 * k:7 * k + 7])
            angle = np.linalg.norm(w) * self._dt
            R = X.rotation()
            if angle > 0:
                # World-frame rotation; re-normalised through the quaternion each tick.
                R = RotationMatrix(AngleAxis(angle, w / np.linalg.norm(w))) @ R
            x[7 * k:7 * k + 7] = pose_to_vector(RigidTransform(R, X.translation() + v * self._dt))
        n = 7 * len(self._hands)
        for k, port in enumerate(self._req_ports):
            if port.HasValue(context):
                request = port.Eval(context)[0]
                if np.isfinite(request):
                    x[n + k] = 1.0 if request >= 0.5 else 0.0
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = np.linalg.norm(v)
    return v if n <= limit else v * (limit / n)
