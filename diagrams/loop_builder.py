"""The diagrams the runners simulate: a task's closed loop (build_loop) and the stand (build_stand).

A closed loop is a commander in front of SEIKO, the tag camera behind
(docs/architecture.md §The diagram):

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

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram, DiagramBuilder, OutputPort
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from common import signals
from diagrams.camera import AddTagDetector
from diagrams.hardware_station import HARDWARE_ONLY_OUTPUTS, HardwareLink, MakeLinkedHardwareInterface
from diagrams.robot_plant import SharedControllerPlant
from diagrams.scenario import Scenario, tag_ids
from diagrams.station import MakeStation, SampleScene, station_plant
from diagrams.tasks import get_task
from diagrams.whole_body import AddWholeBodyController
from systems.contact_timer import ContactTimer
from systems.ground_truth import TruePoses
from systems.recorder import SignalRecorder
from systems.robot_model import CONTACT_EFFECTORS, EFFECTORS, HAND_EFFECTORS, JOINTS, STIFFNESS
from systems.static_equilibrium import static_joint_torques

LOG_PERIOD = 0.01  # s: the stand's logging rate, the high-level rate (100 Hz) of every signal

# The hands' true poses, for placement metrics (the task's own truth frames come from diagrams/tasks).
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


def start_poses(scenario: Scenario, seed: int, *, station: Diagram | None = None,
                measured_q: np.ndarray | None = None) -> dict:
    """Hand command start poses: the reset posture's hand poses (in the simulated `station`,
    MakeStation's, built here when None) plus the scenario's offsets; with `measured_q` (the
    robot's measured 29 positions, hardware) where the hands are."""
    plant = SharedControllerPlant(scenario)
    context = plant.CreateDefaultContext()
    if measured_q is None:
        sim = station_plant(station or MakeStation(scenario, seed=seed))  # its default q has the base placed
        q = sim.GetPositions(sim.CreateDefaultContext(), sim.GetModelInstanceByName("talos"))
    else:
        q = measured_q  # no start offset on the robot: the first command is where it stands
    plant.SetPositions(context, q)
    draws = SampleScene(scenario, seed) if measured_q is None else {}
    poses = {}
    for hand in HAND_EFFECTORS:
        X = plant.GetFrameByName(EFFECTORS[hand][0]).CalcPoseInWorld(context)
        offset = draws.get(hand)
        poses[hand] = X if offset is None else RigidTransform(X.rotation(), X.translation() + offset)
    return poses


def build_loop(scenario: Scenario, *, seed: int, add_commander, meshcat=None,
               hardware: HardwareLink | None = None) -> Loop:
    """Builds a task's closed loop around the commander that `add_commander` adds.

    .. pydrake_system::

        name: closed loop
        input_ports: []
        output_ports: []

    A closed diagram: no port is exported. It holds the `station` (MakeStation, or the
    hardware interface), SEIKO (`seiko_retargeting`, `seiko_controller`), the
    `tag_detector`, one `<effector>_contact_timer` per contact effector, in simulation the
    `ground_truth` poses of the task's truth frames (diagrams/tasks) and the hands, the
    commander's systems and one recorder sink `log[<signal>]` per recorded signal
    (docs/architecture.md §Data).

    Args:
        scenario: the task's scenario (diagrams/scenario.py).
        seed: the scene seed (randomised poses and hand start offsets).
        add_commander: `add_commander(builder, parts: LoopParts) -> Commands` adds the
            systems that decide the commands (diagrams/commanders.py).
        meshcat: Drake's Meshcat to draw the station in, or None.
        hardware: the LCM link and the first measured state for the hardware-interface
            station (docs/hardware.md), or None for the simulated station. The controller
            side is the same either way; only simulation records ground truth.
    Returns the Loop (diagram, parts, commands, recorder).
    """
    builder = DiagramBuilder()
    if hardware is None:
        station = builder.AddNamedSystem("station", MakeStation(scenario, meshcat=meshcat, seed=seed))
    else:
        station = builder.AddNamedSystem("station", MakeLinkedHardwareInterface(scenario, hardware))
    tick = None if hardware is None else scenario.hardware.control_period  # the station's tick
    whole_body = AddWholeBodyController(builder, station, scenario, tick=tick)
    detector = AddTagDetector(builder, station, scenario,
                              intrinsics=None if hardware is None else hardware.camera_info)
    timers = {e: builder.AddNamedSystem(f"{e}_contact_timer", ContactTimer(e)) for e in CONTACT_EFFECTORS}
    measured_q = None if hardware is None else hardware.measured[0][:whole_body.retargeting.core.nq]
    parts = LoopParts(scenario, seed, station, whole_body, detector, timers,
                      start_poses(scenario, seed, station=None if hardware else station,
                                  measured_q=measured_q), meshcat)
    commands = add_commander(builder, parts)
    retarget = whole_body.retargeting
    for hand in HAND_EFFECTORS:
        builder.Connect(commands.pose[hand], retarget.GetInputPort(signals.pose_command(hand)))
    for eff in CONTACT_EFFECTORS:
        builder.Connect(commands.contact[eff], retarget.GetInputPort(signals.contact_command(eff)))
        builder.Connect(commands.contact[eff], timers[eff].get_input_port())
    truth = AddGroundTruth(builder, station, scenario) if hardware is None else {}  # simulation only
    rec = _record(builder, parts, commands, truth)
    return Loop(builder.Build(), parts, commands, rec)


def AddGroundTruth(builder: DiagramBuilder, station, scenario: Scenario) -> dict:
    """Adds `ground_truth` (TruePoses of the task's truth frames and the hands) on a simulated
    station's body poses; returns {name: its truth.<name>.pose port}."""
    plant = station_plant(station)
    truth_frames = dict(get_task(scenario.task).truth_frames) | ROBOT_TRUTH_FRAMES
    truth = builder.AddNamedSystem("ground_truth", TruePoses(
        {name: _frame(plant, scoped) for name, scoped in truth_frames.items()}))
    builder.Connect(station.GetOutputPort("body_poses"), truth.get_input_port())
    return {name: truth.GetOutputPort(signals.truth_pose(name)) for name in truth_frames}


def _record(builder, parts: LoopParts, commands: Commands, truth: dict) -> SignalRecorder:
    """The recorder of every signal a dataset episode holds, in the recorded order: in
    simulation the ground truth `truth` and the plant's positions; on hardware (truth
    empty) the station's safety flags instead."""
    station, retarget, timers = parts.station, parts.whole_body.retargeting, parts.timers
    rec = SignalRecorder(builder)
    for hand in HAND_EFFECTORS:
        rec.add(signals.pose_command(hand), commands.pose[hand])
        rec.add(signals.pose_retargeted(hand), retarget.GetOutputPort(signals.pose_retargeted(hand)))
    for eff in CONTACT_EFFECTORS:
        rec.add(signals.contact_command(eff), commands.contact[eff])
        rec.add(signals.contact_state(eff), retarget.GetOutputPort(signals.contact_state(eff)))
        rec.add(signals.tau(eff), timers[eff].get_output_port())
    for tid in tag_ids(parts.scenario):
        rec.add(signals.tag_pose(tid), parts.detector.GetOutputPort(signals.tag_pose(tid)))
        rec.add(signals.tag_tau(tid), parts.detector.GetOutputPort(signals.tag_tau(tid)))
    rec.add("robot.state", station.GetOutputPort("robot.state_estimated"))
    rec.add("robot.joint_position_command",
            parts.whole_body.controller.GetOutputPort("robot.joint_position_command"))
    for eff in EFFECTORS:
        rec.add(signals.wrench_measured(eff), station.GetOutputPort(signals.wrench_measured(eff)))
    for name, port in truth.items():
        rec.add(signals.truth_pose(name), port)
    if station.HasOutputPort("sim.plant_positions"):
        rec.add("sim.plant_q", station.GetOutputPort("sim.plant_positions"))
    for name in HARDWARE_ONLY_OUTPUTS:
        if station.HasOutputPort(name):
            rec.add(name, station.GetOutputPort(name))
    for name, port in commands.record.items():
        rec.add(name, port)
    return rec


def _frame(plant, scoped: str):
    model, _, name = scoped.partition("::")
    instance = plant.GetModelInstanceByName(model)
    if plant.HasFrameNamed(name, instance):
        return plant.GetFrameByName(name, instance)
    return plant.GetBodyByName(name, instance).body_frame()


def holding_command(station_plant_, scenario) -> np.ndarray:
    """Joint commands that hold the initial posture against gravity (flexibility offset).

    Computed on the robot-only model (as a controller would), feet as the only contacts."""
    q_station = station_plant_.GetPositions(station_plant_.CreateDefaultContext(),
                                            station_plant_.GetModelInstanceByName("talos"))
    return posture_hold_command(q_station, scenario)


def posture_hold_command(q: np.ndarray, scenario) -> np.ndarray:
    """Joint commands that hold the robot positions `q` (29) against gravity, feet as the only
    contacts: q's joints plus the flexibility offset K⁻¹τ (robot-only model)."""
    plant = SharedControllerPlant(scenario)
    context = plant.CreateDefaultContext()
    robot = plant.GetModelInstanceByName("talos")
    plant.SetPositions(context, robot, q)
    frames = [plant.GetFrameByName(EFFECTORS[e][0], robot) for e in signals.FEET]
    v_index = [plant.GetJointByName(j, robot).velocity_start() for j in JOINTS]
    joints = np.array([plant.GetJointByName(j, robot).get_angle(context) for j in JOINTS])
    return joints + static_joint_torques(plant, context, frames, v_index) / STIFFNESS


def build_hardware_stand(scenario: Scenario, *, hardware: HardwareLink):
    """The stand on the hardware-interface station: a posture hold of the measured posture.

    .. pydrake_system::

        name: stand (hardware)
        input_ports: []
        output_ports: []

    The station (MakeHardwareInterface from the first measured state) and a `posture_hold`
    of posture_hold_command at that state into `robot.joint_position_command` (the command
    guard moves the command there from the measured joints). Returns (diagram, recorder) with
    the recorder of robot.state and the station's safety flags (HARDWARE_ONLY_OUTPUTS).
    """
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeLinkedHardwareInterface(scenario, hardware))
    hold = builder.AddNamedSystem("posture_hold", ConstantVectorSource(
        posture_hold_command(hardware.measured[0][:7 + len(JOINTS)], scenario)))
    builder.Connect(hold.get_output_port(), station.GetInputPort("robot.joint_position_command"))
    rec = SignalRecorder(builder)
    rec.add("robot.state", station.GetOutputPort("robot.state_estimated"))
    for name in HARDWARE_ONLY_OUTPUTS:
        rec.add(name, station.GetOutputPort(name))
    return builder.Build(), rec


