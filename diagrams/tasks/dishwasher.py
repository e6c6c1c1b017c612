"""The dishwasher task: close the upper drawer, then the lower one, with both hands.

Success: both drawers end latched, within 5 mm of their stop for 2 s, the upper one closed first
(common/drawer_outcome; the earlier 2 cm reading is recorded beside, as success_lenient).
"""
from __future__ import annotations

from common import metrics, signals
from common.trials import wilson_interval
from diagrams.tasks import Task
from diagrams.tasks._operator import connect_operator
import numpy as np

from systems.demonstrator_dishwasher import DRAWER_CLOSED, DishwasherDemonstrator, draw_plan


def _demonstrator(scenario, stream):
    def make(builder, parts, integrator):
        demo = builder.AddNamedSystem("demonstrator", DishwasherDemonstrator(
            rng=np.random.default_rng(stream), timeout=scenario.simulation_duration - 1.0))
        connect_operator(builder, parts, integrator, demo, tags=[t.id for t in scenario.tags])
        return demo
    return make




# A drawer is closed when it is latched: DRAWER_CLOSED, with the drawer's model
# (systems/demonstrator_dishwasher.py), held for DRAWER_DWELL_S.


DRAWER_DWELL_S = 2.0   # s latched before the drawer counts as closed


# The earlier, lenient reading (open less than 2 cm once), reported beside as such.
DRAWER_CLOSED_LENIENT = 0.02  # m


def drawer_openings(frames: dict) -> dict:
    """How far each drawer is pulled out of the cabinet along its x axis (m), (T,) each."""
    cab = np.atleast_2d(frames["truth.cabinet.pose"])
    out = {}
    for name in ("upper_drawer", "lower_drawer"):
        d = np.atleast_2d(frames[signals.truth_pose(name)])
        yaw = np.array([metrics.planar_pose(p)[2] for p in cab])
        out[name] = np.cos(yaw) * (cab[:, 0] - d[:, 0]) + np.sin(yaw) * (cab[:, 1] - d[:, 1])
    return out


def latched_s(opening: np.ndarray, t: np.ndarray, closed: float = DRAWER_CLOSED) -> float:
    """How long a drawer has stayed within `closed` of its stop at the end of the recording
    (s; 0 when it is open at the end)."""
    out = np.flatnonzero(opening >= closed)
    if out.size and out[-1] == len(opening) - 1:  # open at the end (never closed, or reopened)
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
        yaw = metrics.planar_pose(cab)[2]
        axis = np.array([np.cos(yaw), np.sin(yaw)])  # into the cabinet
        for hand in signals.HANDS:
            p = np.atleast_2d(frames[signals.truth_pose(hand)])[start, :2]
            out[f"{hand}_gap_at_reopen_m"] = round(float(-(p - drawer[:2]) @ axis), 3)
    per_second = np.minimum(np.searchsorted(t, np.arange(0.0, t[-1] + 1e-9, 1.0)), len(t) - 1)
    out |= {f"{n}_open_trace_m": [round(float(v[k]), 3) for k in per_second] for n, v in o.items()}
    return out


# m: the left hand's command below this height reaches down to the lower drawer (its front at
# 0.40 m, the upper one's at 0.64 m, models/scenes/dishwasher.sdf): the reach that the paper's
# shared autonomy answers with the right hand's support on the cabinet's top (§IV-C)
LOW_REACH_Z = 0.52
LOW_REACH_SIGNALS = {"timestamp", signals.pose_command("left_hand"), signals.contact_state("right_hand")}


def support_under_low_reach(frames: dict) -> dict:
    """How the right hand's support served the left hand's reach down to the lower drawer: the
    time the left command was below LOW_REACH_Z, the share of it with the support on (None when
    it never reached down), the time with the support on, and when the support first went on."""
    t = np.ravel(frames["timestamp"])
    low = np.atleast_2d(frames[signals.pose_command("left_hand")])[:, 2] < LOW_REACH_Z
    on = metrics.support_on(frames)
    low_s, share, on_s = metrics.support_during(t, low, on)
    return {"left_low_s": low_s, "support_while_low": share, "support_on_s": on_s,
            "support_first_on_s": round(float(t[np.argmax(on)]), 2) if on.any() else None}


