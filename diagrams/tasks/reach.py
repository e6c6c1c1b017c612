"""The reach task (paper §IV-A): put the right ball hand on one of two platforms and lean on it.

Success: the contact is enabled and the ball rests within 8 cm of a platform's top centre
(common/metrics.reach_outcome). The demonstrator picks the platform at random from its own
stream, whatever the scene (bimodal data, paper §IV-A).
"""
from __future__ import annotations

import numpy as np

from common import metrics, trials
from diagrams.tasks import Task
from diagrams.tasks._operator import connect_operator
from systems.demonstrator_reach import ReachDemonstrator, draw_plan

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
    out = metrics.reach_outcome(frames)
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


TASKS = (Task(
    name="reach",
    truth_frames={"left_platform": "reach_platforms::left_top",
                  "right_platform": "reach_platforms::right_top"},
    figures=_figures, outcome=metrics.reach_outcome, decided=_decided,
    demonstrator=_demonstrator, demonstrator_plan=draw_plan, demonstrator_figures=_demonstrator_figures,
    summary=_summary,
    trial_horizon_s=20.0,  # paper §IV-A: otherwise the trial ends when the contact is held 2 s
    trial_summary=trials.reach_summary, plot=trials.plot_reach),)
