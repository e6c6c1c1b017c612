"""Scripted demonstrator of the dishwasher task: close the upper, then the lower drawer.

Like the other demonstrators it acts only through the operator's interface (a twist per hand
and the right hand's contact request) and sees the scene only through the tag detector: the
cabinet from the tag on its top, each drawer from the tag on its front. It knows the
cabinet's geometry relative to those tags (as the operator who set it up does), never the
true poses.

The plan, as an operator does it (paper §IV-C):
 1. look (the top and the upper drawer's tags), then push the upper drawer home with the
    left hand, watching its tag until it shows the drawer latched (HOME), press on a moment
    (PRESS_S), and back off;
 2. put the right hand on the cabinet's top near its front edge (contact request 1, wait
    for SEIKO's contact state): the lower drawer is low and far, the support lets the
    trunk lean;
 3. push the lower drawer shut (its tag shows once the upper drawer is closed), back off;
 4. release the support (request 0, wait for the release) and lift the hand.
Meanwhile it keeps an eye on the drawers it has closed: one seen open again by more than
REOPENED (pulled open by someone, the disturbance trial of §IV-C) is pushed shut again with
the left hand, the right hand holding where it is, and the plan goes on where it was.
Each episode draws from the demonstrator's own random stream (common/random_streams.py):
speeds, waits, where along the front each drawer is pushed, the support point, a small
tremor, and sometimes a hesitant first push that stops short and is pushed again (the
recoveries a person makes).
"""
from __future__ import annotations

import dataclasses as dc

import numpy as np

from common import signals
from systems.robot_model import BALL_RADIUS
from systems.two_hand_operator import TwoHandOperator
from systems.velocity_integrator import vector_to_pose

# Cabinet geometry (models/scenes/dishwasher.sdf), cabinet frame: floor level at the middle
# of the front face, x into the cabinet.
TOP_TAG_IN_CABINET = np.array([0.45, 0.18, 0.85])
DRAWER_TAG_IN_DRAWER = np.array([-0.0265, -0.06, 0.0535])
TOP_Z = 0.85  # cabinet top surface
TOP_TAG, UPPER_TAG, LOWER_TAG = 3, 4, 5
# A drawer is closed when it is latched: within DRAWER_CLOSED of its stop (the slide's lower
# limit at 0, models/scenes/dishwasher.sdf), held for a dwell (diagrams/tasks/dishwasher.py).
# 5 mm: a real drawer's latch or detent engages only in the last few millimetres of travel,
# and the robot's push (tens of N against Drake's joint-limit constraint) and the tag's pose
# noise (< 1 mm at the drawer, docs/camera.md) stay well inside it. A drawer 2 cm open does
# not latch, and a dishwasher would not start (docs/evaluation.md §The dishwasher's closing rule).
DRAWER_CLOSED = 0.005  # m
HAND_RADIUS = 0.02  # m, left hand's half-thickness along the push
HOME = 0.5 * DRAWER_CLOSED  # m: a push goes on until the tag shows the drawer this near its stop (latched)
PUSH_PAST = 0.03  # m the push aims past the closed front (the real hand lags its command)
PRESS_S = 0.5  # s the push holds its aim past the front once the drawer is home, before backing off
BACK_OFF = 0.12  # m in front of the drawer before and after a push
REOPENED = 2 * DRAWER_CLOSED  # m: a closed drawer seen this far open again (unlatched) is pushed shut again
TIMEOUT = 110.0  # s

SETTLE, UPPER, SUPPORT, LOWER, RELEASE, FINISH, DONE, RECLOSE = range(8)
PHASES = ("settle", "upper", "support", "lower", "release", "finish", "done", "reclose")
DRAWER_INDEX = {UPPER_TAG: 0, LOWER_TAG: 1}


