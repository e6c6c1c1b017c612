"""Wiring of a task's closed loop with a command source in front of SEIKO.

    command source ─► VelocityCommandIntegrator ─► SEIKO retargeting ─► SEIKO controller ─► station
    (teleop or          (twists → pose commands,        ▲                                     │
     demonstrator)       contact requests → switches)   └── tag detector ◄── head camera ◄────┘

`build_loop` returns the diagram and handles; the recorder logs every signal of it.
"""
from __future__ import annotations

import dataclasses as dc

from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder

from diagrams.camera import AddTagDetector, tag_ids
from diagrams.scenario import Scenario
from diagrams.station import MakeControllerPlant, MakeStation, SampleScene, station_plant
from diagrams.whole_body import AddWholeBodyController
from systems.contact_timer import ContactTimer
from systems.ground_truth import TruePoses
from systems.recorder import SignalRecorder
from systems.robot_model import CONTACT_EFFECTORS, EFFECTORS, HAND_EFFECTORS
from systems.velocity_integrator import VelocityCommandIntegrator

# Ground-truth frames recorded per task, for the metrics (never for the policy).
TRUTH_FRAMES = {
    "reach": {"left_platform": "reach_platforms::left_top", "right_platform": "reach_platforms::right_top"},
    "tbox": {"box": "tbox::tbox", "target": "tbox_target::target"},
    "ubox": {"box": "ubox::ubox", "target": "ubox_target::target"},
    "dishwasher": {"upper_drawer": "dishwasher::upper_drawer", "lower_drawer": "dishwasher::lower_drawer"},
}


@dc.dataclass
class Loop:
    diagram: object
    station: object
    integrator: object
    whole_body: object
    detector: object
    recorder: SignalRecorder
    source: object


def start_poses(scenario: Scenario, seed: int) -> dict:
    """Hand command start poses: the reset posture's hand poses plus the scenario's offsets."""
    plant = MakeControllerPlant(scenario)
    context = plant.CreateDefaultContext()
    station = station_plant(MakeStation(scenario, seed=seed))  # its default q has the base placed
    q = station.GetPositions(station.CreateDefaultContext(), station.GetModelInstanceByName("talos"))
    plant.SetPositions(context, q)
    draws = SampleScene(scenario, seed)
    poses = {}
    for hand in HAND_EFFECTORS:
        X = plant.GetFrameByName(EFFECTORS[hand][0]).CalcPoseInWorld(context)
        offset = draws.get(hand)
        if offset is not None:
            X = RigidTransform(X.rotation(), X.translation() + offset)
        poses[hand] = X
    return poses


def build_loop(scenario: Scenario, *, seed: int, make_source, meshcat=None) -> Loop:
    """`make_source(builder, detector)` adds the command source: it must output
    <hand>.velocity_command for each hand and right_hand.contact_request."""
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario, meshcat=meshcat, seed=seed))
    whole_body = AddWholeBodyController(builder, station, scenario)
    detector = AddTagDetector(builder, station, scenario)
    integrator = builder.AddNamedSystem("command_integrator", VelocityCommandIntegrator(
        initial_poses=start_poses(scenario, seed), contact_effectors=CONTACT_EFFECTORS))
    retarget = whole_body.retargeting
    for hand in HAND_EFFECTORS:
        builder.Connect(integrator.GetOutputPort(f"{hand}.pose_command"),
                        retarget.GetInputPort(f"{hand}.pose_command"))
    timers = {}
    for eff in CONTACT_EFFECTORS:
        builder.Connect(integrator.GetOutputPort(f"{eff}.contact_command"),
                        retarget.GetInputPort(f"{eff}.contact_command"))
        timers[eff] = builder.AddNamedSystem(f"{eff}_contact_timer", ContactTimer(eff))
        builder.Connect(integrator.GetOutputPort(f"{eff}.contact_command"), timers[eff].get_input_port())
    source = make_source(builder, detector, integrator, whole_body)
    for hand in HAND_EFFECTORS:
        builder.Connect(source.GetOutputPort(f"{hand}.velocity_command"),
                        integrator.GetInputPort(f"{hand}.velocity_command"))
    for eff in CONTACT_EFFECTORS:
        builder.Connect(source.GetOutputPort(f"{eff}.contact_request"),
                        integrator.GetInputPort(f"{eff}.contact_request"))

    plant = station_plant(station)
    truth = builder.AddNamedSystem("ground_truth", TruePoses(
        {name: _frame(plant, scoped) for name, scoped in TRUTH_FRAMES[scenario.task].items()}))
    builder.Connect(station.GetOutputPort("body_poses"), truth.get_input_port())

    rec = SignalRecorder(builder)
    for hand in HAND_EFFECTORS:
        rec.add(f"{hand}.pose_command", integrator.GetOutputPort(f"{hand}.pose_command"))
        rec.add(f"{hand}.velocity_command", source.GetOutputPort(f"{hand}.velocity_command"))
        rec.add(f"{hand}.pose_retargeted", retarget.GetOutputPort(f"{hand}.pose_retargeted"))
    for eff in CONTACT_EFFECTORS:
        rec.add(f"{eff}.contact_command", integrator.GetOutputPort(f"{eff}.contact_command"))
        rec.add(f"{eff}.contact_state", retarget.GetOutputPort(f"{eff}.contact_state"))
        rec.add(f"{eff}.tau", timers[eff].get_output_port())
    for tid in tag_ids(scenario):
        rec.add(f"tag_{tid}.pose", detector.GetOutputPort(f"tag_{tid}.pose"))
        rec.add(f"tag_{tid}.tau", detector.GetOutputPort(f"tag_{tid}.tau"))
    rec.add("robot.state", station.GetOutputPort("robot.state_estimated"))
    rec.add("robot.joint_position_command", whole_body.controller.GetOutputPort("robot.joint_position_command"))
    for eff in EFFECTORS:
        rec.add(f"{eff}.wrench_measured", whole_body.wrenches.GetOutputPort(f"{eff}.wrench_measured"))
    for name in TRUTH_FRAMES[scenario.task]:
        rec.add(f"truth.{name}.pose", truth.GetOutputPort(f"truth.{name}.pose"))
    rec.add("sim.plant_q", station.GetOutputPort("sim.plant_positions"))
    diagram = builder.Build()
    return Loop(diagram, station, integrator, whole_body, detector, rec, source)


def _frame(plant, scoped: str):
    model, _, name = scoped.partition("::")
    instance = plant.GetModelInstanceByName(model)
    if plant.HasFrameNamed(name, instance):
        return plant.GetFrameByName(name, instance)
    return plant.GetBodyByName(name, instance).body_frame()
