"""Task metrics as pure functions of recorded signals (numpy only: no Drake, no torch).

The same functions score a simulated run, a dataset episode or a hardware log.
"""
from __future__ import annotations

import numpy as np
from shapely import affinity
from shapely.geometry import Polygon, box
from shapely.ops import unary_union
from common import signals

FALL_HEIGHT_DROP = 0.25  # m: base lower than its start by this much means a fall
FALL_TILT_DEG = 35.0  # base tilt from upright that means a fall


def base_tilt_deg(quat_wxyz: np.ndarray) -> np.ndarray:
    """Angle between the base z axis and the world z axis, for (T, 4) quaternions."""
    q = np.atleast_2d(quat_wxyz)
    w, x, y, z = q.T
    zz = 1.0 - 2.0 * (x * x + y * y)  # R[2, 2]
    return np.degrees(np.arccos(np.clip(zz, -1.0, 1.0)))


def fell(base_position: np.ndarray, base_quat_wxyz: np.ndarray) -> bool:
    """A fall: the base dropped by FALL_HEIGHT_DROP or tilted past FALL_TILT_DEG."""
    p = np.atleast_2d(base_position)
    drop = p[0, 2] - p[:, 2].min()
    return bool(drop > FALL_HEIGHT_DROP or base_tilt_deg(base_quat_wxyz).max() > FALL_TILT_DEG)


def base_drift(base_position: np.ndarray) -> float:
    """Largest distance of the base from its initial position (m)."""
    p = np.atleast_2d(base_position)
    return float(np.linalg.norm(p - p[0], axis=1).max())


def placement_error(contact_position: np.ndarray, targets: np.ndarray) -> tuple[float, int]:
    """Distance from a contact position to the closest target, and that target's index."""
    d = np.linalg.norm(np.atleast_2d(targets) - contact_position, axis=1)
    return float(d.min()), int(d.argmin())


# Box outlines in their body frame (x, y), the same rectangles as models/scenes/{t,u}box.sdf:
# (centre x, centre y, size x, size y).
BOX_RECTANGLES = {
    "tbox": [(0.07, 0.0, 0.08, 0.30), (-0.08, 0.0, 0.22, 0.08)],
    "ubox": [(0.07, 0.0, 0.08, 0.30), (-0.06, 0.11, 0.18, 0.08), (-0.06, -0.11, 0.18, 0.08)],
}
PUSH_SUCCESS_DISTANCE = 0.3


def outline(shape: str, x: float, y: float, yaw: float) -> Polygon:
    """The box's planar outline placed at (x, y, yaw) in the world."""
    rects = [box(cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2)
             for cx, cy, sx, sy in BOX_RECTANGLES[shape]]
    poly = unary_union(rects)
    return affinity.translate(affinity.rotate(poly, yaw, origin=(0, 0), use_radians=True), x, y)


def planar_pose(pose7: np.ndarray) -> tuple[float, float, float]:
    """(x, y, yaw) of a [x, y, z, qw, qx, qy, qz] pose."""
    x, y, _, w, qx, qy, qz = np.asarray(pose7, float)
    return x, y, float(np.arctan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz)))


def overlap_distance(shape: str, box_pose7: np.ndarray, target_pose7: np.ndarray) -> float:
    """Normalised overlap distance sqrt(1 - overlap/area) (paper §IV-B): 0 = on target."""
    a = outline(shape, *planar_pose(box_pose7))
    b = outline(shape, *planar_pose(target_pose7))
    return float(np.sqrt(max(0.0, 1.0 - a.intersection(b).area / b.area)))


def best_overlap_distance(shape: str, box_poses: np.ndarray, target_pose7: np.ndarray,
                          stride: int = 10) -> np.ndarray:
    """Lowest overlap distance so far along a trial (the paper's per-trial score), (T,)."""
    box_poses = np.atleast_2d(box_poses)
    d = np.array([overlap_distance(shape, p, target_pose7) for p in box_poses[::stride]])
    return np.repeat(np.minimum.accumulate(d), stride)[: len(box_poses)]


BALL_RADIUS = 0.05  # m, the right ball hand (systems/robot_model.py)
REACH_SUCCESS_DISTANCE = 0.08  # m (paper §IV-A)