def build_stand(scenario: Scenario, *, meshcat=None, seed=None,
                command_replay: PiecewisePolynomial | None = None) -> typing.Tuple[Diagram, dict]:
    """Builds the stand: the station holding the initial posture (no SEIKO, no camera).

    .. pydrake_system::

        name: stand
        input_ports: []
        output_ports: []

    A closed diagram: the `station` (MakeStation) and a `posture_hold` constant source of
    holding_command's joint commands into `robot.joint_position_command`. The stand mode of
    `run.py sim`, also the base of the other modes' tests. With `command_replay` the joint
    commands come from that trajectory instead (a `command_replay` source): the plant alone
    under a closed loop's recorded commands (`bench loop`, docs/performance.md).

    Args:
        scenario: the task's scenario.
        meshcat: Drake's Meshcat to draw the station in, or None.
        seed: the scene seed (None: the scenario's random_seed).
        command_replay: 22 joint position commands over time (robot_model.JOINTS order), or
            None for the posture hold.
    Returns (diagram, logs): Drake VectorLogSinks at LOG_PERIOD, `state` (the estimated
    robot state) and `<foot or hand>.wrench` (the measured effector wrenches).
    """
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario, meshcat=meshcat, seed=seed))
    plant = station_plant(station)
    if command_replay is None:
        hold = builder.AddNamedSystem("posture_hold", ConstantVectorSource(holding_command(plant, scenario)))
    else:
        hold = builder.AddNamedSystem("command_replay", TrajectorySource(command_replay))
    builder.Connect(hold.get_output_port(), station.GetInputPort("robot.joint_position_command"))
    logs = {"state": LogVectorOutput(station.GetOutputPort("robot.state_estimated"), builder, LOG_PERIOD)}
    for eff in (*signals.FEET, *signals.HANDS):
        logs[f"{eff}.wrench"] = LogVectorOutput(station.GetOutputPort(signals.wrench_measured(eff)), builder, LOG_PERIOD)
    return builder.Build(), logs
