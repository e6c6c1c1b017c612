"""The dishwasher task: close the upper drawer, then the lower one, with both hands.

Success: both drawers end latched, within 5 mm of their stop for 2 s, the upper one closed first
(common/metrics.drawer_outcome; the earlier 2 cm reading is recorded beside, as success_lenient).
"""
from __future__ import annotations

from common import metrics, trials
from diagrams.tasks import Task
from diagrams.tasks._operator import connect_operator
import numpy as np

from systems.demonstrator_dishwasher import DishwasherDemonstrator, draw_plan


def _demonstrator(scenario, stream):
    def make(builder, parts, integrator):
        demo = builder.AddNamedSystem("demonstrator", DishwasherDemonstrator(
            rng=np.random.default_rng(stream), timeout=scenario.simulation_duration - 1.0))
        connect_operator(builder, parts, integrator, demo, tags=[t.id for t in scenario.tags])
        return demo
    return make


TASKS = (Task(
    name="dishwasher",
    truth_frames={"cabinet": "dishwasher::cabinet", "upper_drawer": "dishwasher::upper_drawer",
                  "lower_drawer": "dishwasher::lower_drawer"},
    figures=metrics.drawer_outcome, outcome=metrics.drawer_outcome, decided=metrics.drawers_closed,
    demonstrator=_demonstrator, demonstrator_plan=draw_plan, trial_horizon_s=120.0,
    trial_summary=trials.drawer_summary,
    # the outcome with its timeline: when each drawer closed, and what a pull did and when
    trial_record=lambda frames: metrics.drawer_outcome(frames) | metrics.drawer_timeline(frames)),)
