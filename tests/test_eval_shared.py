"""`run.py eval --mode shared`: shared autonomy without a person. The task's scripted
demonstrator is the operator on the left hand, the shipped reach flow policy decides the rest
(diagrams/commanders.scripted_operator); the real closed loop, short trials."""
import dataclasses as dc
import json
import os

import numpy as np
import pytest

from apps.evaluate import evaluate
from common.errors import UserError
from common.trials import TrialLog
from diagrams.tasks import get_task

pytestmark = [pytest.mark.slow,
              pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::torch.jit.TracerWarning")]

ROOT = os.path.join(os.path.dirname(__file__), "..")
POLICY = os.path.join(ROOT, "models", "policies", "reach_flow")
DURATION = 1.0   # s: the first inference at 0.5 s, its trajectory in effect from 0.55 s
SEED = 4


def test_one_shared_trial_on_reach_runs_without_a_person_and_is_recorded_as_shared(tmp_path, one_thread):
    out = tmp_path / "shared"
    summary = evaluate(task="reach", policy=POLICY, trials=1, seed_base=SEED, out=str(out),
                       mode="shared", max_duration=DURATION)
    assert summary["mode"] == "shared" and summary["trials"] == 1 and summary["errors"] == 0
    assert json.loads((out / "eval.json").read_text())["mode"] == "shared"
    (record,) = TrialLog(out / "trials.jsonl").records()
    assert record["error"] is None, record["error"]
    assert (record["seed"], record["mode"], record["ended_by"]) == (SEED, "shared", "horizon")
    assert record["sim_time_s"] == pytest.approx(DURATION) and record["inferences"] == 1
    assert record["fell"] is False and "placement_error_m" in record
    # the same directory never mixes in the autonomous trials
    with pytest.raises(UserError, match="another evaluation.*mode 'shared', not 'auto'"):
        evaluate(task="reach", policy=POLICY, trials=1, seed_base=SEED, out=str(out), mode="auto",
                 max_duration=DURATION)


def test_the_operator_drives_only_the_left_hand_and_the_policy_the_rest(one_thread):
    """The trial's loop (evaluate.trial_commander): the commands sent are the operator's for
    the left hand and the policy's for the right hand and its contact."""
    from pydrake.systems.analysis import Simulator

    from apps.evaluate import _policy, trial_commander
    from diagrams.loop_builder import build_loop
    from diagrams.scenario import load_scenario

    scenario = load_scenario(task="reach")
    scenario.random_seed = SEED
    pol = _policy(POLICY, None)
    pol.reseed(SEED)
    loop = build_loop(scenario, seed=SEED, add_commander=trial_commander(
        get_task("reach"), scenario, SEED, pol, mode="shared", hysteresis=None, latency=0.035))
    simulator = Simulator(loop.diagram)
    simulator.AdvanceTo(DURATION)
    root = simulator.get_context()
    systems = loop.commands.systems

    def out(name, port):
        system = systems[name]
        return np.array(system.GetOutputPort(port).Eval(system.GetMyContextFromRoot(root)))

    sent_left, sent_right = out("mixer", "left_hand.pose_command"), out("mixer", "right_hand.pose_command")
    assert np.array_equal(sent_left, out("integrator", "left_hand.pose_command"))
    assert np.array_equal(sent_right, out("stitcher", "right_hand.pose_command"))
    assert np.array_equal(out("mixer", "right_hand.contact_command"), out("stitcher", "right_hand.contact_command"))
    # the demonstrator's own right hand went elsewhere: the policy, not it, moved the robot's
    assert np.linalg.norm(out("integrator", "right_hand.pose_command")[:3] - sent_right[:3]) > 1e-3
    frames = loop.recorder.frames(root)
    assert np.allclose(frames["left_hand.pose_command"][-1], sent_left, atol=1e-6)


def test_a_task_without_a_demonstrator_is_refused_in_shared_mode(tmp_path, monkeypatch):
    from apps import evaluate as E
    from diagrams.commanders import scripted_operator

    bare = dc.replace(get_task("reach"), demonstrator=None)
    with pytest.raises(UserError, match="--mode shared --task reach: the scripted operator is the "
                                        "task's demonstrator, and reach has none; the tasks with one are"):
        scripted_operator(bare, None, 0)
    monkeypatch.setattr(E, "get_task", lambda name: bare)
    with pytest.raises(UserError, match="reach has none"):
        evaluate(task="reach", policy=POLICY, trials=1, out=str(tmp_path / "e"), mode="shared")
    assert not (tmp_path / "e").exists()          # refused before anything ran or was written
    with pytest.raises(UserError, match="--mode 'teleop': expected one of auto, shared"):
        evaluate(task="reach", policy=POLICY, trials=1, out=str(tmp_path / "e"), mode="teleop")


def test_the_cli_takes_mode_auto_or_shared():
    import run

    args = run.build_parser().parse_args(["eval", "--task", "reach", "--policy", POLICY, "--trials", "1",
                                          "--mode", "shared"])
    assert args.mode == "shared" and run.build_parser().parse_args(
        ["eval", "--task", "reach", "--policy", POLICY, "--trials", "1"]).mode == "auto"
    assert run.main(["eval", "--task", "reach", "--policy", POLICY, "--trials", "1", "--mode", "teleop"]) == 2