def reach_outcome(frames: dict) -> dict:
    """Reach trial outcome from recorded signals: success (contact enabled and the ball's
    lowest point within 8 cm of the closest platform's top centre), placement error, and
    which platform (0 left, 1 right)."""
    contact = bool(np.ravel(frames["right_hand.contact_state"][-1])[0] >= 0.5)  # (T,) or (T, 1)
    # The ball's true centre where recorded (older datasets: SEIKO's frozen contact pose).
    hand = frames.get("truth.right_hand.pose", frames["right_hand.pose_retargeted"])
    ball = hand[-1, :3] - np.array([0.0, 0.0, BALL_RADIUS])
    tops = np.stack([frames["truth.left_platform.pose"][-1, :3], frames["truth.right_platform.pose"][-1, :3]])
    err, closest = placement_error(ball, tops)
    # where the ball is along the line from the left top centre (0) to the right one (1), and
    # off it (m): a contact averaged between the two modes lies near 0.5
    line = tops[1] - tops[0]
    along = float((ball - tops[0]) @ line / (line @ line))
    across = float(np.linalg.norm((ball - tops[0]) - along * line))
    return {"contact_enabled": contact, "success": bool(contact and err < REACH_SUCCESS_DISTANCE),
            "placement_error_m": err, "platform": closest,
            "along_platforms": along, "across_platforms_m": across}


def push_outcome(frames: dict, shape: str) -> dict:
    """T/U-box: success when the best overlap distance of the episode is below 0.3 (paper §IV-B)."""
    boxes = np.atleast_2d(frames["truth.box.pose"])
    target = np.atleast_2d(frames["truth.target.pose"])[-1]
    best = float(best_overlap_distance(shape, boxes, target, stride=1 if len(boxes) < 10 else 10)[-1])
    return {"success": bool(best < PUSH_SUCCESS_DISTANCE), "best_distance": best,
            "final_distance": overlap_distance(shape, boxes[-1], target)}


# A drawer is closed when it is latched: within DRAWER_CLOSED of its stop (the slide's lower
# limit at 0, models/scenes/dishwasher.sdf) for DRAWER_DWELL_S. 5 mm: a real drawer's latch
# or detent engages only in the last few millimetres of travel, and the robot's push (tens
# of N against Drake's joint-limit constraint) and the tag's pose noise (< 1 mm at the
# drawer, docs/camera.md) stay well inside it. A drawer 2 cm open does not latch, and a
# dishwasher would not start (docs/evaluation.md §The dishwasher's closing rule).
DRAWER_CLOSED = 0.005  # m
DRAWER_DWELL_S = 2.0   # s latched before the drawer counts as closed
# The earlier, lenient reading (open less than 2 cm once), reported beside as such.
DRAWER_CLOSED_LENIENT = 0.02  # m


def drawer_openings(frames: dict) -> dict:
    """How far each drawer is pulled out of the cabinet along its x axis (m), (T,) each."""
    cab = np.atleast_2d(frames["truth.cabinet.pose"])
    out = {}
    for name in ("upper_drawer", "lower_drawer"):
        d = np.atleast_2d(frames[signals.truth_pose(name)])
        yaw = np.array([planar_pose(p)[2] for p in cab])
        out[name] = np.cos(yaw) * (cab[:, 0] - d[:, 0]) + np.sin(yaw) * (cab[:, 1] - d[:, 1])
    return out


def latched_s(opening: np.ndarray, t: np.ndarray, closed: float = DRAWER_CLOSED) -> float:
    """How long a drawer has stayed within `closed` of its stop at the end of the recording
    (s; 0 when it is open at the end)."""
    out = np.flatnonzero(opening >= closed)
    if out.size == len(opening):
        return 0.0
    since = t[out[-1] + 1] if out.size else t[0]
    return float(t[-1] - since)


def _first_below(opening: np.ndarray, threshold: float):
    below = np.flatnonzero(opening < threshold)
    return int(below[0]) if below.size else None


def _closed_in_order(up, low, threshold: float, final_ok) -> bool:
    t_up, t_low = _first_below(up, threshold), _first_below(low, threshold)
    return bool(final_ok and t_up is not None and (t_low is None or t_up <= t_low))


def drawer_outcome(frames: dict) -> dict:
    """Dishwasher: success when both drawers end latched (within DRAWER_CLOSED of their stop
    for DRAWER_DWELL_S), the upper one closed first; `success_lenient` is the earlier
    reading (both under 2 cm at the end)."""
    o = drawer_openings(frames)
    t = np.ravel(frames["timestamp"]).astype(float)
    up, low = o["upper_drawer"], o["lower_drawer"]
    held = {n: latched_s(v, t) for n, v in o.items()}
    latched = all(h >= DRAWER_DWELL_S - 1e-9 for h in held.values())
    lenient = up[-1] < DRAWER_CLOSED_LENIENT and low[-1] < DRAWER_CLOSED_LENIENT
    return {"success": _closed_in_order(up, low, DRAWER_CLOSED, latched),
            "success_lenient": _closed_in_order(up, low, DRAWER_CLOSED_LENIENT, lenient),
            "upper_open_m": float(up[-1]), "lower_open_m": float(low[-1]),
            "upper_latched_s": round(held["upper_drawer"], 2), "lower_latched_s": round(held["lower_drawer"], 2),
            "upper_reopened_m": reopened(up), "lower_reopened_m": reopened(low)}


