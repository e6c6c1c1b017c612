"""Wiring of a task's closed loop: a commander in front of SEIKO, the tag camera behind.

    commander ──► SEIKO retargeting ─► SEIKO controller ─► station ─► head camera
      ▲   (pose + contact commands)                                        │
      └──────────────── tag detector (tag poses, τ_tag) ◄──────────────────┘

A commander is what decides the effector commands: a velocity source (teleop devices or the
scripted demonstrator) through the command integrator, the policy through the stitcher, or
both through the shared-autonomy mixer (diagrams/commanders.py). Whatever it is, the same
signals reach SEIKO and the recorder, so demonstrations and policy rollouts are logged alike.
"""
from __future__ import annotations

import dataclasses as dc
import typing

from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder, OutputPort

from diagrams.camera import AddTagDetector, tag_ids
from diagrams.scenario import Scenario
from diagrams.station import MakeControllerPlant, MakeStation, SampleScene, station_plant
from diagrams.whole_body import AddWholeBodyController
from systems.contact_timer import ContactTimer
from systems.ground_truth import TruePoses
from systems.recorder import SignalRecorder
from systems.robot_model import CONTACT_EFFECTORS, EFFECTORS, HAND_EFFECTORS

# Ground-truth frames recorded per task, for the metrics (never for the policy).
TRUTH_FRAMES = {
    "reach": {"left_platform": "reach_platforms::left_top", "right_platform": "reach_platforms::right_top"},
    "tbox": {"box": "tbox::tbox", "target": "tbox_target::target"},
    "ubox": {"box": "ubox::ubox", "target": "ubox_target::target"},
    "dishwasher": {"cabinet": "dishwasher::cabinet", "upper_drawer": "dishwasher::upper_drawer",
                   "lower_drawer": "dishwasher::lower_drawer"},
}

# The hands' true poses, for placement metrics.
ROBOT_TRUTH_FRAMES = {"left_hand": "talos::left_hand_tool", "right_hand": "talos::right_hand_ball"}


@dc.dataclass
class LoopParts:
    """What a commander may read and must know when it is added."""

    scenario: Scenario
    seed: int
    station: object
    whole_body: object
    detector: object
    timers: dict  # contact effector -> ContactTimer (its input = the final contact command)
    start_poses: dict  # hand -> RigidTransform where its command starts
    meshcat: object = None


@dc.dataclass
class Commands:
    """What a commander returns: the final command ports and its own signals to record."""

    pose: typing.Dict[str, OutputPort]  # hand -> 7-D pose command
    contact: typing.Dict[str, OutputPort]  # contact effector -> 1-D switch command
    record: typing.Dict[str, OutputPort] = dc.field(default_factory=dict)
    done: typing.Optional[OutputPort] = None  # 1-D, > 0.5 ends the episode
    systems: typing.Dict[str, object] = dc.field(default_factory=dict)


@dc.dataclass
class Loop:
    diagram: object
    parts: LoopParts
    commands: Commands
    recorder: SignalRecorder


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
        poses[hand] = X if offset is None else RigidTransform(X.rotation(), X.translation() + offset)
    return poses


def build_loop(scenario: Scenario, *, seed: int, add_commander, meshcat=None) -> Loop:
    """`add_commander(builder, parts) -> Commands` adds the systems that decide the commands."""
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario, meshcat=meshcat, seed=seed))
    whole_body = AddWholeBodyController(builder, station, scenario)
    detector = AddTagDetector(builder, station, scenario)
    timers = {e: builder.AddNamedSystem(f"{e}_contact_timer", ContactTimer(e)) for e in CONTACT_EFFECTORS}
    parts = LoopParts(scenario, seed, station, whole_body, detector, timers, start_poses(scenario, seed), meshcat)
    commands = add_commander(builder, parts)
    retarget = whole_body.retargeting
    for hand in HAND_EFFECTORS:
        builder.Connect(commands.pose[hand], retarget.GetInputPort(f"{hand}.pose_command"))
    for eff in CONTACT_EFFECTORS:
        builder.Connect(commands.contact[eff], retarget.GetInputPort(f"{eff}.contact_command"))
        builder.Connect(commands.contact[eff], timers[eff].get_input_port())

    plant = station_plant(station)
    truth_frames = TRUTH_FRAMES[scenario.task] | ROBOT_TRUTH_FRAMES
    truth = builder.AddNamedSystem("ground_truth", TruePoses(
        {name: _frame(plant, scoped) for name, scoped in truth_frames.items()}))
    builder.Connect(station.GetOutputPort("body_poses"), truth.get_input_port())

    rec = SignalRecorder(builder)
    for hand in HAND_EFFECTORS:
        rec.add(f"{hand}.pose_command", commands.pose[hand])
        rec.add(f"{hand}.pose_retargeted", retarget.GetOutputPort(f"{hand}.pose_retargeted"))
    for eff in CONTACT_EFFECTORS:
        rec.add(f"{eff}.contact_command", commands.contact[eff])
        rec.add(f"{eff}.contact_state", retarget.GetOutputPort(f"{eff}.contact_state"))
        rec.add(f"{eff}.tau", timers[eff].get_output_port())
    for tid in tag_ids(scenario):
        rec.add(f"tag_{tid}.pose", detector.GetOutputPort(f"tag_{tid}.pose"))
        rec.add(f"tag_{tid}.tau", detector.GetOutputPort(f"tag_{tid}.tau"))
    rec.add("robot.state", station.GetOutputPort("robot.state_estimated"))
    rec.add("robot.joint_position_command", whole_body.controller.GetOutputPort("robot.joint_position_command"))
    for eff in EFFECTORS:
        rec.add(f"{eff}.wrench_measured", station.GetOutputPort(f"{eff}.wrench_measured"))
    for name in truth_frames:
        rec.add(f"truth.{name}.pose", truth.GetOutputPort(f"truth.{name}.pose"))
    rec.add("sim.plant_q", station.GetOutputPort("sim.plant_positions"))
    for name, port in commands.record.items():
        rec.add(name, port)
    diagram = builder.Build()
    return Loop(diagram, parts, commands, rec)


def _frame(plant, scoped: str):
    model, _, name = scoped.partition("::")
    instance = plant.GetModelInstanceByName(model)
    if plant.HasFrameNamed(name, instance):
        return plant.GetFrameByName(name, instance)
    return plant.GetBodyByName(name, instance).body_frame()
