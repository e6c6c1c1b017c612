"""The T-box and U-box tasks (paper §IV-B): push a box onto its fixed target outline.

Success: the best normalised overlap distance of the trial is below 0.3
(common/push_outcome). The target is welded in the scenario: the demonstrator knows
it as the operator does; the box it sees through its tag.
"""
from __future__ import annotations

import typing

import numpy as np
from pydrake.math import RigidTransform

from pathlib import Path

from common import metrics, signals
from common.metrics import quat_to_matrix
from common.trials import quartiles, round_or_none, wilson_interval
from common.errors import UserError
from diagrams.tasks import Task
from diagrams.tasks._operator import connect_operator
from systems.demonstrator_tbox import PushDemonstrator, draw_plan
from systems.push_model import (BOX_RECTANGLES, FAR_REACH_X, TWO_HAND_X, best_overlap_distance, overlap_distance,
                                seen_distance, wrap)
from systems.robot_model import BALL_RADIUS


def welded_pose(scenario, scoped_frame: str) -> RigidTransform:
    """World pose of a frame welded (through a chain of welds) in the scenario's directives."""
    welds = {d.add_weld.child: d.add_weld for d in scenario.directives if d.add_weld}
    X, child = RigidTransform(), scoped_frame
    while child in welds:
        weld = welds[child]
        X_PC = weld.X_PC.GetDeterministicValue() if weld.X_PC else RigidTransform()
        X, child = X_PC @ X, weld.parent
    if child != "world":
        raise UserError(f"{scoped_frame}: not welded to the world in the scenario")
    return X


def _push_task(shape: str, policy_of: str | None = None) -> Task:
    def demonstrator(scenario, stream, hands=signals.HANDS):
        X = welded_pose(scenario, f"{shape}_target::target")
        target = np.r_[X.translation()[:2], X.rotation().ToRollPitchYaw().yaw_angle()]

        def make(builder, parts, integrator):
            tid = scenario.tags[0].id
            demo = builder.AddNamedSystem("demonstrator", PushDemonstrator(
                tag_id=tid, rng=np.random.default_rng(stream), target_xy_yaw=target, shape=shape,
                timeout=scenario.simulation_duration - 1.0, hands=hands))
            connect_operator(builder, parts, integrator, demo, tags=[tid])
            return demo
        return make

    def figures(frames) -> dict:
        best = best_overlap_distance(shape, frames["truth.box.pose"], frames["truth.target.pose"][0])
        return {"overlap_distance_best": round(float(best[-1]), 4),
                "success": bool(best[-1] < PUSH_SUCCESS_DISTANCE)}

    def decided(frames) -> bool:
        """A fall, or the robot touching the top of the box (the paper's stopping rule)."""
        return metrics.fell_recorded(frames) or box_top_touch_index(
            shape, frames["truth.box.pose"], effector_lowest_points(frames)) is not None

    def trial_record(frames) -> dict:
        """The figures in both readings, when the trial first succeeded, how the support served
        the far pushes, and the best and the actual distance at 1 Hz (the paper's T-box
        figure). `success` is the best distance so far below 0.3 within the trial; the paper's
        reading, `success_final`, is the distance at its end (300 s) below 0.3, for a trial
        that the stopping rule did not end (a fall, the box's top touched); the box's final
        error and, for a miss on that reading, its cause (`final_error`, MISS_CAUSES)."""
        boxes, target = frames["truth.box.pose"], frames["truth.target.pose"][0]
        best = best_overlap_distance(shape, boxes, target)
        t = np.ravel(frames["timestamp"])
        won = np.flatnonzero(best < PUSH_SUCCESS_DISTANCE)
        per_second = np.minimum(np.searchsorted(t, np.arange(0.0, t[-1] + 1e-9, 1.0)), len(t) - 1)
        actual = [overlap_distance(shape, boxes[k], target) for k in per_second]
        touch = box_top_touch_index(shape, boxes, effector_lowest_points(frames))
        final = overlap_distance(shape, boxes[-1], target)
        fell = metrics.fell_recorded(frames)
        stopped = touch is not None or fell
        error = final_error(shape, boxes[-1], target)
        miss = ("fell" if fell else "box_top" if touch is not None
                else error["dominant"] if final >= PUSH_SUCCESS_DISTANCE else None)
        pushes = pushes_by_hand(shape, frames) if PUSH_SIGNALS <= set(frames) else {}
        return figures(frames) | support_use(frames) | pushes | {
            "success_time_s": round(float(t[won[0]]), 2) if won.size else None,
            "box_top_touched": touch is not None,
            "box_top_touched_s": round(float(t[touch]), 2) if touch is not None else None,
            "final_distance": round(float(final), 4),
            "success_final": bool(not stopped and final < PUSH_SUCCESS_DISTANCE),
            "final_error": error["error"],
            "final_miss": miss,
            "overlap_best_trace": [round(float(best[k]), 4) for k in per_second],
            "overlap_trace": [round(float(d), 4) for d in actual]}

    def summary(outcomes) -> dict:
        return {"best_distance_median": round(float(np.median([r["best_distance"] for r in outcomes])), 3),
                **far_reach_summary(outcomes)}

    return Task(
        name=shape,
        truth_frames={"box": f"{shape}::{shape}", "target": f"{shape}_target::target"},
        figures=figures, outcome=lambda frames: push_outcome(frames, shape),
        decided=decided, demonstrator=demonstrator, summary=summary,
        shared_operator=lambda scenario, stream: demonstrator(scenario, stream, hands=signals.OPERATOR_HANDS),
        demonstrator_plan=draw_plan,
        trial_horizon_s=300.0, trial_record=trial_record,  # paper §IV-B: 300 s trials
        trial_summary=push_summary,
        plot=lambda evals, path: plot_push(evals, path, horizon=300.0), policy_of=policy_of)