def reopened(opening: np.ndarray) -> float:
    """How far a drawer came open again after it was first closed (m; 0 if it never closed):
    what the disturbance trial's pull did, or a push that bounced."""
    closed = np.flatnonzero(opening < DRAWER_CLOSED)
    return float(max(0.0, np.max(opening[closed[0]:]))) if closed.size else 0.0


def drawers_closed(frames: dict) -> bool:
    """Both drawers latched for the dwell: the dishwasher trial's outcome is decided."""
    t = np.ravel(frames["timestamp"]).astype(float)
    return all(latched_s(v, t) >= DRAWER_DWELL_S - 1e-9 for v in drawer_openings(frames).values())


def drawer_summary(records: list[dict]) -> dict:
    """The dishwasher's figures: the lenient reading beside the latch rule, the final
    openings (median and largest, mm), the time both were first closed, and for a
    disturbance trial whether the pull came and the drawer was closed again."""
    out = {}
    if records and all("success_lenient" in r for r in records):
        out["success_rate_lenient"] = round(sum(bool(r["success_lenient"]) for r in records) / len(records), 4)
    finals = [max(r["upper_open_m"], r["lower_open_m"]) for r in records if "upper_open_m" in r]
    if finals:
        out |= {"final_opening_mm_median": round(1e3 * float(np.median(finals)), 1),
                "final_opening_mm_max": round(1e3 * float(np.max(finals)), 1)}
    both = [max(r["upper_closed_s"], r["lower_closed_s"]) for r in records
            if r.get("upper_closed_s") is not None and r.get("lower_closed_s") is not None]
    if both:
        out["both_closed_s_median"] = round(float(np.median(both)), 1)
    low = [r for r in records if r.get("left_low_s")]
    if low:   # pooled over the trials that reached down
        out["support_while_low"] = round(sum(r["left_low_s"] * r["support_while_low"] for r in low)
                                         / sum(r["left_low_s"] for r in low), 4)
    if any("pulls_started_s" in r for r in records):   # the scenario scripted a pull
        pulled = [r for r in records if r.get("pulls_started_s") and r["pulls_started_s"][0] is not None]
    else:   # records from before pulls_started_s: an undisturbed trial reads as "no pull came"
        pulled = [r for r in records if r.get("upper_reopen_peak_s") is not None]
    if any("pulls_started_s" in r for r in records) or any("left_hand_gap_at_reopen_m" in r for r in records):
        wins = sum(bool(r.get("success")) for r in pulled)
        lo, hi = wilson_interval(wins, len(pulled))
        out |= {"pull_came": len(pulled), "pull_never_came": len(records) - len(pulled),
                "reclosed_after_pull": wins, "reclosed_ci95": [round(lo, 4), round(hi, 4)]}
    return out


TASKS = (Task(
    name="dishwasher",
    truth_frames={"cabinet": "dishwasher::cabinet", "upper_drawer": "dishwasher::upper_drawer",
                  "lower_drawer": "dishwasher::lower_drawer"},
    figures=drawer_outcome, outcome=drawer_outcome, decided=drawers_closed,
    demonstrator=_demonstrator, demonstrator_plan=draw_plan, trial_horizon_s=120.0,
    trial_summary=drawer_summary,
    # the outcome with its timeline: when each drawer closed, and what a pull did and when
    # and how the support served the reach down (in shared autonomy, the policy's for the operator's)
    trial_record=lambda frames: drawer_outcome(frames) | drawer_timeline(frames)
    | (support_under_low_reach(frames) if LOW_REACH_SIGNALS <= set(frames) else {})),)
