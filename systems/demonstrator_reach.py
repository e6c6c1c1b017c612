"""Scripted demonstrator of the reach task: an operator that puts the right hand on a platform.

It acts only through the operator's interface (a twist per hand and a contact request) and
sees the scene only through the tag detector's outputs, like the person it stands in for:
it knows where the platforms are relative to the tag, not where they are in the world.
Each episode draws, from the demonstrator's own random stream (common/random_streams.py),
which platform (left or right, 50/50 whatever the scene: the bimodal data of the paper), the
hand speed, the waiting times and, sometimes, a detour that it corrects.
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from common import signals
from systems.robot_model import BALL_RADIUS
from systems.velocity_integrator import vector_to_pose

# Platform geometry relative to the tag (models/scenes/reach_platforms.sdf): the tag lies
# at (0.06, 0.06, 0) from the left platform's top centre; the right one is 0.35 m to -y.
TAG_IN_LEFT_TOP = np.array([0.06, 0.06, 0.0])
RIGHT_IN_LEFT_TOP = np.array([0.0, -0.35, 0.0])
APPROACH_HEIGHT = 0.10  # m above the surface before descending
PRESS_DEPTH = 0.004  # m: the command goes slightly below the surface so the ball touches
TIMEOUT = 45.0  # s

SETTLE, APPROACH, DESCEND, WAIT, DONE = range(5)


def draw_plan(rng: np.random.Generator) -> dict:
    """One episode's plan, drawn from the demonstrator's stream: nothing here sees the scene."""
    plan = {"choice": int(rng.random() < 0.5),   # 0: left platform, 1: right platform
            "settle_s": rng.uniform(1.0, 2.5),
            "speed": rng.uniform(0.06, 0.14),    # m/s, the operator's cruise speed
            "hold_s": rng.uniform(2.5, 5.0)}     # s waited once the contact is established
    detour = rng.uniform(-0.12, 0.12, 3) * (rng.random() < 0.25)  # occasional detour
    detour[2] = abs(detour[2])
    plan["detour"] = detour
    plan["wobble"] = rng.uniform(0.0, 0.012, 3), rng.uniform(0.2, 0.7, 3), rng.uniform(0, 2 * np.pi, 3)
    return plan


class ReachDemonstrator(LeafSystem):
    """Inputs  tag_<id>.pose (7), tag_<id>.tau (1), right_hand.pose_command (7),
               right_hand.contact_state (1).
    Outputs left_hand.velocity_command (6), right_hand.velocity_command (6),
            right_hand.contact_request (1), done (1), choice (1: 0 left, 1 right)."""

    def __init__(self, *, tag_id: int, rng: np.random.Generator, period: float = 0.01):
        super().__init__()
        plan = draw_plan(rng)
        self._dt = period
        self._choice = plan["choice"]
        self._settle, self._speed, self._hold = plan["settle_s"], plan["speed"], plan["hold_s"]
        self._detour = plan["detour"]
        self._wobble = plan["wobble"]
        # State: phase, phase start time, target (3), velocity (3), detour pending.
        self._state = self.DeclareDiscreteState(BasicVector(np.r_[SETTLE, 0.0, np.zeros(3), np.zeros(3), 1.0]))
        self._tag_pose = self.DeclareVectorInputPort(signals.tag_pose(tag_id), 7)
        self._tag_tau = self.DeclareVectorInputPort(signals.tag_tau(tag_id), 1)
        self._hand = self.DeclareVectorInputPort("right_hand.pose_command", 7)
        self._contact = self.DeclareVectorInputPort("right_hand.contact_state", 1)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        xd = {self.xd_ticket()}
        self.DeclareVectorOutputPort("left_hand.velocity_command", 6, lambda c, o: o.SetFromVector(np.zeros(6)))
        self.DeclareVectorOutputPort("right_hand.velocity_command", 6, self._velocity, prerequisites_of_calc=xd)
        self.DeclareVectorOutputPort("right_hand.contact_request", 1,
                                     lambda c, o: o.SetFromVector([float(self._x(c)[0] >= WAIT)]),
                                     prerequisites_of_calc=xd)
        self.DeclareVectorOutputPort("done", 1, lambda c, o: o.SetFromVector([float(self._x(c)[0] == DONE)]),
                                     prerequisites_of_calc=xd)
        self.DeclareVectorOutputPort("choice", 1, lambda c, o: o.SetFromVector([float(self._choice)]))

    @property
    def choice(self) -> int:
        return self._choice

    def _x(self, context):
        return context.get_discrete_state(self._state).value()

    def _velocity(self, context, output):
        output.SetFromVector(np.r_[np.zeros(3), self._x(context)[5:8]])

    def _target_from_tag(self, context) -> np.ndarray:
        X_WT = vector_to_pose(self._tag_pose.Eval(context))
        R = X_WT.rotation().matrix()
        left_top = X_WT.translation() - R @ TAG_IN_LEFT_TOP
        top = left_top + (R @ RIGHT_IN_LEFT_TOP if self._choice else 0.0)
        return top + np.array([0.0, 0.0, BALL_RADIUS - PRESS_DEPTH])

    def _update(self, context, discrete_state):
        x = self._x(context).copy()
        t = context.get_time()
        phase, t0 = int(x[0]), x[1]
        hand = self._hand.Eval(context)[:3]
        seen = self._tag_tau.Eval(context)[0] < 1.0
        goal, v_max = None, self._speed
        if phase == SETTLE:
            if t >= self._settle and seen:
                x[2:5] = self._target_from_tag(context)
                phase, t0 = APPROACH, t
        elif phase in (APPROACH, DESCEND):
            if seen:  # an operator keeps correcting with what the camera shows
                x[2:5] = self._target_from_tag(context)
            above = x[2:5] + [0, 0, APPROACH_HEIGHT]
            if phase == APPROACH:
                goal = above + (self._detour if x[8] > 0.5 else 0.0)
                if np.linalg.norm(goal - hand) < 0.01:
                    if x[8] > 0.5 and np.any(self._detour):
                        x[8] = 0.0  # noticed the detour: now head for the platform
                    else:
                        phase, t0 = DESCEND, t
            else:
                goal, v_max = x[2:5], 0.5 * self._speed
                if np.linalg.norm(goal - hand) < 0.003:
                    phase, t0 = WAIT, t
        elif phase == WAIT:
            if self._contact.Eval(context)[0] >= 0.5 and t - t0 >= self._hold:
                phase, t0 = DONE, t
        if t > TIMEOUT:
            phase = DONE
        v = np.zeros(3)
        if goal is not None:
            e = goal - hand
            d = np.linalg.norm(e)
            v = e / max(d, 1e-9) * min(v_max, 1.5 * d)  # cruise, then slow down near the goal
            a, f, p = self._wobble
            v += a * np.sin(2 * np.pi * f * t + p) * min(1.0, d / 0.05)  # a hand is never still
        # An operator accelerates smoothly: limit the change of velocity per tick.
        dv = np.clip(v - x[5:8], -0.8 * self._dt, 0.8 * self._dt)
        x[5:8] = x[5:8] + dv
        x[0], x[1] = phase, t0
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)