# the U-box carries the T-box's tag and runs the T-box's policy, which never saw it (§IV-C)


PUSH_SUCCESS_DISTANCE = 0.3


def push_outcome(frames: dict, shape: str) -> dict:
    """T/U-box: success when the best overlap distance of the episode is below 0.3 (paper §IV-B)."""
    boxes = np.atleast_2d(frames["truth.box.pose"])
    target = np.atleast_2d(frames["truth.target.pose"])[-1]
    best = float(best_overlap_distance(shape, boxes, target, stride=1 if len(boxes) < 10 else 10)[-1])
    # the support's use where the hands' signals are recorded (a log of the box alone scores too)
    use = support_use(frames) if SUPPORT_SIGNALS <= set(frames) else {}
    return {"success": bool(best < PUSH_SUCCESS_DISTANCE), "best_distance": best,
            "final_distance": overlap_distance(shape, boxes[-1], target),
            **{k: v for k, v in use.items() if k.startswith("far_reaches")}}


# Why a trial missed on the paper's reading (`final_miss`): the stopping rule's two causes,
# else the part of the box's final error that alone leaves it farthest from the target. The
# hands push only away from the robot (+x), and the far sides lie beyond their reach, so a box
# *beyond* the target in x stays there; *short* of it in x, *aside* in y and *turned* can be
# pushed on.
MISS_CAUSES = ("beyond", "short", "aside", "turned", "fell", "box_top")


def final_error(shape: str, box_pose7: np.ndarray, target_pose7: np.ndarray) -> dict:
    """The box's final error against the target, [x (m), y (m), yaw (deg)] in the world (x away
    from the robot), and its dominant part (one of MISS_CAUSES[:4]): the part that, applied to
    the target alone, gives the largest overlap distance."""
    (bx, by, byaw), (tx, ty, tyaw) = metrics.planar_pose(box_pose7), metrics.planar_pose(target_pose7)
    dx, dy, dyaw = bx - tx, by - ty, wrap(byaw - tyaw)
    target = np.array([tx, ty, tyaw])
    alone = {"beyond" if dx > 0 else "short": seen_distance(shape, target + [dx, 0.0, 0.0], target),
             "aside": seen_distance(shape, target + [0.0, dy, 0.0], target),
             "turned": seen_distance(shape, target + [0.0, 0.0, dyaw], target)}
    return {"error": [round(float(dx), 4), round(float(dy), 4), round(float(np.degrees(dyaw)), 2)],
            "dominant": max(alone, key=alone.get)}


