"""The T-box and U-box tasks (paper §IV-B): push a box onto its fixed target outline.

Success: the best normalised overlap distance of the trial is below 0.3
(common/metrics.push_outcome). The target is welded in the scenario: the demonstrator knows
it as the operator does; the box it sees through its tag.
"""
from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform

from common import metrics
from common.errors import UserError
from diagrams.tasks import Task
from diagrams.tasks._operator import connect_operator
from systems.demonstrator_tbox import PushDemonstrator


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


def _push_task(shape: str) -> Task:
    def demonstrator(scenario, seed: int):
        X = welded_pose(scenario, f"{shape}_target::target")
        target = np.r_[X.translation()[:2], X.rotation().ToRollPitchYaw().yaw_angle()]

        def make(builder, parts, integrator):
            tid = scenario.tags[0].id
            demo = builder.AddNamedSystem("demonstrator", PushDemonstrator(
                tag_id=tid, seed=seed, target_xy_yaw=target, shape=shape,
                timeout=scenario.simulation_duration - 1.0))
            connect_operator(builder, parts, integrator, demo, tags=[tid])
            return demo
        return make

    def figures(frames) -> dict:
        best = metrics.best_overlap_distance(shape, frames["truth.box.pose"], frames["truth.target.pose"][0])
        return {"overlap_distance_best": round(float(best[-1]), 4),
                "success": bool(best[-1] < metrics.PUSH_SUCCESS_DISTANCE)}

    def summary(outcomes) -> dict:
        return {"best_distance_median": round(float(np.median([r["best_distance"] for r in outcomes])), 3)}

    return Task(
        name=shape,
        truth_frames={"box": f"{shape}::{shape}", "target": f"{shape}_target::target"},
        figures=figures, outcome=lambda frames: metrics.push_outcome(frames, shape),
        # A fall decides the trial; the box-top rule will come with the evaluation.
        decided=metrics.fell_recorded,
        demonstrator=demonstrator, summary=summary)


TASKS = (_push_task("tbox"), _push_task("ubox"))