def drawer_timeline(frames: dict) -> dict:
    """When things happened to the drawers (s, None when they did not): each drawer's first
    close; for the upper one a reopening after it (the disturbance trial's pull) — when the
    opening last left "closed" before its peak, the peak, and the re-close after it — and at
    that reopening each hand's distance in front of the upper drawer's front face, along
    the drawer's axis (m, from the hand frame's origin; a hand still at the drawer reads
    near 0). With each drawer's opening at 1 Hz (m), for the trial records."""
    o = drawer_openings(frames)
    t = np.ravel(frames["timestamp"])
    at = lambda i: None if i is None else round(float(t[i]), 2)  # noqa: E731
    first_closed = {n: (int(np.argmax(v < DRAWER_CLOSED)) if np.any(v < DRAWER_CLOSED) else None)
                    for n, v in o.items()}
    up, c0 = o["upper_drawer"], first_closed["upper_drawer"]
    start = peak = reclosed = None
    if c0 is not None and reopened(up) >= DRAWER_CLOSED:
        peak = c0 + int(np.argmax(up[c0:]))
        start = c0 + int(np.flatnonzero(up[c0:peak + 1] < DRAWER_CLOSED)[-1])
        after = np.flatnonzero(up[peak:] < DRAWER_CLOSED)
        reclosed = peak + int(after[0]) if after.size else None
    out = {"upper_closed_s": at(c0), "lower_closed_s": at(first_closed["lower_drawer"]),
           "upper_reopen_start_s": at(start), "upper_reopen_peak_s": at(peak),
           "upper_reclosed_s": at(reclosed)}
    if start is not None:
        cab, drawer = (np.atleast_2d(frames[k])[start] for k in ("truth.cabinet.pose", "truth.upper_drawer.pose"))
        yaw = planar_pose(cab)[2]
        axis = np.array([np.cos(yaw), np.sin(yaw)])  # into the cabinet
        for hand in ("left_hand", "right_hand"):
            p = np.atleast_2d(frames[signals.truth_pose(hand)])[start, :2]
            out[f"{hand}_gap_at_reopen_m"] = round(float(-(p - drawer[:2]) @ axis), 3)
    per_second = np.minimum(np.searchsorted(t, np.arange(0.0, t[-1] + 1e-9, 1.0)), len(t) - 1)
    out |= {f"{n}_open_trace_m": [round(float(v[k]), 3) for k in per_second] for n, v in o.items()}
    return out


def reopened(opening: np.ndarray) -> float:
    """How far a drawer came open again after it was first closed (m; 0 if it never closed):
    what the disturbance trial's pull did, or a push that bounced."""
    closed = np.flatnonzero(opening < DRAWER_CLOSED)
    return float(max(0.0, np.max(opening[closed[0]:]))) if closed.size else 0.0


# m: the left hand's command beyond this x (world) pushes out of its unsupported reach; the
# demonstrations put the right hand on the table first (systems/demonstrator_tbox.py)
FAR_REACH_X = 0.58


def support_use(frames: dict) -> dict:
    """How the right hand's support served the left hand's far pushes (paper §IV-C: in shared
    autonomy the policy adds the support to enable the operator's distant reach): the time the
    left hand's command was beyond FAR_REACH_X, the share of it with the support on (None when
    never), the time with the support on, and how often it was put on."""
    t = np.ravel(frames["timestamp"])
    dt = np.diff(t, append=t[-1])
    far = np.atleast_2d(frames["left_hand.pose_command"])[:, 0] > FAR_REACH_X
    on = np.ravel(np.atleast_2d(frames["right_hand.contact_state"])[:, 0]) >= 0.5
    far_s = float(dt[far].sum())
    return {"left_far_s": round(far_s, 2),
            "support_while_far": round(float(dt[far & on].sum()) / far_s, 3) if far_s > 0 else None,
            "support_on_s": round(float(dt[on].sum()), 2),
            "supports_placed": int(np.count_nonzero(on[1:] & ~on[:-1]) + on[:1].sum())}


BOX_HEIGHT = 0.10  # m, both boxes (models/scenes/{t,u}box.sdf); their body frame is on the bottom face
BOX_TOP_MARGIN = 0.015  # m above the top face that still counts as touching it


# The left hand's collision box in its tool frame (models/talos/talos.sdf, left_hand_box):
# centre offset and half extents (m).
LEFT_HAND_BOX_CENTRE = np.array([0.0, 0.0, 0.03])
LEFT_HAND_BOX_HALF = np.array([0.035, 0.045, 0.06])