def miss_causes(records: typing.Sequence[dict]) -> dict:
    """The trials that missed on the paper's reading, counted by `final_miss`, over the records
    that carry it (`recorded`; earlier records do not)."""
    counted = [r for r in records if "final_miss" in r]
    if not counted:
        return {}
    misses = [r["final_miss"] for r in counted if r["final_miss"] is not None]
    return {"recorded": len(counted), "misses": len(misses), **{c: misses.count(c) for c in MISS_CAUSES}}


PUSH_FORCE = 2.0  # N: a hand's measured force above this, off the support, is a hand on the box
PUSH_WINDOW_S = 0.1  # s: the box's distance is read this often, and each change set against who pushed
PUSHERS = ("left_hand", "right_hand", "both", "neither")
PUSH_SIGNALS = {"timestamp", signals.truth_pose("box"), signals.truth_pose("target"), signals.wrench_measured("left_hand"),
                signals.wrench_measured("right_hand"), signals.contact_state("right_hand")}


def pushes_by_hand(shape: str, frames: dict) -> dict:
    """Which hand's pushes brought the box nearer the target and which took it farther: the
    overlap distance read every PUSH_WINDOW_S, each change put to the hands pushing in that
    window (a measured force above PUSH_FORCE; the right hand's not while its support is on).
    In shared autonomy the left hand is the operator's and the right the policy's, so this
    tells whose pushes undid whose. `distance_change_by_hand`: pusher -> [lowered, raised],
    both ≥ 0, summed over the trial; `left_target_by`: the pusher of each window in which the
    box went from within PUSH_SUCCESS_DISTANCE of the target to beyond it."""
    t = np.ravel(frames["timestamp"])
    k = np.unique(np.searchsorted(t, np.arange(0.0, t[-1] + 1e-9, PUSH_WINDOW_S)).clip(0, len(t) - 1))
    boxes, target = np.atleast_2d(frames["truth.box.pose"]), frames["truth.target.pose"][0]
    d, read = np.empty(len(k)), None
    for j, i in enumerate(k):   # the box rests most of a trial: read again once it moved from the last read
        if read is None or np.abs(boxes[i] - boxes[read]).max() > 1e-5:
            d[j], read = overlap_distance(shape, boxes[i], target), i
        else:
            d[j] = d[j - 1]
    force = {h: np.linalg.norm(np.atleast_2d(frames[signals.wrench_measured(h)])[:, 3:], axis=1) > PUSH_FORCE
             for h in signals.HANDS}
    force["right_hand"] &= ~metrics.support_on(frames)
    change = {p: [0.0, 0.0] for p in PUSHERS}
    left_by = []
    for a, b, da, db in zip(k[:-1], k[1:], d[:-1], d[1:]):
        left, right = force["left_hand"][a:b].any(), force["right_hand"][a:b].any()
        who = "both" if left and right else "left_hand" if left else "right_hand" if right else "neither"
        change[who][0 if db < da else 1] += abs(db - da)
        if da < PUSH_SUCCESS_DISTANCE <= db:
            left_by.append(who)
    return {"distance_change_by_hand": {p: [round(float(lo), 4), round(float(hi), 4)] for p, (lo, hi) in change.items()},
            "left_target_by": left_by}


def pushes_summary(records: typing.Sequence[dict]) -> dict:
    """`pushes_by_hand` summed over the records that carry it (`recorded`): the distance each
    pusher lowered and raised, and how often each took the box from within 0.3 to beyond."""
    counted = [r for r in records if r.get("distance_change_by_hand") is not None]
    if not counted:
        return {}
    total = lambda p, j: round(sum(r["distance_change_by_hand"][p][j] for r in counted), 3)  # noqa: E731
    exits = [w for r in counted for w in r.get("left_target_by") or []]
    return {"recorded": len(counted), "lowered": {p: total(p, 0) for p in PUSHERS},
            "raised": {p: total(p, 1) for p in PUSHERS}, "left_target_by": {p: exits.count(p) for p in PUSHERS}}


