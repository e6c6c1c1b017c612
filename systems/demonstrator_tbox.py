"""Scripted demonstrator of the T-box (and U-box) pushing task: an operator with two hands.

Like ReachDemonstrator it acts only through the operator's interface (a twist per hand and
the right hand's contact request) and sees the scene only through the tag detector: it
knows the box's shape relative to its tag (as the operator who built it does) and the fixed
target pose on the table (declared by the scenario), never the true box pose.

It pushes in a loop of *push primitives*, each chosen from the box error seen on the tag:
 - a lateral push on a side (left hand on the +y sides, right hand on the -y sides): next to
   the bar, nearly through the centroid, when the box is hardly turned; at the bar's end or
   the stem's end when it should turn too (whichever turns it the right way);
 - a two-hand push on the bar's near face (both wings), which moves the box away from the
   robot and, pushing one wing farther than the other, turns it; one wing alone to turn it
   in place.
The back of the bar lies beyond Talos's reach even with the support, so an overshoot in x
is left as it is (pushes aim slightly short for that reason).
Whenever the left hand pushes alone beyond X_FAR it first puts the right hand on the table
(contact request 1, waits for SEIKO's contact state) and removes it (request 0, waits for
the release) before the right hand pushes again. Each primitive: move around the box at
push height (never above it: touching the top is a failure), approach, push while watching
the tag and stop once the side has moved as far as wanted (the real hand lags its command
by up to 3 cm, so a distance-only push overshoots), back off, look again.

Each episode draws from its seed: cruise and push speeds, waiting times, the site when two
would do, the push gain (a hesitant operator under-pushes and corrects: the recoveries),
and a small tremor. `done` goes to 1 once the box seen on the tag matches the target
(overlap distance below DONE_DISTANCE) and still does after the hands have withdrawn,
or at the timeout.
"""
from __future__ import annotations

import dataclasses as dc

import numpy as np

from common import metrics
from systems.robot_model import BALL_RADIUS
from systems.two_hand_operator import TwoHandOperator

TABLE_Z = 0.75
# Tag site in the box body frame (models/scenes/{t,u}box.sdf): on top of the bar.
TAG_IN_BOX = np.array([0.07, 0.0])
# Push sites per shape, body frame: name -> (point on the side (x, y), push direction).
SITES = {
    "tbox": {
        "wing_L": ((0.03, 0.10), (1.0, 0.0)), "wing_R": ((0.03, -0.10), (1.0, 0.0)),
        "bar_L": ((0.07, 0.15), (0.0, -1.0)), "bar_R": ((0.07, -0.15), (0.0, 1.0)),
        "stem_L": ((-0.12, 0.04), (0.0, -1.0)), "stem_R": ((-0.12, -0.04), (0.0, 1.0)),
        # On the stem next to the bar: nearly through the centroid, the push hardly turns the box.
        "corner_L": ((-0.03, 0.04), (0.0, -1.0)), "corner_R": ((-0.03, -0.04), (0.0, 1.0)),
        "back": ((0.11, 0.0), (-1.0, 0.0)),
    },
    "ubox": {
        "wing_L": ((-0.15, 0.11), (1.0, 0.0)), "wing_R": ((-0.15, -0.11), (1.0, 0.0)),
        "bar_L": ((0.07, 0.15), (0.0, -1.0)), "bar_R": ((0.07, -0.15), (0.0, 1.0)),
        "stem_L": ((-0.10, 0.15), (0.0, -1.0)), "stem_R": ((-0.10, -0.15), (0.0, 1.0)),
        "back": ((0.11, 0.0), (-1.0, 0.0)),
    },
}
CENTROID = {"tbox": np.array([0.0065, 0.0]), "ubox": np.array([0.02, 0.0])}
WING_HALF_SPAN = {"tbox": 0.10, "ubox": 0.11}
# Push heights of the commands; the real hands ride 1-3 cm higher (measured), and the box
# top is at 0.85 m: keep them low so the sides, never the top, are touched.
HAND_Z = {"left_hand": 0.785, "right_hand": TABLE_Z + BALL_RADIUS + 0.0}
# Initial contact offsets (command to the touched side): the hand's size less how far the real
# hand stays behind its command when pushing (measured ~3 cm), then learnt push after push.
HAND_RADIUS = {"left_hand": 0.02, "right_hand": BALL_RADIUS - 0.025}
R_EFF_RANGE = (0.0, 0.06)
PUSH_MARGIN = 0.03  # m the push aims past its planned distance
MIN_PUSH = 0.006  # m: smaller pushes are lost in the hand's lag
TURN_GAIN = 1.8
STOP_EARLY = 0.002  # m: a push stops this much before the planned box motion (the hand lags)
CLEARANCE = 0.05  # m between a hand and the box side before a push
X_FAR = 0.58  # m: the left hand pushes alone beyond this only with the right hand on the table
REACH_X = {"left_hand": (0.66, 0.745), "right_hand": (0.66, 0.66)}  # (unsupported, supported)
SUPPORT_Z = TABLE_Z + BALL_RADIUS - 0.004  # ball command 4 mm below the table top
LIFT_Z = SUPPORT_Z + 0.06
TOL_XY = 0.005  # m: errors below are left alone
TOL_YAW = np.radians(1.2)
DONE_DISTANCE = 0.27  # overlap distance seen on the tag that ends the episode
TIMEOUT = 150.0  # s
TAG_FRESH = 0.3  # s: a detection younger than this is "seen now"


def wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def rot2(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def box_from_tag(tag7: np.ndarray) -> np.ndarray:
    """Planar box pose (x, y, yaw) from the tag's world pose."""
    x, y, yaw = metrics.planar_pose(tag7)
    return np.r_[np.array([x, y]) - rot2(yaw) @ TAG_IN_BOX, yaw]


def box_error(box: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, float]:
    """Target minus box, position in the box frame, and yaw."""
    e = rot2(-box[2]) @ (target[:2] - box[:2])
    return e, wrap(target[2] - box[2])


def _pose7(p: np.ndarray) -> np.ndarray:
    return np.r_[p[0], p[1], 0.0, np.cos(p[2] / 2), 0.0, 0.0, np.sin(p[2] / 2)]


def seen_distance(shape: str, box: np.ndarray, target: np.ndarray) -> float:
    return metrics.overlap_distance(shape, _pose7(box), _pose7(target))


@dc.dataclass
class Step:
    """One stretch of the plan: waypoints per hand, then an optional contact switch and a wait."""

    way: dict  # hand -> list of 3-D points
    speed: dict  # hand -> m/s
    contact: float | None = None  # right-hand contact request set at the start of the step
    wait: str | None = None  # "on" / "off": wait for the contact state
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
    r_eff: dict = dc.field(default_factory=lambda: dict(HAND_RADIUS))
    push: dict | None = None  # the push being made: hand -> (site name, planned distance)
    push_box: np.ndarray | None = None  # the box seen before that push
    post: dict = dc.field(default_factory=dict)  # hand -> where it backs off to after its push
    pushes: int = 0
    started: bool = False
    checking: float = -1.0  # time the final check began
    done: float = 0.0
    # the decisions so far (for debugging): a tuple, extended by a new tuple, so copies share it
    log: tuple = ()

    def copy(self) -> "DemoState":
        """A copy of what a tick changes in place (lists, dicts, the plan's steps); the arrays
        and tuples are shared: the update only ever replaces them."""
        return dc.replace(self, steps=[step.copy() for step in self.steps], v=dict(self.v),
                          r_eff=dict(self.r_eff), post=dict(self.post))

    def __deepcopy__(self, memo):  # Drake clones abstract state with deepcopy: keep it cheap
        return self.copy()


class PushDemonstrator(TwoHandOperator):
    """The ports of TwoHandOperator for one tag, and pushes (1: primitives so far)."""

    def __init__(self, *, tag_id: int, seed: int, target_xy_yaw, shape: str = "tbox",
                 period: float = 0.01, timeout: float = TIMEOUT):
        if shape not in SITES:
            raise ValueError(f"shape {shape!r}: expected one of {sorted(SITES)}")
        super().__init__(tags=[tag_id], initial_state=DemoState(), period=period)
        rng = np.random.default_rng(seed)
        self._tag = tag_id
        self._rng_seed = seed
        self._shape = shape
        self._target = np.asarray(target_xy_yaw, float)
        self._timeout = timeout
        self._cruise = rng.uniform(0.11, 0.17)  # m/s
        self._push_speed = rng.uniform(0.035, 0.06)  # m/s
        self._gain = rng.uniform(0.8, 1.0) if rng.random() < 0.7 else rng.uniform(0.6, 0.8)
        self._pause = rng.uniform(0.2, 0.8)  # s of looking after each push
        self._prefer_bar = rng.random() < 0.5  # when either side would do
        self._wobble = rng.uniform(0.0, 0.006, 3), rng.uniform(0.2, 0.6, 3), rng.uniform(0, 2 * np.pi, 3)
        self._settle = rng.uniform(0.5, 1.5)
        self.DeclareVectorOutputPort("pushes", 1, lambda c, o: o.SetFromVector([float(self._st(c).pushes)]),
                                     prerequisites_of_calc=self._deps)

    # ------------------------------------------------------------------ geometry
    def site_world(self, box, name, y_shift=0.0):
        p, u = SITES[self._shape][name]
        R = rot2(box[2])
        return box[:2] + R @ (np.array(p) + [0.0, y_shift]), R @ np.array(u)

    def outline_bounds(self, box):
        return metrics.outline(self._shape, *box).bounds  # minx, miny, maxx, maxy

    def homes(self, box):
        minx, miny, maxx, maxy = self.outline_bounds(box)
        return {"left_hand": np.array([0.36, max(0.28, maxy + 0.10), HAND_Z["left_hand"]]),
                "right_hand": np.array([0.36, min(-0.26, miny - 0.10), HAND_Z["right_hand"]])}

    def path(self, box, hand, a, b, r):
        """Waypoints from a to b (3-D, at push height) that keep the hand off the box."""
        from shapely.geometry import LineString

        body = metrics.outline(self._shape, *box).buffer(max(r - 0.005, 0.02))
        free = lambda p, q: not LineString([p[:2], q[:2]]).intersects(body)
        if free(a, b):
            return [b]
        minx, miny, maxx, maxy = self.outline_bounds(box)
        z = b[2]
        safe_x = min(minx - r - 0.03, a[0], b[0])
        side = 1.0 if hand == "left_hand" else -1.0
        lane = maxy + r + 0.04 if side > 0 else miny - r - 0.04
        for via in ([np.r_[safe_x, a[1], z], np.r_[safe_x, b[1], z]],
                    [np.r_[a[0], lane, z], np.r_[b[0], lane, z]],
                    [np.r_[safe_x, a[1], z], np.r_[safe_x, lane, z], np.r_[b[0], lane, z]],
                    [np.r_[a[0], lane, z], np.r_[max(a[0], b[0], maxx + r + 0.03), lane, z],
                     np.r_[b[0] if b[0] > maxx else max(a[0], b[0], maxx + r + 0.03), b[1], z]]):
            pts = [a] + via + [b]
            if all(free(p, q) for p, q in zip(pts, pts[1:])):
                return via + [b]
        return [np.r_[safe_x, a[1], z], np.r_[safe_x, lane, z], np.r_[b[0], lane, z], b]

    def support_point(self, box):
        minx, miny, maxx, maxy = self.outline_bounds(box)
        return np.array([0.46, min(-0.26, miny - 0.11)])

    # ------------------------------------------------------------------ decisions
    def choose(self, box) -> tuple[str, dict]:
        """The next primitive from the seen box: ("done"|"lateral"|"wings"|"back", pushes)."""
        e, eyaw = box_error(box, self._target)
        if seen_distance(self._shape, box, self._target) < 0.6 * DONE_DISTANCE:
            return "done", {}
        c = CENTROID[self._shape]
        if abs(e[1]) > max(TOL_XY, 0.4 * abs(e[0])) or (abs(e[1]) > TOL_XY and abs(e[0]) < 0.01):
            side = "L" if e[1] < 0 else "R"  # push from +y toward -y with the left hand
            options = []
            for n in (f"bar_{side}", f"stem_{side}"):
                p, u = SITES[self._shape][n]
                q = np.array(p) - c
                torque = q[0] * u[1] - q[1] * u[0]
                options.append((n, torque))
            helps = [n for n, tq in options if np.sign(tq) == np.sign(eyaw)]
            corner = f"corner_{side}"
            if abs(eyaw) > np.radians(4.0) and helps:
                name = helps[0]  # turn it on the way
            elif corner in SITES[self._shape] and (abs(eyaw) < np.radians(2.5) or not self._prefer_bar):
                name = corner
            else:
                name = helps[0] if helps else options[0][0]
            hand = "left_hand" if side == "L" else "right_hand"
            return "lateral", {hand: (name, abs(e[1]), 0.0)}
        if e[0] > -TOL_XY and (e[0] > TOL_XY or abs(eyaw) > TOL_YAW):
            w = WING_HALF_SPAN[self._shape]
            dl = e[0] - eyaw * w
            dr = e[0] + eyaw * w
            pushes = {h: (n, d, 0.0) for h, n, d in (("left_hand", "wing_L", dl), ("right_hand", "wing_R", dr))
                      if d > 0.003}
            return "wings", pushes or {"left_hand": ("wing_L", max(dl, 0.003), 0.0)}
        if abs(eyaw) > TOL_YAW:  # too far already: turn it with one wing only
            w = WING_HALF_SPAN[self._shape]
            d = TURN_GAIN * abs(eyaw) * w  # one wing alone also slides the box: push it more
            return "wings", ({"left_hand": ("wing_L", d, 0.0)} if eyaw < 0 else {"right_hand": ("wing_R", d, 0.0)})
        # Too far (the back of the bar is out of reach even with the support): as good as it gets.
        return "done", {}

    def push_distance(self, d: float) -> float:
        """What the operator actually pushes for a seen error d (hesitant: under-pushes)."""
        return float(np.clip(self._gain * d, MIN_PUSH, 0.07)) if d > 0.003 else float(d)

    def plan(self, st: DemoState, hands_now: dict, kind: str, pushes: dict) -> list:
        box = st.box
        homes = self.homes(box)
        steps = []
        stage, goal, post = {}, {}, {}
        for hand, (name, d, y_shift) in pushes.items():
            c, u = self.site_world(box, name, y_shift)
            r = st.r_eff[hand]
            z = HAND_Z[hand]
            stage[hand] = np.r_[c - u * (r + CLEARANCE), z]
            # Aim past the planned distance: the push stops when the box has moved that much.
            g = np.r_[c - u * r + u * (self.push_distance(d) + PUSH_MARGIN), z]
            g[0] = min(g[0], REACH_X[hand][1 if hand == "left_hand" else 0])
            goal[hand] = g
            post[hand] = np.r_[c - u * (r + CLEARANCE), z]
        far = "left_hand" in pushes and max(goal["left_hand"][0], stage["left_hand"][0]) > X_FAR
        if "right_hand" in pushes and st.contact > 0.5:
            steps += self.support_off(box, hands_now["right_hand"])
            hands_now = dict(hands_now, right_hand=self.homes(box)["right_hand"])
        elif far and "right_hand" not in pushes and st.contact < 0.5:
            steps += self.support_on(box, hands_now["right_hand"])
            hands_now = dict(hands_now, right_hand=np.r_[self.support_point(box), SUPPORT_Z])
        way, speed = {}, {}
        for h in ("left_hand", "right_hand"):
            r = st.r_eff[h]
            if h in pushes:
                way[h] = self.path(box, h, hands_now[h], stage[h], r)
            elif not (h == "right_hand" and (st.contact > 0.5 or far)):
                # The idle hand keeps clear of where the box will go.
                way[h] = self.path(box, h, hands_now[h], homes[h], r)
            else:
                continue
            speed[h] = self._cruise
        steps.append(Step(way=way, speed=speed, dwell=0.2, tag=f"{kind}:approach"))
        st.post = post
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

    def _site_progress(self, st: DemoState, hand: str, name: str) -> float:
        """How far the box side pushed by `hand` has moved along the push since it began."""
        c0, u = self.site_world(st.push_box, name)
        p, _ = SITES[self._shape][name]
        c1 = st.box[:2] + rot2(st.box[2]) @ np.array(p)
        return float((c1 - c0) @ u)

    @property
    def style(self) -> dict:
        """This episode's operator style, drawn from the seed: cruise and push speeds (m/s),
        push gain, pause after a push (s)."""
        return {"cruise": self._cruise, "push_speed": self._push_speed, "gain": self._gain,
                "pause": self._pause}

    def learn(self, st: DemoState, box_before, box_after) -> None:
        """How far did each push site move along its push? Adjust that hand's offset."""
        for hand, (name, d_cmd) in st.push.items():
            c0, u = self.site_world(box_before, name)
            p, _ = SITES[self._shape][name]
            c1 = box_after[:2] + rot2(box_after[2]) @ np.array(p)
            moved = float((c1 - c0) @ u)
            if d_cmd <= 0.004:
                continue
            if moved < 0.5 * d_cmd:  # the hand hardly reached the side: it is farther back than thought
                st.r_eff[hand] = float(np.clip(st.r_eff[hand] - 0.01, *R_EFF_RANGE))

    # ------------------------------------------------------------------ the loop
    def _update(self, context, state):
        # Drake hands the update its own copy of the state (DemoState.copy): changed in place
        st = state.get_mutable_abstract_state(self._s).get_mutable_value()
        t = context.get_time()
        hands = {h: self._hand_in[h].Eval(context)[:3].copy() for h in ("left_hand", "right_hand")}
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
        if step.tag.endswith(":push") and st.push and t - st.seen_at < TAG_FRESH:
            for h, (name, d_cmd) in st.push.items():
                if h in step.way and h in st.post and self._site_progress(st, h, name) >= d_cmd - STOP_EARLY:
                    step.way[h] = [st.post[h]]  # far enough: back off at once
                    step.speed[h] = self._cruise
        goals = {}
        reached = True
        for h, way in step.way.items():
            while len(way) > 1 and np.linalg.norm(way[0] - hands[h]) < 0.01:
                way.pop(0)  # pass intermediate waypoints without stopping
            goals[h] = (way[0], step.speed[h])
            if np.linalg.norm(way[0] - hands[h]) > 0.003 or len(way) > 1:
                reached = False
        if step.wait == "on" and contact < 0.5 or step.wait == "off" and contact >= 0.5:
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

    def _decide(self, st: DemoState, t: float, hands: dict) -> None:
        """Learns from the last push, then plans the next one, or checks that the box is done."""
        if st.push is not None:
            self.learn(st, st.push_box, st.box)
            st.push = None
        dist = seen_distance(self._shape, st.box, self._target)
        kind, pushes = self.choose(st.box)
        if dist < DONE_DISTANCE or kind == "done":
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

    def _move_hands(self, st: DemoState, t: float, hands: dict, goals: dict) -> None:
        """Velocities: toward each hand's goal, cruise then slow down, smooth accelerations."""
        a, f, p = self._wobble
        for h in ("left_hand", "right_hand"):
            v = np.zeros(3)
            if h in goals:
                g, vmax = goals[h]
                e = g - hands[h]
                d = np.linalg.norm(e)
                v = e / max(d, 1e-9) * min(vmax, 1.5 * d)
                v += a * np.sin(2 * np.pi * f * t + p) * min(1.0, d / 0.05)
            st.v[h] = st.v[h] + np.clip(v - st.v[h], -0.8 * self._dt, 0.8 * self._dt)