@dc.dataclass
class DrawerState:
    phase: int = SETTLE
    t_phase: float = 0.0
    step: int = 0  # within a phase
    t_step: float = 0.0
    v: dict = dc.field(default_factory=lambda: {"left_hand": np.zeros(3), "right_hand": np.zeros(3)})
    goal: dict = dc.field(default_factory=dict)  # hand -> 3-D goal of its command
    contact: float = 0.0
    cabinet: np.ndarray | None = None  # (x, y, yaw) seen on the top tag
    fronts: dict = dc.field(default_factory=dict)  # drawer tag -> (front point, opening) last seen
    hesitated: bool = False
    closed: tuple = ()  # drawer tags closed so far
    reclose: int | None = None  # the drawer tag being pushed shut again
    resume: tuple | None = None  # (phase, step) to go on with once it is
    speed: float = 0.1  # m/s, the current cruise (push speed while pushing)
    done: float = 0.0

    def copy(self) -> "DrawerState":
        """A copy of the dicts a tick changes; the arrays are shared (only ever replaced)."""
        return dc.replace(self, v=dict(self.v), goal=dict(self.goal), fronts=dict(self.fronts))

    def __deepcopy__(self, memo):  # Drake clones abstract state with deepcopy: keep it cheap
        return self.copy()


def draw_plan(rng: np.random.Generator) -> dict:
    """One episode's operator style, drawn from the demonstrator's stream."""
    return {"cruise": rng.uniform(0.10, 0.16),                    # m/s
            "push_speed": rng.uniform(0.04, 0.07),                # m/s
            "settle": rng.uniform(0.8, 2.0),
            "hold": rng.uniform(1.0, 2.5),                        # s on the support before pushing
            "push_y": rng.uniform(0.05, 0.18, 2),                 # m left of the drawer's middle, per drawer
            "support": np.array([rng.uniform(0.06, 0.10), rng.uniform(-0.24, -0.16)]),  # on the top
            "hesitant": bool(rng.random() < 0.3),
            "wobble": (rng.uniform(0.0, 0.006, 3), rng.uniform(0.2, 0.6, 3), rng.uniform(0, 2 * np.pi, 3))}