SUPPORT_SIGNALS = {"timestamp", "left_hand.pose_command", "right_hand.contact_state"}


def support_use(frames: dict) -> dict:
    """How the right hand's support served the left hand's far pushes (paper §IV-C: in shared
    autonomy the policy adds the support to enable the operator's distant reach): the time the
    left hand's command was beyond FAR_REACH_X, the share of it with the support on (None when
    never), the time with the support on, how often it was put on, and the far reaches
    (`far_reach_peaks`) made with the support on: all of them, and those the left hand made
    alone (the right hand's command not beyond TWO_HAND_X), the ones the demonstrations
    always support."""
    t = np.ravel(frames["timestamp"])
    dt = np.diff(t, append=t[-1])
    left_x = np.atleast_2d(frames["left_hand.pose_command"])[:, 0]
    on = metrics.support_on(frames)
    far_s, share, on_s = metrics.support_during(t, left_x > FAR_REACH_X, on)
    peaks = far_reach_peaks(left_x, dt)
    right_x = np.atleast_2d(frames["right_hand.pose_command"])[:, 0] if "right_hand.pose_command" in frames else None
    alone = None if right_x is None else [k for k in peaks if right_x[k] <= TWO_HAND_X]
    return {"left_far_s": far_s,
            "far_reaches": len(peaks), "far_reaches_supported": int(on[peaks].sum()),
            **({} if alone is None else {"far_reaches_alone": len(alone),
                                         "far_reaches_alone_supported": int(on[alone].sum())}),
            "support_while_far": share,
            "support_on_s": on_s,
            "supports_placed": int(np.count_nonzero(on[1:] & ~on[:-1]) + on[:1].sum())}


FAR_REACH_MIN_S = 0.2  # s: a shorter excursion beyond FAR_REACH_X is the command's jitter, not a reach


def far_reach_peaks(left_x: np.ndarray, dt: np.ndarray) -> list[int]:
    """Where each far reach reaches farthest (sample indices): a far reach is a stretch of at
    least FAR_REACH_MIN_S with the left hand's command beyond FAR_REACH_X; it is made with the
    support on when the support is on at its farthest, the moment the unsupported robot could
    not hold."""
    far = left_x > FAR_REACH_X
    edges = np.flatnonzero(np.diff(np.r_[0, far.astype(np.int8), 0]))
    return [int(a + np.argmax(left_x[a:b])) for a, b in zip(edges[::2], edges[1::2])
            if dt[a:b].sum() >= FAR_REACH_MIN_S]


def far_reaches(left_x: np.ndarray, support_on: np.ndarray, dt: np.ndarray) -> tuple[int, int]:
    """(far reaches, those made with the support on), `far_reach_peaks`."""
    peaks = far_reach_peaks(left_x, dt)
    return len(peaks), int(np.asarray(support_on, bool)[peaks].sum())


BOX_HEIGHT = 0.10  # m, both boxes (models/scenes/{t,u}box.sdf); their body frame is on the bottom face


BOX_TOP_MARGIN = 0.015  # m above the top face that still counts as touching it


# The left hand's collision box in its tool frame (models/talos/talos.sdf, left_hand_box):
# centre offset and half extents (m).
LEFT_HAND_BOX_CENTRE = np.array([0.0, 0.0, 0.03])


LEFT_HAND_BOX_HALF = np.array([0.035, 0.045, 0.06])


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


def far_reach_summary(records: typing.Sequence[dict]) -> dict:
    """The far reaches of trials or demonstrations (`support_use`'s counts) summed, and the
    share made with the support on: all of them, and those the left hand made alone."""
    out = {}
    for kind in ("far_reaches", "far_reaches_alone"):
        counted = [r for r in records if r.get(kind) is not None]
        if counted:
            n, on = sum(r[kind] for r in counted), sum(r[f"{kind}_supported"] for r in counted)
            out |= {kind: n, f"{kind}_supported": on, f"{kind}_supported_fraction": round(on / n, 4) if n else None}
    return out


