"""The policy in the closed loop: a broken policy output cannot make the robot fall."""
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from common import metrics
from diagrams.commanders import policy_commander
from diagrams.loop_builder import build_loop
from diagrams.scenario import load_scenario
from policies import features


class BrokenPolicy:
    """Bad input for the loop (not a stand-in for the policy): every other trajectory is
    NaN, the others send the hands 5 m away, i.e. far outside the workspace."""

    def __init__(self):
        self.calls = 0

    def check_compatible(self, tag_ids):
        pass

    def predict(self, state):
        self.calls += 1
        a = np.zeros((features.HORIZON, features.ACTION_DIM))
        if self.calls % 2:
            a[3:] = np.nan
        else:
            a[:, 0] = np.linspace(0, 5.0, features.HORIZON)
            a[:, 12] = 1.0
        return a


@pytest.mark.slow
def test_nan_or_out_of_workspace_policy_output_is_held_and_the_robot_stands():
    scenario = load_scenario(task="reach")
    policy = BrokenPolicy()
    loop = build_loop(scenario, seed=3, add_commander=policy_commander(policy))
    runner = loop.commands.systems["policy"]
    warm_up_calls = policy.calls  # the runner runs the network once or twice before starting
    sim = Simulator(loop.diagram)
    # inferences at 0.5 s (NaN) and 4.5 s (5 m away): both kinds of bad output, each
    # rejected in the stitcher at once; the held command then keeps the robot standing
    sim.AdvanceTo(4.7)
    frames = loop.recorder.frames(sim.get_context())
    assert policy.calls - warm_up_calls == 2
    assert frames["policy.rejected_trajectories"][-1, 0] == 2
    state = frames["robot.state"]
    assert not metrics.fell(state[:, 4:7], state[:, 0:4])
    cmd = frames["right_hand.pose_command"]
    assert np.all(np.isfinite(cmd)) and np.allclose(cmd, cmd[0])  # the start command is held
    assert np.all(frames["right_hand.contact_command"] == 0)
    assert len(runner.inference_ms(runner.GetMyContextFromRoot(sim.get_context()))) == 2
