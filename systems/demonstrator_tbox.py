"""Scripted demonstrator of the T-box (and U-box) pushing task: an operator with two hands.

Like ReachDemonstrator it acts only through the operator's interface (a twist per hand and
the right hand's contact request) and sees the scene only through the tag detector: it
knows the box's shape relative to its tag (as the operator who built it does) and the fixed
target pose on the table (declared by the scenario), never the true box pose.

It pushes in a loop of *push primitives*. Far from the target each is chosen by rules from
the box error seen on the tag:
 - a lateral push on a side (left hand on the +y sides, right hand on the -y sides): next to
   the bar, nearly through the centroid, when the box is hardly turned; at the bar's end or
   the stem's end when it should turn too (whichever turns it the right way);
 - a two-hand push on the bar's near face (both wings), which moves the box away from the
   robot and, pushing one wing farther than the other, turns it; one wing alone to turn it
   in place.
Near it (seen overlap distance below FINE_DISTANCE) a model chooses: every site, and both
wings at once, at each of FINE_PUSHES, is scored by the box it would leave (quasi-static
pushing, `gyration2`), at the worse of 0.7x and 1.3x the push, with a cost for ending
beyond the target in x; the operator learns how much each kind of site really turns the box
and avoids the sites whose push hid the tag before (results/tbox_demonstrator/NOTES.md).
The back of the bar lies beyond Talos's reach even with the support, so an overshoot in x
is left as it is (pushes aim slightly short for that reason).
Whenever the left hand pushes alone beyond X_FAR it first puts the right hand on the table
(contact request 1, waits for SEIKO's contact state) and removes it (request 0, waits for
the release) before the right hand pushes again. Each primitive: move around the box at
push height (never above it: touching the top is a failure), approach, push while watching
the tag and stop once the side has moved as far as wanted (the loaded hand lags its command
by up to a few cm, so the command may go past the planned end while the tag shows the box
lagging), or, when the arm hides the tag, just short of the planned end; back off, look again.
Each push teaches the operator its hand's contact offset along that axis: how far the box
side moved against how far the command went past its planned end.

With `hands=("left_hand",)` it is the scripted operator of shared autonomy (paper §IV-C):
it drives the left hand only and knows it. It plans only the pushes its left hand can make,
never places the support itself (the policy drives the right hand and its contact), reaches
as far as the support would let it, holding still at the start of a far push for up to
SUPPORT_AWAIT_S for the policy's support (the contact state it sees, as a person sees the
right hand on the table), and when the box needs a push from the right it holds its
hand home and looks again, giving the policy time (a `wait`: it counts as no push), unless
one of its own pushes, scored as near the target (`fine_choose`), would bring the box nearer;
the same when the push wanted takes both hands (half of it is no plan).

Each episode draws from the demonstrator's own random stream (common/random_streams.py), never
from the scene's: cruise and push speeds, waiting times, the site when two
would do, the push gain (a hesitant operator under-pushes and corrects: the recoveries),
and a small tremor. `done` goes to 1 once the box seen on the tag matches the target
(overlap distance below DONE_DISTANCE) and still does after the hands have withdrawn,
after STALL_PUSHES pushes that brought it no nearer, or at the timeout.
"""
from __future__ import annotations

import dataclasses as dc

import numpy as np

from common import signals
from systems.push_model import (
    PushPlanner, SITES, CENTROID, HAND_Z, HAND_RADIUS, R_EFF_RANGE, LEARN_GAIN, LEARN_STEP,
    BLIND_SHORT, PUSH_EXTRA, STOP_EARLY, CLEARANCE, X_FAR, REACH_X, SUPPORT_Z, LIFT_Z,
    DONE_DISTANCE, TURN_RANGE, STALL_PUSHES, WAIT_S, SUPPORT_AWAIT_S, TIMEOUT, TAG_FRESH, LOOK_AGAIN, wrap,
    rot2, gyration2, site_kind, push_axis, box_from_tag, seen_distance)
from systems.robot_model import BALL_RADIUS
from systems.two_hand_operator import TwoHandOperator


