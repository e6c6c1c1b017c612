"""Two contexts of one diagram, advanced in turn, each end exactly where they end alone.

Every system keeps what it carries from one tick to the next in its Context, never on the
Python object (docs/architecture.md §The diagram). The diagram is the closed loop of the
T-box task: station (robot, scene, camera), tag detector, the scripted demonstrator and the
velocity integrator, SEIKO retargeting and controller. The second context starts from other
initial conditions (the box 2 cm aside, the left hand's command 3 cm higher), so the two
runs differ and each would corrupt the other through any state kept outside its context.
"""
import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from diagrams.tasks import get_task
from diagrams.commanders import velocity_commander
from diagrams.loop_builder import build_loop
from diagrams.scenario import load_scenario
from diagrams.station import station_plant

DURATION = 0.8  # s: seed 0's demonstrator starts moving the hands after ~0.7 s
INTERVAL = 0.05  # s of one context before the other's turn
SEED = 0


def _loop():
    scenario = load_scenario(task="tbox")
    return build_loop(scenario, seed=SEED,
                      add_commander=velocity_commander(get_task("tbox").demonstrator_source(scenario, SEED)))


def _simulator(loop, *, other: bool) -> Simulator:
    diagram = loop.diagram
    context = diagram.CreateDefaultContext()
    if other:
        plant = station_plant(loop.parts.station)
        plant_context = plant.GetMyMutableContextFromRoot(context)
        box = plant.GetBodyByName("tbox", plant.GetModelInstanceByName("tbox"))
        X = box.EvalPoseInWorld(plant_context)
        plant.SetFreeBodyPose(plant_context, box, RigidTransform(X.rotation(), X.translation() + [0.0, 0.02, 0.0]))
        integrator = loop.commands.systems["integrator"]
        held = integrator.GetMyMutableContextFromRoot(context).get_mutable_discrete_state(0)
        x = held.CopyToVector()
        x[2] += 0.03  # left_hand.pose_command z (the integrator's first 7 entries: the left hand)
        held.SetFromVector(x)
    simulator = Simulator(diagram, context)
    simulator.Initialize()
    return simulator


def _result(loop, simulator) -> dict:
    """What the loop's parts hold and output now: every discrete state, SEIKO's state, the
    demonstrator's seen box and plan, and outputs of SEIKO, the controller, the detector and
    the demonstrator (through ports and the systems' public state readers)."""
    context = simulator.get_context()
    diagram = loop.diagram
    retargeting = loop.parts.whole_body.retargeting
    demonstrator = diagram.GetSubsystemByName("demonstrator")
    tag = f"tag_{loop.parts.scenario.tags[0].id}.pose"
    ports = {"seiko.q_out": (retargeting, "robot.positions_retargeted"),
             "seiko.tau": (retargeting, "joint_torques_planned"),
             "seiko.wrench": (retargeting, "right_hand.wrench_planned"),
             "seiko.left_hand": (retargeting, "left_hand.pose_retargeted"),
             "controller.command": (loop.parts.whole_body.controller, "robot.joint_position_command"),
             "detector.tag": (loop.parts.detector, tag),
             "demonstrator.left_v": (demonstrator, "left_hand.velocity_command"),
             "demonstrator.right_v": (demonstrator, "right_hand.velocity_command")}
    out = {name: np.array(s.GetOutputPort(p).Eval(s.GetMyContextFromRoot(context)))
           for name, (s, p) in ports.items()}
    out["discrete_state"] = np.concatenate([context.get_discrete_state(i).CopyToVector()
                                            for i in range(context.num_discrete_state_groups())])
    seen = demonstrator.GetMyContextFromRoot(context).get_abstract_state(0).get_value()
    out["demonstrator.box_seen"] = np.array(seen.box if seen.box is not None else [])
    out["demonstrator.plan"] = np.array([p for step in seen.steps for way in step.way.values() for p in way]).ravel()
    seiko = retargeting.state(retargeting.GetMyContextFromRoot(context))
    out["seiko.q"] = seiko.q.copy()
    out["seiko.ticks"] = np.array([seiko.ticks, seiko.qp_failures])
    return out


def test_two_contexts_of_the_loop_advanced_in_turn_match_each_run_alone():
    loop = _loop()
    times = np.arange(INTERVAL, DURATION + 1e-9, INTERVAL)
    alone = _simulator(loop, other=False)
    expected_at = []
    for t in times:
        alone.AdvanceTo(t)
        expected_at.append(_result(loop, alone))
    first, second = _simulator(loop, other=False), _simulator(loop, other=True)
    for t, expected in zip(times, expected_at):
        first.AdvanceTo(t)
        second.AdvanceTo(t)
        got = _result(loop, first)
        for name, value in expected.items():
            assert np.array_equal(got[name], value), f"{name} at t = {t:.2f} s"
    expected, other = expected_at[-1], _result(loop, second)
    assert np.linalg.norm(expected["demonstrator.left_v"]) > 1e-3, "the demonstrator moves the hands in the run"
    tick = loop.parts.whole_body.retargeting.params.dt  # the plant step
    assert expected["seiko.ticks"][0] >= DURATION / tick - 1 and expected["seiko.ticks"][1] == 0
    for name in ("seiko.q", "controller.command", "detector.tag", "demonstrator.box_seen", "demonstrator.left_v"):
        assert not np.array_equal(other[name], expected[name]), f"{name}: the second context ran its own loop"
