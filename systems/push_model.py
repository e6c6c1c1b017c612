"""The push tasks' geometry and the scripted operator's push model (systems/demonstrator_tbox.py).

The boxes' push sites and outline (models/scenes/{t,u}box.sdf), where each hand can reach
unsupported and supported, the tuning of the operator's pushes, and the helpers that read
the box's planar pose from its tag and score it against the target.
"""
from __future__ import annotations

import numpy as np

from shapely import affinity
from shapely.geometry import Polygon, box
from shapely.ops import unary_union

from common import metrics, signals
from systems.robot_model import BALL_RADIUS

# Box outlines in their body frame (x, y), the same rectangles as models/scenes/{t,u}box.sdf:
# (centre x, centre y, size x, size y).
BOX_RECTANGLES = {
    "tbox": [(0.07, 0.0, 0.08, 0.30), (-0.08, 0.0, 0.22, 0.08)],
    "ubox": [(0.07, 0.0, 0.08, 0.30), (-0.06, 0.11, 0.18, 0.08), (-0.06, -0.11, 0.18, 0.08)],
}


def outline(shape: str, x: float, y: float, yaw: float) -> Polygon:
    """The box's planar outline placed at (x, y, yaw) in the world."""
    rects = [box(cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2)
             for cx, cy, sx, sy in BOX_RECTANGLES[shape]]
    poly = unary_union(rects)
    return affinity.translate(affinity.rotate(poly, yaw, origin=(0, 0), use_radians=True), x, y)


def overlap_distance(shape: str, box_pose7: np.ndarray, target_pose7: np.ndarray) -> float:
    """Normalised overlap distance sqrt(1 - overlap/area) (paper §IV-B): 0 = on target."""
    a = outline(shape, *metrics.planar_pose(box_pose7))
    b = outline(shape, *metrics.planar_pose(target_pose7))
    return float(np.sqrt(max(0.0, 1.0 - a.intersection(b).area / b.area)))


def best_overlap_distance(shape: str, box_poses: np.ndarray, target_pose7: np.ndarray,
                          stride: int = 10) -> np.ndarray:
    """Lowest overlap distance so far along a trial (the paper's per-trial score), (T,)."""
    box_poses = np.atleast_2d(box_poses)
    d = np.array([overlap_distance(shape, p, target_pose7) for p in box_poses[::stride]])
    return np.repeat(np.minimum.accumulate(d), stride)[: len(box_poses)]


# m: the left hand's command beyond this x (world) pushes out of its unsupported reach; the
# demonstrations put the right hand on the table first (systems/demonstrator_tbox.py)
FAR_REACH_X = 0.58
SUPPORT_X = 0.46  # m: where the right hand's support goes down in x (PushPlanner.support_point)
# m: a right-hand command beyond this x reaches forward beside the left one: a two-hand push,
# which the demonstrations make without the support (it is not there to be put down)
TWO_HAND_X = 0.50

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
# Initial contact offsets (command to the touched side), per hand and push axis (world x:
# the wings, y: the sides): the hand's size less how far the real hand stays behind its
# command there (measured with SEIKO's default weights: the left hand 17 mm short in x,
# the right hand 2-5 mm), then learnt from each push that ran to its planned end.
HAND_RADIUS = {"left_hand": {"x": 0.033, "y": 0.05}, "right_hand": {"x": 0.047, "y": 0.048}}
R_EFF_RANGE = (-0.04, 0.07)  # below 0: the loaded hand stays that far behind its command
LEARN_GAIN = 0.7  # share of a push's distance error that corrects the contact offset
LEARN_STEP = 0.01  # m: at most this per push (one odd push must not spoil the next ones)
BLIND_SHORT = 0.004  # m a push stops short of its planned end while the tag is hidden (an
# overshoot away from the robot cannot be undone: the back of the bar is out of reach)
PUSH_EXTRA = 0.04  # m a push may go past its planned end while the tag shows the box lagging
MIN_PUSH = 0.003  # m: smaller pushes are lost in the hand's lag
TURN_GAIN = 1.8
STOP_EARLY = 0.002  # m: a push stops this much before the planned box motion (the hand lags)
CLEARANCE = 0.05  # m between a hand and the box side before a push
X_FAR = FAR_REACH_X  # m: the left hand pushes alone beyond this only with the right hand on the table
REACH_X = {"left_hand": (0.66, 0.745), "right_hand": (0.66, 0.66)}  # (unsupported, supported)
SUPPORT_Z = TABLE_Z + BALL_RADIUS - 0.004  # ball command 4 mm below the table top
LIFT_Z = SUPPORT_Z + 0.06
TOL_XY = 0.002  # m: errors below are left alone
TOL_YAW = np.radians(0.6)
DONE_DISTANCE = 0.12  # overlap distance seen on the tag that ends the episode
FINE_DISTANCE = 0.45  # seen overlap distance below which each push is chosen by its predicted outcome
FINE_PUSHES = (0.003, 0.004, 0.006, 0.008, 0.011, 0.015, 0.02, 0.03)  # m: the lengths considered
MODEL_SPREAD = (0.7, 1.3)  # a push may move the box 30 % less or more than predicted: choose for both
HIDING_COST = 0.03  # added to the cost of pushing a site whose push hid the tag before
TURN_RANGE = (0.3, 4.0)  # learnt turn factors stay within
OVERSHOOT_COST = 50.0  # per m the box would end beyond the target in x (it cannot be pulled back)
STALL_PUSHES = 6  # pushes without getting nearer: as good as this operator gets it
WAIT_S = 2.0  # s a one-hand operator holds its hand home when the push needed is the other hand's
SUPPORT_AWAIT_S = 6.0  # s a one-hand operator holds still at the start of a far push for the policy's support
TIMEOUT = 150.0  # s
TAG_FRESH = 0.3  # s: a detection younger than this is "seen now"
LOOK_AGAIN = 1.5  # s without seeing the tag, the hands still: they move out of the camera's view


def wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def rot2(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def gyration2(shape: str) -> float:
    """Mean squared distance of the outline's area from its centroid: with the friction spread
    evenly under the box, how a push splits into turning and sliding (quasi-static pushing
    with an ellipsoidal limit surface: a push of length s at lever l turns the box by
    s l / (g2 + l^2) and slides its centre by s g2 / (g2 + l^2))."""
    from shapely.geometry import Point

    poly = outline(shape, 0.0, 0.0, 0.0)
    minx, miny, maxx, maxy = poly.bounds
    xs, ys = np.meshgrid(np.linspace(minx, maxx, 80), np.linspace(miny, maxy, 80))
    pts = np.array([q for q in zip(xs.ravel(), ys.ravel()) if poly.contains(Point(q))])
    return float(np.mean(np.sum((pts - CENTROID[shape]) ** 2, axis=1)))


def site_kind(name: str) -> str:
    """Mirrored sites (wing_L, wing_R) turn the box alike: they share what is learnt."""
    return name.rsplit("_", 1)[0]


def push_axis(u: np.ndarray) -> str:
    """The world axis a push direction mostly follows ("x": the wings, "y": the sides)."""
    return "x" if abs(u[0]) >= abs(u[1]) else "y"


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
    return overlap_distance(shape, _pose7(box), _pose7(target))


class PushPlanner:
    """The operator's push model, mixed into PushDemonstrator: where each site is, what a push
    of a site does to the box, and which push to make. Reads only the demonstrator's
    constants (`_shape`, `_target`, `_hands`, `_gain`, `_prefer_bar`, `_g2`); what it learns
    lives in the demonstrator's state in the Context."""

    # ------------------------------------------------------------------ geometry
    def site_world(self, box, name, y_shift=0.0):
        p, u = SITES[self._shape][name]
        R = rot2(box[2])
        return box[:2] + R @ (np.array(p) + [0.0, y_shift]), R @ np.array(u)

    def outline_bounds(self, box):
        return outline(self._shape, *box).bounds  # minx, miny, maxx, maxy

    def homes(self, box):
        minx, miny, maxx, maxy = self.outline_bounds(box)
        return {"left_hand": np.array([0.36, max(0.28, maxy + 0.10), HAND_Z["left_hand"]]),
                "right_hand": np.array([0.36, min(-0.26, miny - 0.10), HAND_Z["right_hand"]])}

    def path(self, box, hand, a, b, r):
        """Waypoints from a to b (3-D, at push height) that keep the hand off the box."""
        from shapely.geometry import LineString

        body = outline(self._shape, *box).buffer(max(r - 0.005, 0.02))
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
        return np.array([SUPPORT_X, min(-0.26, miny - 0.11)])

    # ------------------------------------------------------------------ decisions
    def lever(self, name: str) -> tuple[float, np.ndarray]:
        """A site's lever about the centroid (> 0: its push turns the box counterclockwise) and
        its push direction, box frame; "wings": both wings at once."""
        if name == "wings":
            return 0.0, np.array([1.0, 0.0])
        c = CENTROID[self._shape]
        p, u = (np.array(v, float) for v in SITES[self._shape][name])
        return float((p - c)[0] * u[1] - (p - c)[1] * u[0]), u

    def predict(self, box, name: str, s: float, turn: float = 1.0) -> np.ndarray:
        """The box after its site `name` is pushed by s (see gyration2); `turn` scales the
        turning (learnt: how this box, on this table, really turns)."""
        c = CENTROID[self._shape]
        l, u = self.lever(name)
        k = self._g2 + l * l
        yaw = box[2] + turn * s * l / k
        centre = box[:2] + rot2(box[2]) @ (c + u * s * self._g2 / k)
        return np.r_[centre - rot2(yaw) @ c, yaw]

    def _push_cost(self, box, name: str, s: float, turn: float = 1.0) -> float:
        """The worse predicted outcome of a push over the model's spread, and its overshoot."""
        cost = 0.0
        for k in MODEL_SPREAD:
            after = self.predict(box, name, k * s, turn)
            e, _ = box_error(after, self._target)
            cost = max(cost, seen_distance(self._shape, after, self._target)
                       + OVERSHOOT_COST * max(0.0, -e[0] - TOL_XY))
        return cost

    def fine_choose(self, box, turn: dict | None = None, hiding=frozenset()) -> tuple[str, dict]:
        """Near the target: the one push (a site or both wings, and its length) whose predicted
        outcome is best even if the box moves 30 % more or less than predicted; a site whose
        push hid the tag before costs HIDING_COST more (it is pushed blind). The push must beat
        the box as it is by 0.005: its seen distance (the two-hand demonstrator, as its
        datasets were recorded), or with its overshoot cost too (the one-hand operator, whose
        box may lie beyond the target already: a push that turns it is still worth making)."""
        here = self._push_cost(box, "wings", 0.0) if not self.drives("wings") else \
            seen_distance(self._shape, box, self._target)
        best, choice = here - 0.005, None
        names = [n for n in SITES[self._shape] if n != "back"] + ["wings"]
        for name in filter(self.drives, names):
            k = (turn or {}).get(site_kind(name), 1.0)
            blind = HIDING_COST if name in hiding or name == "wings" and {"wing_L", "wing_R"} & hiding else 0.0
            for s in FINE_PUSHES:
                cost = self._push_cost(box, name, s, k) + blind
                if cost < best:
                    best, choice = cost, (name, s)
        if choice is None:  # no push of its own helps; the policy's hand might
            return ("done" if self.drives("wings") else "wait"), {}
        name, s = choice
        d = s / self._gain  # push_distance applies the operator's gain again
        if name == "wings":
            return "wings", {"left_hand": ("wing_L", d, 0.0), "right_hand": ("wing_R", d, 0.0)}
        hand = "left_hand" if name.endswith("_L") else "right_hand"
        return ("wings" if name.startswith("wing") else "lateral"), {hand: (name, d, 0.0)}

    def drives(self, name: str) -> bool:
        """Whether this operator pushes site `name` ("wings": both wings at once) itself."""
        left, right = signals.HANDS
        hands = signals.HANDS if name == "wings" else (left,) if name.endswith("_L") else (right,)
        return set(hands) <= set(self._hands)

    def choose(self, box, turn: dict | None = None, hiding=frozenset()) -> tuple[str, dict]:
        """The next primitive from the seen box: ("done"|"wait"|"lateral"|"wings", pushes),
        the pushes only those of the hands this operator drives ("wait" when none is left)."""
        kind, pushes = self._choose(box, turn, hiding)
        own = {h: p for h, p in pushes.items() if h in self._hands}
        if kind != "done" and own != pushes:  # the push wanted needs the other hand: half of
            return self.fine_choose(box, turn, hiding)  # it is no plan; its best own one, or wait
        return kind, own

    def _choose(self, box, turn: dict | None = None, hiding=frozenset()) -> tuple[str, dict]:
        """The next primitive with both hands, from the seen box."""
        e, eyaw = box_error(box, self._target)
        dist = seen_distance(self._shape, box, self._target)
        if dist < 0.6 * DONE_DISTANCE:
            return "done", {}
        if dist < FINE_DISTANCE:
            return self.fine_choose(box, turn, hiding)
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
