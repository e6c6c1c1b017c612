"""The reach task (paper §IV-A): put the right ball hand on one of two platforms and lean on it.

Success: the contact is enabled and the ball rests within 8 cm of a platform's top centre
(common/reach_outcome). The demonstrator picks the platform at random from its own
stream, whatever the scene (bimodal data, paper §IV-A).
"""
from __future__ import annotations

import numpy as np

from pathlib import Path

from common import metrics
from common.trials import median_interval, quartiles, round_or_none
from diagrams.tasks import Task
from diagrams.tasks._operator import connect_operator
from systems.demonstrator_reach import ReachDemonstrator, draw_plan
from systems.robot_model import BALL_RADIUS

# The trial is decided once the support has been held this long (s).
CONTACT_HOLD_S = 2.0


def _demonstrator(scenario, stream):
    def make(builder, parts, integrator):
        tid = scenario.tags[0].id
        demo = builder.AddNamedSystem("demonstrator", ReachDemonstrator(tag_id=tid, rng=np.random.default_rng(stream)))
        connect_operator(builder, parts, integrator, demo, tags=[tid], hands=["right_hand"])
        return demo
    return make


def _figures(frames) -> dict:
    out = reach_outcome(frames)
    return {"contact_enabled": out["contact_enabled"], "success": out["success"],
            "placement_error_m": round(out["placement_error_m"], 4), "platform": out["platform"],
            "along_platforms": round(out["along_platforms"], 4),
            "across_platforms_m": round(out["across_platforms_m"], 4)}


def _decided(frames) -> bool:
    return metrics.contact_held_s(frames, "right_hand") >= CONTACT_HOLD_S


def _demonstrator_figures(scene: dict, plan: dict) -> dict:
    """The platform choice against the scene (`bench demonstrator`): the right fraction below
    and above 0 of the platforms' first coordinate, and the held-out accuracy of the best
    single threshold on any scene coordinate (fitted on the first half of the seeds)."""
    right = plan["choice"]
    below = scene["reach_platforms[0]"] < 0
    half = len(right) // 2
    predictability = max(metrics.threshold_accuracy(x[:half], right[:half], x[half:], right[half:])
                         for x in scene.values())
    frac = lambda m: round(float(np.mean(right[m])), 4) if m.any() else None  # noqa: E731
    return {"right_fraction": round(float(np.mean(right)), 4),
            "right_given_offset_below_0": frac(below), "right_given_offset_above_0": frac(~below),
            "choice_predictability": round(predictability, 4),
            # the coupling of the earlier data: "right exactly when the offset is below 0"
            "agreement_with_offset_rule": round(float(np.mean((right == 1) == below)), 4)}


def _modes(outcomes) -> dict:
    """The platform mix overall and by quartile of the platforms' first coordinate (the old
    demonstrator's choice was a function of it: right exactly below 0)."""
    right = np.array([r["platform"] == 1 for r in outcomes])
    figs = {"mode_right_fraction": round(float(np.mean(right)), 3)}
    if all("reach_platforms" in r.get("scene", {}) for r in outcomes) and len(outcomes) >= 4:
        offset = np.array([r["scene"]["reach_platforms"][0] for r in outcomes])
        edges = np.quantile(offset, [0.25, 0.5, 0.75])
        quartile = np.searchsorted(edges, offset, side="right")
        figs["mode_right_fraction_by_offset_quartile"] = [
            round(float(np.mean(right[quartile == q])), 3) if np.any(quartile == q) else None for q in range(4)]
        figs["mode_offset_quartile_edges_m"] = [round(float(e), 4) for e in edges]
    return figs


def _summary(outcomes) -> dict:
    figs = {"left_fraction": round(float(np.mean([r["platform"] == 0 for r in outcomes])), 3)} | _modes(outcomes)
    errs = [r["placement_error_m"] for r in outcomes if r["success"]]
    if errs:
        q1, med, q3 = np.percentile(errs, [25, 50, 75])
        figs["placement_error_m_median_q1_q3"] = [round(float(v), 4) for v in (med, q1, q3)]
    return figs