class DishwasherDemonstrator(TwoHandOperator):
    """The ports of TwoHandOperator for tags 3, 4, 5, and phase (1: index into PHASES)."""

    def __init__(self, *, rng: np.random.Generator, period: float = 0.01, timeout: float = TIMEOUT):
        super().__init__(tags=(TOP_TAG, UPPER_TAG, LOWER_TAG), initial_state=DrawerState(), period=period)
        plan = draw_plan(rng)
        self._timeout = timeout
        self._cruise, self._push_speed = plan["cruise"], plan["push_speed"]
        self._settle, self._hold, self._push_y = plan["settle"], plan["hold"], plan["push_y"]
        self._support, self._hesitant, self._wobble = plan["support"], plan["hesitant"], plan["wobble"]
        self.DeclareVectorOutputPort("phase", 1, lambda c, o: o.SetFromVector([float(self._st(c).phase)]),
                                     prerequisites_of_calc=self._deps)

    # ------------------------------------------------------------------ what the tags show
    def _seen(self, context, tag) -> bool:
        return self._tag_tau[tag].Eval(context)[0] < 1.0

    def cabinet_from_tag(self, tag7) -> np.ndarray:
        """(x, y, yaw) of the cabinet frame from its top tag's world pose."""
        X = vector_to_pose(tag7)
        yaw = float(np.arctan2(X.rotation().matrix()[1, 0], X.rotation().matrix()[0, 0]))
        c, s = np.cos(yaw), np.sin(yaw)
        p = X.translation() - np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ TOP_TAG_IN_CABINET
        return np.array([p[0], p[1], yaw])

    def _axes(self, cabinet):
        c, s = np.cos(cabinet[2]), np.sin(cabinet[2])
        return np.array([c, s, 0.0]), np.array([-s, c, 0.0])  # into the cabinet, to its left

    def drawer_front(self, cabinet, tag7) -> tuple[np.ndarray, float]:
        """World point at the middle of a drawer's front face (at the tag's height band) and
        how far the drawer is open, from its tag and the cabinet."""
        ex, ey = self._axes(cabinet)
        p_tag = np.asarray(tag7[:3], float)
        origin = p_tag - (DRAWER_TAG_IN_DRAWER[0] * ex + DRAWER_TAG_IN_DRAWER[1] * ey
                          + np.array([0, 0, DRAWER_TAG_IN_DRAWER[2]]))
        opening = float(ex @ (np.array([cabinet[0], cabinet[1], 0.0]) - origin))
        return origin, opening

    def cabinet_point(self, cabinet, x, y, z) -> np.ndarray:
        ex, ey = self._axes(cabinet)
        return np.array([cabinet[0], cabinet[1], 0.0]) + x * ex + y * ey + np.array([0, 0, z])

    def reopened(self, st, context) -> int | None:
        """A drawer closed before and now seen open by more than REOPENED, if any."""
        for tag in st.closed:
            if self._seen(context, tag):
                st.fronts[tag] = self.drawer_front(st.cabinet, self._tag_pose[tag].Eval(context))
                if st.fronts[tag][1] > REOPENED:
                    return tag
        return None

    # ------------------------------------------------------------------ the operator
    def _push_drawer(self, st, t, hand_now, tag, k, context) -> bool:
        """Step machine of one drawer push; True once the drawer is closed and the hand back."""
        if self._seen(context, tag):
            st.fronts[tag] = self.drawer_front(st.cabinet, self._tag_pose[tag].Eval(context))
        if tag not in st.fronts:
            st.goal.pop("left_hand", None)  # wait: the tag has not shown yet (look again)
            return False
        # the hand on the drawer may hide its tag: go on from the last sight of it
        front, opening = st.fronts[tag]
        ex, ey = self._axes(st.cabinet)
        at = front + self._push_y[k] * ey - HAND_RADIUS * ex
        if st.step == 0:  # in front of the drawer
            st.goal["left_hand"] = at - BACK_OFF * ex
            if np.linalg.norm(st.goal["left_hand"] - hand_now["left_hand"]) < 0.01:
                st.step, st.t_step = 1, t
        elif st.step == 1:  # push, watching the tag
            short = self._hesitant and not st.hesitated
            stop = 0.08 if short else HOME
            closed_at = at + opening * ex  # the front once shut
            st.goal["left_hand"] = closed_at + PUSH_PAST * ex
            st.speed = self._push_speed
            # the hand on the front hides the tag near the end: a command that has gone as
            # far as it goes for a while is a drawer pushed home
            stalled = np.linalg.norm(st.goal["left_hand"] - hand_now["left_hand"]) < 0.01 \
                and not self._seen(context, tag) and t - st.t_step > 3.0
            if opening <= stop or (stalled and not short) or t - st.t_step > 25.0:
                st.hesitated = st.hesitated or short
                st.step, st.t_step = (4 if not short else 3), t
        elif st.step == 4:  # home: press on against the stop a moment, as a hand makes sure it latched
            st.goal["left_hand"] = at + opening * ex + PUSH_PAST * ex
            st.speed = self._push_speed
            if t - st.t_step > PRESS_S:
                st.step, st.t_step = 2, t
        elif st.step == 3:  # a hesitant operator pauses, then pushes again
            st.goal["left_hand"] = hand_now["left_hand"].copy()
            if t - st.t_step > 1.0:
                st.step, st.t_step = 1, t
        elif st.step == 2:  # back off
            st.goal["left_hand"] = at - BACK_OFF * ex
            if np.linalg.norm(st.goal["left_hand"] - hand_now["left_hand"]) < 0.015:
                return True
        return False

    def _update(self, context, state):
        # Drake hands the update its own copy of the state (DrawerState.copy): changed in place
        st = state.get_mutable_abstract_state(self._s).get_mutable_value()
        t = context.get_time()
        hand_now = {h: self._hand_in[h].Eval(context)[:3].copy() for h in signals.HANDS}
        contact = self._contact_in.Eval(context)[0] >= 0.5
        st.speed = self._cruise
        if self._seen(context, TOP_TAG):
            st.cabinet = self.cabinet_from_tag(self._tag_pose[TOP_TAG].Eval(context))
        if st.phase in (SUPPORT, LOWER, RELEASE, FINISH):
            tag = self.reopened(st, context)
            if tag is not None:  # push it shut again first, then go on where the plan was
                st.resume, st.reclose = (st.phase, st.step), tag
                st.phase, st.t_phase, st.step, st.t_step = RECLOSE, t, 0, t
        if st.phase == SETTLE:
            if t >= self._settle and st.cabinet is not None:
                st.phase, st.t_phase, st.step = UPPER, t, 0
        elif st.phase == UPPER:
            if self._push_drawer(st, t, hand_now, UPPER_TAG, 0, context):
                st.phase, st.t_phase, st.step = SUPPORT, t, 0
                st.closed = st.closed + (UPPER_TAG,)
        elif st.phase == SUPPORT:
            on = self.cabinet_point(st.cabinet, *self._support, TOP_Z + BALL_RADIUS - 0.004)
            if st.step == 0:  # above the support point
                st.goal["right_hand"] = on + [0, 0, 0.08]
                if np.linalg.norm(st.goal["right_hand"] - hand_now["right_hand"]) < 0.01:
                    st.step = 1
            elif st.step == 1:  # down onto the top
                st.goal["right_hand"], st.speed = on, 0.5 * self._cruise
                if np.linalg.norm(on - hand_now["right_hand"]) < 0.004:
                    st.step, st.contact, st.t_step = 2, 1.0, t
            elif st.step == 2 and contact and t - st.t_step > self._hold:
                st.phase, st.t_phase, st.step = LOWER, t, 0
        elif st.phase == LOWER:
            if self._push_drawer(st, t, hand_now, LOWER_TAG, 1, context):
                st.phase, st.t_phase, st.step = RELEASE, t, 0
                st.contact = 0.0
                st.closed = st.closed + (LOWER_TAG,)
        elif st.phase == RECLOSE:
            if self._push_drawer(st, t, hand_now, st.reclose, DRAWER_INDEX[st.reclose], context):
                (phase, step), st.resume, st.reclose = st.resume, None, None
                # a lower push cut short starts again in front of its drawer
                st.phase, st.t_phase, st.step, st.t_step = phase, t, (0 if phase == LOWER else step), t
        elif st.phase == RELEASE:
            if not contact:  # SEIKO has released the support: lift the hand off the top
                st.goal["right_hand"] = hand_now["right_hand"] + [0, 0, 0.08]
                st.phase, st.t_phase = FINISH, t
        elif st.phase == FINISH:
            if t - st.t_phase > 2.0:
                st.phase, st.done = DONE, 1.0
        if t > self._timeout:
            st.phase, st.done = DONE, 1.0
        for h in signals.HANDS:
            st.v[h] = self._velocity(st, h, hand_now[h], t)

    def _velocity(self, st, hand, now, t) -> np.ndarray:
        """Cruise toward the hand's goal, slow down near it, a small tremor, smooth changes."""
        goal = st.goal.get(hand)
        v = np.zeros(3)
        if goal is not None and st.phase != DONE:
            e = goal - now
            d = float(np.linalg.norm(e))
            speed = st.speed if hand == "left_hand" else min(st.speed, self._cruise)
            v = e / max(d, 1e-9) * min(speed, 1.5 * d)
            a, f, p = self._wobble
            v = v + a * np.sin(2 * np.pi * f * t + p) * min(1.0, d / 0.05)
        dv = np.clip(v - st.v[hand], -0.8 * self._dt, 0.8 * self._dt)
        return st.v[hand] + dv