def support_time_shares(records: typing.Sequence[dict]) -> dict:
    """The share of the time with the right hand's support on while the left hand's command
    was beyond FAR_REACH_X, and while it was not, pooled over trials: a support that answers
    the far reaches is on far more in the first than in the second, where one that is simply
    on most of the time scores alike in both (and would pass a count of supported reaches)."""
    # support_while_far is None in a trial that never reached far: its far time is 0
    counted = [r for r in records if all(r.get(k) is not None for k in ("left_far_s", "support_on_s", "sim_time_s"))]
    if not counted:
        return {}
    far = sum(r["left_far_s"] for r in counted)
    on_far = sum(r["left_far_s"] * (r["support_while_far"] or 0.0) for r in counted)
    near = sum(r["sim_time_s"] - r["left_far_s"] for r in counted)
    on_near = sum(r["support_on_s"] for r in counted) - on_far
    return {"support_on_while_far_fraction": round(on_far / far, 4) if far > 0 else None,
            "support_on_while_near_fraction": round(max(0.0, on_near) / near, 4) if near > 0 else None}


def push_summary(ok: list[dict]) -> dict:
    """The T- and U-box's figures: the best overlap distance's quartiles, the paper's final
    reading of success beside the best-so-far one, box-top stops, the time to success."""
    med, q1, q3 = quartiles(r.get("overlap_distance_best") for r in ok)
    out = {"overlap_distance_median": round_or_none(med), "overlap_distance_q1": round_or_none(q1),
           "overlap_distance_q3": round_or_none(q3)}
    final = [r for r in ok if "success_final" in r]
    if final:   # the paper's reading: the distance at 300 s below 0.3
        wins_final = sum(bool(r["success_final"]) for r in final)
        lo_f, hi_f = wilson_interval(wins_final, len(final))
        out |= {"success_rate_final": round(wins_final / len(final), 4),
                "success_final_ci95": [round(lo_f, 4), round(hi_f, 4)],
                "box_top_stops": sum(bool(r.get("box_top_touched")) for r in ok)}
    out |= far_reach_summary(ok) | support_time_shares(ok)
    if misses := miss_causes(ok):
        out["misses"] = misses
    if pushes := pushes_summary(ok):
        out["pushes"] = pushes
    times = [r["success_time_s"] for r in ok if r.get("success_time_s") is not None]
    if times:
        out |= {"success_time_s_median": round_or_none(float(np.median(times)), 1),
                "success_time_s_iqr": round_or_none(float(np.subtract(*np.percentile(times, [75, 25]))), 1)}
    return out


def success_by_time(records: list[dict], horizon: float, step: float = 1.0):
    """(t, fraction of trials that have succeeded by t): the T-box figure's upper plot."""
    t = np.arange(0.0, horizon + 1e-9, step)
    times = np.array([r["success_time_s"] if r.get("success_time_s") is not None else np.inf
                      for r in records], float)
    frac = (times[None, :] <= t[:, None]).mean(axis=1) if len(records) else np.zeros_like(t)
    return t, frac


def best_distance_over_time(records: list[dict], horizon: float, step: float = 1.0,
                            key: str = "overlap_best_trace"):
    """(t, median, q1, q3) of each trial's best overlap distance so far (`key`
    "overlap_trace": the actual distance), a trial that ended early keeping its last value:
    the T-box figure's lower plot."""
    t = np.arange(0.0, horizon + 1e-9, step)
    rows = []
    for r in records:
        trace = r.get(key)  # 1 Hz samples from t = 0
        if trace:
            trace = np.asarray(trace, float)
            idx = np.minimum((t / step).astype(int), len(trace) - 1)
            rows.append(trace[idx])
    if not rows:
        nan = np.full_like(t, np.nan)
        return t, nan, nan, nan
    q1, med, q3 = np.percentile(np.stack(rows), [25, 50, 75], axis=0)
    return t, med, q1, q3