def quat_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotation matrices of (T, 4) unit quaternions wxyz."""
    w, x, y, z = np.atleast_2d(q_wxyz).T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)


def effector_lowest_points(frames: dict) -> dict:
    """Each hand's lowest point in the world over a recording, (T, 3) each, from the true hand
    poses: the right ball's bottom; the left hand box's centre, lowered to its lowest corner."""
    right = np.atleast_2d(frames["truth.right_hand.pose"])[:, :3] - [0.0, 0.0, BALL_RADIUS]
    left_pose = np.atleast_2d(frames["truth.left_hand.pose"])
    R = quat_to_matrix(left_pose[:, 3:7])
    centre = left_pose[:, :3] + R @ LEFT_HAND_BOX_CENTRE
    centre[:, 2] -= np.abs(R[:, 2, :]) @ LEFT_HAND_BOX_HALF
    return {"left_hand": centre, "right_hand": right}


def box_top_touch_index(shape: str, box_poses: np.ndarray, effector_points: dict) -> int | None:
    """First sample at which an effector's lowest point lies over the box's outline and no
    higher than BOX_TOP_MARGIN above its top face: the robot touching the top of the box, the
    paper's stopping rule for T-box trials (§IV-B). `effector_points` maps an effector to its
    (T, 3) lowest points in the world. None when it never happens."""
    boxes = np.atleast_2d(box_poses)
    w, qx, qy, qz = boxes[:, 3:7].T  # yaw as planar_pose computes it, for every sample at once
    yaw = np.arctan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    xyyaw = np.c_[boxes[:, 0], boxes[:, 1], yaw]
    c, s = np.cos(yaw), np.sin(yaw)
    top = boxes[:, 2] + BOX_HEIGHT
    touch = np.zeros(len(boxes), bool)
    for pts in effector_points.values():
        pts = np.atleast_2d(pts)
        dx, dy = pts[:, 0] - xyyaw[:, 0], pts[:, 1] - xyyaw[:, 1]
        bx, by = c * dx + s * dy, -s * dx + c * dy  # the point in the box's frame
        over = np.zeros(len(boxes), bool)
        for cx, cy, sx, sy in BOX_RECTANGLES[shape]:
            over |= (np.abs(bx - cx) <= sx / 2) & (np.abs(by - cy) <= sy / 2)
        touch |= over & (pts[:, 2] <= top + BOX_TOP_MARGIN) & (pts[:, 2] > top - BOX_HEIGHT / 2)
    return int(np.argmax(touch)) if touch.any() else None


def fell_recorded(frames: dict) -> bool:
    """`fell` on a recording's estimated robot state ([quaternion wxyz, position, …])."""
    state = np.atleast_2d(frames["robot.state"])
    return fell(state[:, 4:7], state[:, 0:4])


def contact_held_s(frames: dict, effector: str = "right_hand") -> float:
    """How long the effector's contact has been on without a break at the end of the
    recording (s); 0 when it is off at the end."""
    on = np.ravel(np.atleast_2d(frames[signals.contact_state(effector)])[:, 0]) >= 0.5
    t = np.ravel(frames["timestamp"])
    if not on.size or not on[-1]:
        return 0.0
    off = np.flatnonzero(~on)
    return float(t[-1] - t[off[-1] + 1 if off.size else 0])


def drawers_closed(frames: dict) -> bool:
    """Both drawers latched for the dwell: the dishwasher trial's outcome is decided."""
    t = np.ravel(frames["timestamp"]).astype(float)
    return all(latched_s(v, t) >= DRAWER_DWELL_S - 1e-9 for v in drawer_openings(frames).values())



def threshold_accuracy(x_fit, y_fit, x_test, y_test) -> float:
    """Held-out accuracy of the best single threshold on x (either direction) at predicting
    the binary y: fitted on (x_fit, y_fit), scored on (x_test, y_test). 0.5 when x says
    nothing of y, 1 when y is a threshold function of x."""
    x_fit, x_test = np.asarray(x_fit, float), np.asarray(x_test, float)
    y_fit, y_test = np.asarray(y_fit) == 1, np.asarray(y_test) == 1
    best, rule = -1.0, (-np.inf, True)
    for cut in np.concatenate([[-np.inf], np.sort(x_fit)]):
        acc = float(np.mean((x_fit > cut) == y_fit))
        for above, a in ((True, acc), (False, 1.0 - acc)):
            if a > best:
                best, rule = a, (cut, above)
    cut, above = rule
    return float(np.mean((x_test > cut) == y_test)) if above else float(np.mean((x_test <= cut) == y_test))