@dc.dataclass
class Step:
    """One stretch of the plan: waypoints per hand, then an optional contact switch and a wait."""

    way: dict  # hand -> list of 3-D points
    speed: dict  # hand -> m/s
    contact: float | None = None  # right-hand contact request set at the start of the step
    wait: str | None = None  # "on" / "off": wait for the contact state
    wait_s: float | None = None  # s it waits for it at most (None: until it comes)
    dwell: float = 0.0  # s held at the end
    tag: str = ""

    def copy(self) -> "Step":
        """A copy whose waypoint lists and speeds may change (the points are only replaced)."""
        return dc.replace(self, way={h: list(w) for h, w in self.way.items()}, speed=dict(self.speed))


@dc.dataclass
class DemoState:
    t_step: float = 0.0  # when the current step started (or its waypoints ended)
    steps: list = dc.field(default_factory=list)
    reached_at: float = -1.0
    v: dict = dc.field(default_factory=lambda: {"left_hand": np.zeros(3), "right_hand": np.zeros(3)})
    contact: float = 0.0
    box: np.ndarray | None = None
    seen_at: float = -1e9
    r_eff: dict = dc.field(default_factory=lambda: {h: dict(r) for h, r in HAND_RADIUS.items()})
    push: dict | None = None  # the push being made: hand -> (site name, planned distance)
    push_box: np.ndarray | None = None  # the box seen before that push
    nominal: dict = dc.field(default_factory=dict)  # hand -> (planned end of its push, direction)
    depth: dict = dc.field(default_factory=dict)  # hand -> how far its command went past that end
    post: dict = dc.field(default_factory=dict)  # hand -> where it backs off to after its push
    pushes: int = 0
    started: bool = False
    checking: float = -1.0  # time the final check began
    best_seen: float = 1.0  # the lowest overlap distance seen after a push
    stalled: int = 0  # pushes since that last improved
    turn: dict = dc.field(default_factory=dict)  # site kind -> how much more it turns than modelled
    hiding: frozenset = frozenset()  # sites whose push hid the tag from the camera
    done: float = 0.0
    # the decisions so far (for debugging): a tuple, extended by a new tuple, so copies share it
    log: tuple = ()

    def copy(self) -> "DemoState":
        """A copy of what a tick changes in place (lists, dicts, the plan's steps); the arrays
        and tuples are shared: the update only ever replaces them."""
        return dc.replace(self, steps=[step.copy() for step in self.steps], v=dict(self.v),
                          r_eff={h: dict(r) for h, r in self.r_eff.items()}, post=dict(self.post),
                          nominal=dict(self.nominal), depth=dict(self.depth))

    def __deepcopy__(self, memo):  # Drake clones abstract state with deepcopy: keep it cheap
        return self.copy()


def draw_plan(rng: np.random.Generator) -> dict:
    """One episode's operator style, drawn from the demonstrator's stream."""
    return {"cruise": rng.uniform(0.11, 0.17),                    # m/s
            "push_speed": rng.uniform(0.035, 0.06),               # m/s
            "gain": rng.uniform(0.8, 1.0) if rng.random() < 0.7 else rng.uniform(0.6, 0.8),
            "pause": rng.uniform(0.2, 0.8),                       # s of looking after each push
            "prefer_bar": bool(rng.random() < 0.5),               # when either side would do
            "wobble": (rng.uniform(0.0, 0.006, 3), rng.uniform(0.2, 0.6, 3), rng.uniform(0, 2 * np.pi, 3)),
            "settle": rng.uniform(0.5, 1.5)}


