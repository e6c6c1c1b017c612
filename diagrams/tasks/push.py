"""The T-box and U-box tasks (paper §IV-B): push a box onto its fixed target outline.

Success: the best normalised overlap distance of the trial is below 0.3
(common/metrics.push_outcome). The target is welded in the scenario: the demonstrator knows
it as the operator does; the box it sees through its tag.
"""
from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform

from common import metrics, trials
from common.errors import UserError
from diagrams.tasks import Task
from diagrams.tasks._operator import connect_operator
from systems.demonstrator_tbox import PushDemonstrator, draw_plan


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
    def demonstrator(scenario, stream, hands=("left_hand", "right_hand")):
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
        best = metrics.best_overlap_distance(shape, frames["truth.box.pose"], frames["truth.target.pose"][0])
        return {"overlap_distance_best": round(float(best[-1]), 4),
                "success": bool(best[-1] < metrics.PUSH_SUCCESS_DISTANCE)}

    def decided(frames) -> bool:
        """A fall, or the robot touching the top of the box (the paper's stopping rule)."""
        return metrics.fell_recorded(frames) or metrics.box_top_touch_index(
            shape, frames["truth.box.pose"], metrics.effector_lowest_points(frames)) is not None

    def trial_record(frames) -> dict:
        """The figures in both readings, when the trial first succeeded, how the support served
        the far pushes, and the best and the actual distance at 1 Hz (the paper's T-box
        figure). `success` is the best distance so far below 0.3 within the trial; the paper's
        reading, `success_final`, is the distance at its end (300 s) below 0.3, for a trial
        that the stopping rule did not end (a fall, the box's top touched)."""
        boxes, target = frames["truth.box.pose"], frames["truth.target.pose"][0]
        best = metrics.best_overlap_distance(shape, boxes, target)
        t = np.ravel(frames["timestamp"])
        won = np.flatnonzero(best < metrics.PUSH_SUCCESS_DISTANCE)
        per_second = np.minimum(np.searchsorted(t, np.arange(0.0, t[-1] + 1e-9, 1.0)), len(t) - 1)
        actual = [metrics.overlap_distance(shape, boxes[k], target) for k in per_second]
        touch = metrics.box_top_touch_index(shape, boxes, metrics.effector_lowest_points(frames))
        final = metrics.overlap_distance(shape, boxes[-1], target)
        stopped = touch is not None or metrics.fell_recorded(frames)
        return figures(frames) | metrics.support_use(frames) | {
            "success_time_s": round(float(t[won[0]]), 2) if won.size else None,
            "box_top_touched": touch is not None,
            "box_top_touched_s": round(float(t[touch]), 2) if touch is not None else None,
            "final_distance": round(float(final), 4),
            "success_final": bool(not stopped and final < metrics.PUSH_SUCCESS_DISTANCE),
            "overlap_best_trace": [round(float(best[k]), 4) for k in per_second],
            "overlap_trace": [round(float(d), 4) for d in actual]}

    def summary(outcomes) -> dict:
        return {"best_distance_median": round(float(np.median([r["best_distance"] for r in outcomes])), 3)}

    return Task(
        name=shape,
        truth_frames={"box": f"{shape}::{shape}", "target": f"{shape}_target::target"},
        figures=figures, outcome=lambda frames: metrics.push_outcome(frames, shape),
        decided=decided, demonstrator=demonstrator, summary=summary,
        shared_operator=lambda scenario, stream: demonstrator(scenario, stream, hands=("left_hand",)),
        demonstrator_plan=draw_plan,
        trial_horizon_s=300.0, trial_record=trial_record,  # paper §IV-B: 300 s trials
        trial_summary=trials.push_summary,
        plot=lambda evals, path: trials.plot_push(evals, path, horizon=300.0), policy_of=policy_of)


# the U-box carries the T-box's tag and runs the T-box's policy, which never saw it (§IV-C)
TASKS = (_push_task("tbox"), _push_task("ubox", policy_of="tbox"))