def placement_error(contact_position: np.ndarray, targets: np.ndarray) -> tuple[float, int]:
    """Distance from a contact position to the closest target, and that target's index."""
    d = np.linalg.norm(np.atleast_2d(targets) - contact_position, axis=1)
    return float(d.min()), int(d.argmin())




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


def reach_summary(ok: list[dict]) -> dict:
    """The reach's figures: placement error over the trials that made contact (median,
    quartiles, the median's interval), how the failures failed, the platform choice."""
    made = [100.0 * r["placement_error_m"] for r in ok if r.get("contact_enabled")]
    med, q1, q3 = quartiles(made)
    lo, hi = median_interval(made)
    return {"contact_made": len(made),
            "placement_error_cm_median": round_or_none(med), "placement_error_cm_q1": round_or_none(q1),
            "placement_error_cm_q3": round_or_none(q3),
            "placement_error_cm_median_ci95": [round_or_none(lo), round_or_none(hi)],
            "failures": reach_failure_modes(ok)} | platform_choice(ok)


# A failed reach whose ball lies this far (as a fraction of the gap) or more from both
# platforms' centres along the line between them is "between" them: the two modes averaged.
# 0.25 of the 0.35 m gap is 8.75 cm, beyond the 8 cm of success.
BETWEEN_MARGIN = 0.25


def reach_failure_modes(records: list[dict]) -> dict:
    """How the failed reach trials failed: `between` the platforms (the modes averaged),
    `beside` one platform (imprecise), `no_contact` (no support made, or an error or a fall);
    `unknown`: records without the contact's place (older ones)."""
    modes = {"failures": 0, "between": 0, "beside": 0, "no_contact": 0, "unknown": 0}
    for r in records:
        if r.get("success"):
            continue
        modes["failures"] += 1
        if r.get("error") is not None or r.get("fell") or not r.get("contact_enabled"):
            modes["no_contact"] += 1
        elif r.get("along_platforms") is None:
            modes["unknown"] += 1
        elif BETWEEN_MARGIN < r["along_platforms"] < 1.0 - BETWEEN_MARGIN:
            modes["between"] += 1
        else:
            modes["beside"] += 1
    return modes


def platform_choice(records: list[dict]) -> dict:
    """The reach's platform choices against the scene: the right fraction, and how often the
    choice agrees with "right exactly when the platforms' first coordinate is below 0" (the
    earlier demonstrator's coupling; a policy that picks its platform independently of the
    scene agrees about half the time). Over the trials that made contact and record their
    scene."""
    rows = [(r["platform"], r["scene"]["reach_platforms"][0]) for r in records
            if r.get("contact_enabled") and r.get("platform") is not None
            and "reach_platforms" in (r.get("scene") or {})]
    if not rows:
        return {}
    right = np.array([p == 1 for p, _ in rows])
    below = np.array([x < 0 for _, x in rows])
    return {"right_fraction": round(float(right.mean()), 4),
            "offset_rule_agreement": round(float(np.mean(right == below)), 4),
            "choice_trials": len(rows)}


def plot_reach(evals: dict[str, list[dict]], path: str | Path) -> None:
    """Placement error over the trials that made contact, one box per evaluation, with the
    8 cm success threshold (the paper's reach figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(evals)
    data = [[100.0 * r["placement_error_m"] for r in evals[k]
             if r.get("error") is None and r.get("contact_enabled")] or [np.nan] for k in labels]
    fig, ax = plt.subplots(figsize=(1.4 * len(labels) + 2, 3.6))
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(labels) + 1), labels, rotation=20)
    ax.axhline(8.0, color="tab:red", ls="--", lw=1, label="success threshold (8 cm)")
    ax.set_ylabel("placement error (cm)")
    # above the axes: inside, it hid the outliers it sits on
    ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), frameon=False, fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


TASKS = (Task(
    name="reach",
    truth_frames={"left_platform": "reach_platforms::left_top",
                  "right_platform": "reach_platforms::right_top"},
    figures=_figures, outcome=reach_outcome, decided=_decided,
    demonstrator=_demonstrator, demonstrator_plan=draw_plan, demonstrator_figures=_demonstrator_figures,
    summary=_summary,
    trial_horizon_s=20.0,  # paper §IV-A: otherwise the trial ends when the contact is held 2 s
    trial_summary=reach_summary, plot=plot_reach),)