class PushDemonstrator(PushPlanner, TwoHandOperator):
    """The ports of TwoHandOperator for one tag, and pushes (1: primitives so far)."""

    def __init__(self, *, tag_id: int, rng: np.random.Generator, target_xy_yaw, shape: str = "tbox",
                 period: float = 0.01, timeout: float = TIMEOUT,
                 hands: tuple = signals.HANDS):
        if shape not in SITES:
            raise ValueError(f"shape {shape!r}: expected one of {sorted(SITES)}")
        if tuple(sorted(hands)) not in (signals.HANDS[:1], signals.HANDS):
            raise ValueError(f"hands {hands!r}: expected both hands, or ('left_hand',) for shared autonomy")
        super().__init__(tags=[tag_id], initial_state=DemoState(), period=period)
        plan = draw_plan(rng)
        self._tag = tag_id
        self._shape = shape
        self._target = np.asarray(target_xy_yaw, float)
        self._timeout = timeout
        self._hands = tuple(sorted(hands))  # the hands it drives; the policy drives the others
        self._cruise, self._push_speed, self._gain = plan["cruise"], plan["push_speed"], plan["gain"]
        self._pause, self._prefer_bar, self._settle = plan["pause"], plan["prefer_bar"], plan["settle"]
        self._wobble = plan["wobble"]
        self._g2 = gyration2(shape)
        self.DeclareVectorOutputPort("pushes", 1, lambda c, o: o.SetFromVector([float(self._st(c).pushes)]),
                                     prerequisites_of_calc=self._deps)

    def plan(self, st: DemoState, hands_now: dict, kind: str, pushes: dict) -> list:
        box = st.box
        homes = self.homes(box)
        steps = []
        stage, goal, post, nominal = {}, {}, {}, {}
        for hand, (name, d, y_shift) in pushes.items():
            c, u = self.site_world(box, name, y_shift)
            r = st.r_eff[hand][push_axis(u)]
            z = HAND_Z[hand]
            stage[hand] = np.r_[c - u * (r + CLEARANCE), z]
            # The planned end, and past it: the push stops when the tag shows the box has moved
            # as far as wanted (or, the tag hidden, just past the planned end).
            end = c - u * r + u * self.push_distance(d)
            nominal[hand] = (end, u)
            g = np.r_[end + u * PUSH_EXTRA, z]
            g[0] = min(g[0], REACH_X[hand][1 if hand == "left_hand" else 0])
            goal[hand] = g
            post[hand] = np.r_[c - u * (r + CLEARANCE), z]
        far = "left_hand" in pushes and max(goal["left_hand"][0], stage["left_hand"][0]) > X_FAR
        supports = "right_hand" in self._hands  # else the policy places it: the left reaches out
        if supports and "right_hand" in pushes and st.contact > 0.5:
            steps += self.support_off(box, hands_now["right_hand"])
            hands_now = dict(hands_now, right_hand=self.homes(box)["right_hand"])
        elif supports and far and "right_hand" not in pushes and st.contact < 0.5:
            steps += self.support_on(box, hands_now["right_hand"])
            hands_now = dict(hands_now, right_hand=np.r_[self.support_point(box), SUPPORT_Z])
        way, speed = {}, {}
        for h in self._hands:
            r = max(st.r_eff[h].values())  # keep the whole hand off the box
            if h in pushes:
                way[h] = self.path(box, h, hands_now[h], stage[h], r)
            elif not (h == "right_hand" and (st.contact > 0.5 or far)):
                # The idle hand keeps clear of where the box will go.
                way[h] = self.path(box, h, hands_now[h], homes[h], r)
            else:
                continue
            speed[h] = self._cruise
        steps.append(Step(way=way, speed=speed, dwell=0.2, tag=f"{kind}:approach"))
        if far and not supports:
            # as a person at the left hand does: it holds at the far push's start and lets the
            # policy put the support down, then pushes whether it came or not
            steps.append(Step(way={}, speed={}, wait="on", wait_s=SUPPORT_AWAIT_S, tag=f"{kind}:await_support"))
        st.post = post
        st.nominal, st.depth = nominal, {h: -np.inf for h in pushes}
        slow = seen_distance(self._shape, box, self._target) < 0.45  # fine adjustments: slower
        v_push = self._push_speed * (0.5 if slow else 1.0)
        steps.append(Step(way={h: [goal[h]] for h in pushes}, speed={h: v_push for h in pushes},
                          dwell=0.3, tag=f"{kind}:push"))
        steps.append(Step(way={h: [post[h]] for h in pushes}, speed={h: self._cruise for h in pushes},
                          dwell=self._pause, tag=f"{kind}:retreat"))
        return steps

    def support_on(self, box, right_now) -> list:
        sp = self.support_point(box)
        above = np.r_[sp, LIFT_Z]
        way = self.path(box, "right_hand", np.r_[right_now[:2], LIFT_Z], above, BALL_RADIUS)
        return [Step(way={"right_hand": [np.r_[right_now[:2], LIFT_Z]] + way}, speed={"right_hand": self._cruise},
                     tag="support:move"),
                Step(way={"right_hand": [np.r_[sp, SUPPORT_Z]]}, speed={"right_hand": 0.04}, dwell=0.3,
                     tag="support:descend"),
                Step(way={}, speed={}, contact=1.0, wait="on", dwell=0.5, tag="support:enable")]

    def support_off(self, box, right_now) -> list:
        home = self.homes(box)["right_hand"]
        up = np.r_[right_now[:2], LIFT_Z]
        return [Step(way={}, speed={}, contact=0.0, wait="off", dwell=0.3, tag="support:release"),
                Step(way={"right_hand": [up] + self.path(box, "right_hand", up, home, BALL_RADIUS)},
                     speed={"right_hand": self._cruise}, tag="support:lift")]

    def site_motion(self, box_before, box_after, name: str) -> float:
        """How far the site `name` moved along its push from one seen box to another."""
        c0, u = self.site_world(box_before, name)
        p, _ = SITES[self._shape][name]
        c1 = box_after[:2] + rot2(box_after[2]) @ np.array(p)
        return float((c1 - c0) @ u)

    @property
    def style(self) -> dict:
        """This episode's operator style, drawn from the seed: cruise and push speeds (m/s),
        push gain, pause after a push (s)."""
        return {"cruise": self._cruise, "push_speed": self._push_speed, "gain": self._gain,
                "pause": self._pause}

    def learn(self, st: DemoState, box_before, box_after) -> None:
        """How far did each push site move along its push, against how far its command went
        past the planned end? The difference is the error of the hand's contact offset."""
        for hand, (name, d_cmd) in st.push.items():
            depth = st.depth.get(hand, -np.inf)
            if d_cmd <= 0.002 or not np.isfinite(depth):
                continue
            moved = self.site_motion(box_before, box_after, name)
            if moved < 0.0005 and d_cmd + depth < 0.0005:
                continue  # the hand stopped before it could have touched: no news
            axis = push_axis(self.site_world(box_before, name)[1])
            step = np.clip(LEARN_GAIN * (moved - d_cmd - depth), -LEARN_STEP, LEARN_STEP)
            r = st.r_eff[hand][axis] + step
            st.r_eff[hand][axis] = float(np.clip(r, *R_EFF_RANGE))
        if len(st.push) == 1:  # one site pushed: how much did the box turn for how far it moved?
            (name, _), = st.push.values()
            self.learn_turn(st, name, box_before, box_after)

    def learn_turn(self, st: DemoState, name: str, box_before, box_after) -> None:
        """Compares the turn seen with the turn predicted for the site's seen motion and moves
        that kind of site's turn factor toward their ratio (halfway, in log scale)."""
        l, u = self.lever(name)
        c = CENTROID[self._shape]
        centre = lambda b: b[:2] + rot2(b[2]) @ c
        slid = float((rot2(-box_before[2]) @ (centre(box_after) - centre(box_before))) @ u)
        turned = wrap(box_after[2] - box_before[2])
        predicted = slid * l / self._g2  # the model's turn for that slide of the centre
        if abs(predicted) < np.radians(0.3) or abs(turned) < np.radians(0.1):
            return
        ratio = float(np.clip(turned / predicted, *TURN_RANGE))
        kind = site_kind(name)
        st.turn = dict(st.turn, **{kind: float(np.sqrt(st.turn.get(kind, 1.0) * ratio))})

    # ------------------------------------------------------------------ the loop
    def _update(self, context, state):
        # Drake hands the update its own copy of the state (DemoState.copy): changed in place
        st = state.get_mutable_abstract_state(self._s).get_mutable_value()
        t = context.get_time()
        hands = {h: self._hand_in[h].Eval(context)[:3].copy() for h in signals.HANDS}
        self._look(context, st, t)
        contact = self._contact_in.Eval(context)[0]
        goals = {}
        if st.done < 0.5:
            if t > self._timeout:
                st.done = 1.0
            elif not st.started:
                self._start(st, t, hands)
            elif st.steps:
                goals = self._follow_step(st, t, hands, contact)
            elif t - st.seen_at < TAG_FRESH and t - st.t_step > 0.6:  # look, then decide
                self._decide(st, t, hands)
            elif t - st.seen_at > LOOK_AGAIN and t - st.t_step > LOOK_AGAIN:
                self._clear_view(st, t, hands)  # an arm hides the tag: take the hands home
        self._move_hands(st, t, hands, goals)

    def _look(self, context, st: DemoState, t: float) -> None:
        """The box seen on the tag, smoothed while it stays in view."""
        if self._tag_tau[self._tag].Eval(context)[0] < TAG_FRESH:
            b = box_from_tag(self._tag_pose[self._tag].Eval(context))
            if st.box is None or t - st.seen_at > 0.5:
                st.box = b
            else:  # smooth the detector's noise, as an eye does
                a = 0.1
                st.box = np.r_[(1 - a) * st.box[:2] + a * b[:2], st.box[2] + a * wrap(b[2] - st.box[2])]
            st.seen_at = t

    def _start(self, st: DemoState, t: float, hands: dict) -> None:
        """After settling, once the box is seen: the hands lift to push height and go home."""
        if t >= self._settle and st.box is not None:
            homes = self.homes(st.box)
            lift = {h: np.r_[hands[h][:2], HAND_Z[h]] for h in hands}
            st.steps = [Step(way={h: [lift[h], homes[h]] for h in hands},
                             speed={h: self._cruise for h in hands}, dwell=0.3, tag="start")]
            st.started, st.t_step = True, t

    def _follow_step(self, st: DemoState, t: float, hands: dict, contact: float) -> dict:
        """Advances the current step of the plan; returns the hands' (goal, speed)."""
        step = st.steps[0]
        if step.contact is not None and st.contact != step.contact:
            st.contact = step.contact
        if step.tag.endswith(":push") and st.push:
            self._watch_push(st, t, step, hands)
        goals = {}
        reached = True
        for h, way in step.way.items():
            while len(way) > 1 and np.linalg.norm(way[0] - hands[h]) < 0.01:
                way.pop(0)  # pass intermediate waypoints without stopping
            goals[h] = (way[0], step.speed[h])
            if np.linalg.norm(way[0] - hands[h]) > 0.003 or len(way) > 1:
                reached = False
        waited_out = step.wait_s is not None and t - st.t_step > step.wait_s
        if (step.wait == "on" and contact < 0.5 or step.wait == "off" and contact >= 0.5) and not waited_out:
            reached = False
        if not reached:
            st.reached_at = -1.0
        elif st.reached_at < 0:
            st.reached_at = t
        elif t - st.reached_at >= step.dwell:
            st.steps.pop(0)
            st.reached_at = -1.0
            st.t_step = t
            if step.tag.endswith(":push"):
                st.pushes += 1
        return goals

    def _watch_push(self, st: DemoState, t: float, step: Step, hands: dict) -> None:
        """Ends each hand's push once the tag shows its side has moved as far as wanted, or,
        with the tag hidden (by the arm), short of the planned end (by BLIND_SHORT, or half
        the push when it is shorter). Remembers the sites whose push hid the tag."""
        fresh = t - st.seen_at < TAG_FRESH
        for h, (name, d_cmd) in st.push.items():
            if h not in step.way or h not in st.post or np.array_equal(step.way[h][0], st.post[h]):
                continue
            end, u = st.nominal[h]
            st.depth[h] = max(st.depth[h], float((hands[h][:2] - end) @ u))
            if not fresh and name not in st.hiding:
                st.hiding = st.hiding | {name}
            if fresh and self.site_motion(st.push_box, st.box, name) >= d_cmd - STOP_EARLY \
                    or not fresh and st.depth[h] >= -min(BLIND_SHORT, 0.5 * d_cmd):
                step.way[h] = [st.post[h]]  # far enough: back off at once
                step.speed[h] = self._cruise

    def _clear_view(self, st: DemoState, t: float, hands: dict) -> None:
        """Both hands home (around the box as last seen), so that the camera sees the tag."""
        st.steps, st.t_step = [self._home_step(st, hands, dwell=0.3, tag="look")], t

    def _home_step(self, st: DemoState, hands: dict, *, dwell: float, tag: str) -> Step:
        """Its hands home around the box as last seen (a supporting right hand stays put)."""
        homes = self.homes(st.box)
        way = {h: self.path(st.box, h, hands[h], homes[h], max(st.r_eff[h].values()))
               for h in self._hands if not (h == "right_hand" and st.contact > 0.5)}
        return Step(way=way, speed={h: self._cruise for h in way}, dwell=dwell, tag=tag)

    def _decide(self, st: DemoState, t: float, hands: dict) -> None:
        """Learns from the last push, then plans the next one, or checks that the box is done."""
        if st.push is not None:
            self.learn(st, st.push_box, st.box)
            st.push = None
        dist = seen_distance(self._shape, st.box, self._target)
        kind, pushes = self.choose(st.box, st.turn, st.hiding)
        if kind == "wait" and dist >= DONE_DISTANCE:  # the other hand's push: the policy's turn
            return self._wait(st, t, hands)
        if st.checking < 0:  # once per push: did it bring the box nearer?
            st.stalled = 0 if dist < st.best_seen - 0.01 else st.stalled + 1
            st.best_seen = min(st.best_seen, dist)
        if st.stalled >= STALL_PUSHES and not self.drives("wings") and dist >= DONE_DISTANCE:
            # the one-hand operator of a trial does not give up before its end: it lets the
            # policy act, then tries again
            st.stalled = 0
            return self._wait(st, t, hands)
        if dist < DONE_DISTANCE or kind == "done" or st.stalled >= STALL_PUSHES:
            if st.checking < 0:
                st.checking = t
            elif t - st.checking > 1.0:
                st.done = 1.0
            return
        st.checking = -1.0
        st.log = st.log + ((round(t, 2), kind, {h: (n, round(d, 4)) for h, (n, d, _) in pushes.items()},
                            np.round(st.box, 4).tolist(), round(dist, 3)),)
        st.steps = self.plan(st, hands, kind, pushes)
        st.push = {h: (n, self.push_distance(d)) for h, (n, d, _) in pushes.items() if n != "back"}
        st.push_box = st.box.copy()
        st.t_step = t

    def _wait(self, st: DemoState, t: float, hands: dict) -> None:
        """Its hands home, held there for WAIT_S: out of the way of the policy's push."""
        st.checking = -1.0
        st.steps, st.t_step = [self._home_step(st, hands, dwell=WAIT_S, tag="wait")], t

    def _move_hands(self, st: DemoState, t: float, hands: dict, goals: dict) -> None:
        """Velocities: toward each hand's goal, cruise then slow down, smooth accelerations."""
        a, f, p = self._wobble
        for h in signals.HANDS:
            v = np.zeros(3)
            if h in goals:
                g, vmax = goals[h]
                e = g - hands[h]
                d = np.linalg.norm(e)
                v = e / max(d, 1e-9) * min(vmax, 1.5 * d)
                v += a * np.sin(2 * np.pi * f * t + p) * min(1.0, d / 0.05)
            st.v[h] = st.v[h] + np.clip(v - st.v[h], -0.8 * self._dt, 0.8 * self._dt)
