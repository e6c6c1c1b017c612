"""The T-box's stopping rule in closed loop (paper §IV-B: a collision with the top of the
box ends the trial): a hand driven down onto the box top ends the trial there, as
push.box_top_touch_index says, and a hand held above it does not."""
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from common import metrics
from diagrams.tasks import push
from diagrams.commanders import pose_commander
from diagrams.loop_builder import build_loop
from diagrams.scenario import load_scenario
from diagrams.tasks import get_task


def _drive(sim, loop, src, ctx, goal, *, speed=0.1, dt=0.05):
    """Moves the left hand's command to `goal` at `speed`; True as soon as the task's
    trial-end rule says the trial is decided."""
    root = sim.get_mutable_context()
    while True:
        p = src.pose(ctx, "left_hand")
        d = goal - p[:3]
        n = np.linalg.norm(d)
        if n < 1e-3:
            return False
        src.set_pose(ctx, "left_hand", np.r_[p[:3] + (d if n < speed * dt else d / n * speed * dt), p[3:]])
        sim.AdvanceTo(root.get_time() + dt)
        if get_task("tbox").decided(loop.recorder.frames(root)):
            return True


@pytest.mark.slow
def test_a_hand_lowered_onto_the_box_top_ends_the_trial_and_one_above_does_not():
    scenario = load_scenario(task="tbox")
    loop = build_loop(scenario, seed=0, add_commander=pose_commander())
    sim = Simulator(loop.diagram)
    sim.Initialize()
    root = sim.get_mutable_context()
    src = loop.commands.systems["source"]
    ctx = src.GetMyContextFromRoot(root)
    sim.AdvanceTo(0.5)
    box = loop.recorder.frames(root)["truth.box.pose"][-1]
    top = box[2] + push.BOX_HEIGHT
    # over the box's bar, 8 cm above its top: not a touch, the trial goes on
    assert not _drive(sim, loop, src, ctx, np.r_[box[0], box[1], top + 0.08])
    sim.AdvanceTo(root.get_time() + 1.0)
    frames = loop.recorder.frames(root)
    assert not get_task("tbox").decided(frames)
    assert push.effector_lowest_points(frames)["left_hand"][-1][2] > top + push.BOX_TOP_MARGIN
    # down onto it: the rule fires before the command has gone 5 cm into the box
    assert _drive(sim, loop, src, ctx, np.r_[box[0], box[1], top - 0.05])
    frames = loop.recorder.frames(root)
    k = push.box_top_touch_index("tbox", frames["truth.box.pose"], push.effector_lowest_points(frames))
    assert k is not None and k >= len(frames["timestamp"]) - 10    # it fired now, not earlier
    low = push.effector_lowest_points(frames)["left_hand"][k]
    assert top - 0.01 <= low[2] <= top + push.BOX_TOP_MARGIN + 1e-9
    assert not metrics.fell_recorded(frames)
    record = get_task("tbox").trial_record(frames)   # the record names the stop as the miss's cause
    assert record["box_top_touched"] and not record["success_final"] and record["final_miss"] == "box_top"
