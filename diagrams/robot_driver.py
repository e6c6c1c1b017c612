"""The simulated robot driver: the simulated station behind the hardware station's LCM channels.

Like Drake's examples/hardware_sim, the robot side of the wire is a diagram of its own:

    LCM TALOS_COMMAND ─► CommandReceiver ─► station (MakeStation: plant, contact, head camera)
    station.robot.state_estimated, <eff>.wrench_measured ─► StatePublisher ─► TALOS_STATE, TALOS_WRENCHES
    station.head_camera.rgb_image, depth_image ─► ImageToLcmImageArrayT ─► HEAD_CAMERA (30 Hz,
        each image stamped with its capture time)
    CameraInfoPublisher ─► HEAD_CAMERA_INFO (1 Hz: width, height, fx, fy, cx, cy)

It runs in the controller's process (memq://, stepped in lockstep by diagrams/hardware.py)
or in a process of its own (udpm://, `run.py hardware --driver-only`). Until the first
valid command arrives the robot holds its posture (diagrams/loop_builder.holding_command),
as its firmware would. Its ground truth (the task's frames, the robot's true state) is
recorded here, the only place it exists, for the task's figures (docs/hardware.md).
"""
from __future__ import annotations

import dataclasses as dc

from drake import lcmt_image_array
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.sensors import ImageToLcmImageArrayT, PixelType
from drake import lcmt_robot_state

from diagrams.camera import HEAD_CAMERA, head_camera_config
from diagrams.hardware_station import scenario_camera_info
from diagrams.loop_builder import AddGroundTruth, holding_command
from diagrams.station import MakeStation, station_plant
from systems.recorder import SignalRecorder
from systems.robot_driver_io import CameraInfoPublisher, CommandReceiver, StatePublisher
from systems.robot_model import EFFECTORS

CAMERA_INFO_PERIOD = 1.0  # s


@dc.dataclass
class RobotDriver:
    diagram: Diagram
    station: Diagram
    recorder: SignalRecorder  # sim.robot.state (the true state), truth.<frame>.pose


def MakeRobotDriver(scenario, *, lcm, seed: int, drop_state_after: float | None = None,
                    camera: bool = True, meshcat=None) -> RobotDriver:
    """Builds the simulated robot driver on `lcm` (the scenario's hardware.channels).

    .. pydrake_system::

        name: robot driver
        input_ports: []
        output_ports: []

    A closed diagram (its inputs and outputs are LCM channels): the simulated `station`, the
    `command_receiver`, the `state_publisher`, with `camera` the `camera_encoder` and
    `camera_publisher` and the `camera_info_publisher`, the `ground_truth` and its recorder.

    Args:
        scenario: the task's scenario (the station, hardware.channels and rates).
        lcm: the DrakeLcm to talk on (memq:// shared with the controller, or udpm://).
        seed: the scene seed (randomised poses).
        drop_state_after: s of simulated time after which no state or wrench is published
            (the watchdog's exercise), or None.
        camera: whether to publish the head camera (the stand mode reads no image).
        meshcat: Drake's Meshcat to draw the simulated robot in, or None.
    """
    hw, ch = scenario.hardware, scenario.hardware.channels
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario, meshcat=meshcat, seed=seed))
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    step = scenario.plant_config.time_step
    sub = builder.AddNamedSystem("command_subscriber", LcmSubscriberSystem.Make(
        channel=ch.command, lcm_type=lcmt_robot_state, lcm=lcm))
    receiver = builder.AddNamedSystem("command_receiver", CommandReceiver(
        holding_command(station_plant(station), scenario), period=step, channel=ch.command))
    builder.Connect(sub.get_output_port(), receiver.get_input_port())
    builder.Connect(receiver.GetOutputPort("robot.joint_position_command"),
                    station.GetInputPort("robot.joint_position_command"))
    pub = builder.AddNamedSystem("state_publisher", StatePublisher(
        lcm=lcm, period=hw.driver_state_period or step, state_channel=ch.state,
        wrench_channel=ch.wrenches, silent_after=drop_state_after))
    builder.Connect(station.GetOutputPort("robot.state_estimated"), pub.GetInputPort("robot.state"))
    for e in EFFECTORS:
        builder.Connect(station.GetOutputPort(f"{e}.wrench_measured"), pub.GetInputPort(f"{e}.wrench_measured"))
    if camera:
        _AddCameraPublishers(builder, station, scenario, lcm)
    rec = SignalRecorder(builder)
    rec.add("sim.robot.state", station.GetOutputPort("robot.state_estimated"))
    for name, port in AddGroundTruth(builder, station, scenario).items():
        rec.add(f"truth.{name}.pose", port)
    diagram = builder.Build()
    diagram.set_name("robot driver")
    return RobotDriver(diagram, station, rec)


def _AddCameraPublishers(builder: DiagramBuilder, station, scenario, lcm) -> None:
    """The head camera's whole frames at its rate (lcmt_image_array, stamped with the render
    time: the capture time) and its intrinsics on the camera-info channel."""
    ch = scenario.hardware.channels
    encoder = builder.AddNamedSystem("camera_encoder", ImageToLcmImageArrayT())
    color = encoder.DeclareImageInputPort[PixelType.kRgba8U]("color")
    depth = encoder.DeclareImageInputPort[PixelType.kDepth32F]("depth")
    builder.Connect(station.GetOutputPort(f"{HEAD_CAMERA}.rgb_image"), color)
    builder.Connect(station.GetOutputPort(f"{HEAD_CAMERA}.depth_image"), depth)
    fps = head_camera_config(scenario).fps
    pub = builder.AddNamedSystem("camera_publisher", LcmPublisherSystem.Make(
        channel=ch.camera, lcm_type=lcmt_image_array, lcm=lcm, publish_period=1.0 / fps,
        use_cpp_serializer=True))
    builder.Connect(encoder.get_output_port(), pub.get_input_port())
    builder.AddNamedSystem("camera_info_publisher", CameraInfoPublisher(
        lcm=lcm, channel=ch.camera_info, info=scenario_camera_info(scenario), period=CAMERA_INFO_PERIOD))