def plot_push(evals: dict[str, list[dict]], path: str | Path, *, horizon: float = 300.0) -> None:
    """Fraction of trials whose best distance has dipped below 0.3 by time t, the best overlap
    distance so far and the actual distance at t (median and quartiles), one line per
    evaluation; beside them, each evaluation's final success rate (the paper's reading) with
    its 95 % Wilson interval: the paper's T-box figure, distance over time beside the bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from common.trials import wilson_interval

    actual = any(r.get("overlap_trace") for recs in evals.values() for r in recs)
    bars = actual and any("success_final" in r for recs in evals.values() for r in recs)
    rows = 3 if actual else 2
    fig = plt.figure(figsize=(9.0 if bars else 6.5, 3 * rows))
    grid = fig.add_gridspec(rows, 2 if bars else 1, width_ratios=(4.0, 1.3) if bars else None)
    axes = [fig.add_subplot(grid[0, 0])]
    axes += [fig.add_subplot(grid[i, 0], sharex=axes[0]) for i in range(1, rows)]
    top, bottom = axes[0], axes[1]
    finals = {}
    for label, recs in evals.items():
        t, frac = success_by_time(recs, horizon)
        line, = top.plot(t, frac, label=label)
        for ax, key in ((bottom, "overlap_best_trace"),) + (((axes[2], "overlap_trace"),) if actual else ()):
            t, med, q1, q3 = best_distance_over_time(recs, horizon, key=key)
            final = [r for r in recs if r.get("error") is None and "success_final" in r]
            tag = label
            if key == "overlap_trace" and final:
                finals[label] = (sum(bool(r["success_final"]) for r in final), len(final), line.get_color())
                tag = f"{label}: final {finals[label][0]}/{finals[label][1]}"
            ax.plot(t, med, label=tag, color=line.get_color())
            ax.fill_between(t, q1, q3, color=line.get_color(), alpha=0.2)
    top.set_ylabel(f"best distance < {PUSH_SUCCESS_DISTANCE} by t")
    top.set_ylim(0, 1.02)
    if not actual:  # else the bottom panel's legend names the colours, clear of the curves
        top.legend(loc="upper left")
    bottom.set_ylabel("best overlap distance")
    if actual:
        axes[2].set_ylabel("overlap distance at t")
        axes[2].legend(loc="best", fontsize="small", title=f"distance < {PUSH_SUCCESS_DISTANCE} at {horizon:.0f} s",
                       title_fontsize="small")
    for ax in axes[1:]:
        ax.axhline(PUSH_SUCCESS_DISTANCE, color="tab:red", ls="--", lw=1)
    for ax in axes[:-1]:
        ax.tick_params(labelbottom=False)
    axes[-1].set_xlabel("time (s)")
    if bars:
        _final_success_bars(fig.add_subplot(grid[:, 1]), finals, horizon, wilson_interval)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _final_success_bars(ax, finals: dict, horizon: float, wilson_interval) -> None:
    """The paper's right panel: final success (distance < 0.3 at the horizon) per evaluation,
    with its 95 % Wilson interval and the count above it."""
    labels = list(finals)
    rates = [finals[k][0] / finals[k][1] for k in labels]
    cis = [wilson_interval(*finals[k][:2]) for k in labels]
    err = [[r - lo for r, (lo, _) in zip(rates, cis)], [hi - r for r, (_, hi) in zip(rates, cis)]]
    x = range(len(labels))
    ax.bar(x, rates, color=[finals[k][2] for k in labels], yerr=err, capsize=3)
    for i, (k, (_, hi)) in enumerate(zip(labels, cis)):
        ax.text(i, hi + 0.01, f"{finals[k][0]}/{finals[k][1]}", ha="center", va="bottom", fontsize="x-small")
    ax.set_xticks(list(x), labels, rotation=60, ha="right", fontsize="small")
    ax.set_ylim(0, 1.06)
    ax.set_ylabel(f"final success (distance < {PUSH_SUCCESS_DISTANCE} at {horizon:.0f} s)")
    ax.yaxis.set_label_position("right")
    ax.yaxis.tick_right()


TASKS = (_push_task("tbox"), _push_task("ubox", policy_of="tbox"))
