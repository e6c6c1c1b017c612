"""The simulated robot driver: the simulated station behind the hardware station's LCM channels.

Like Drake's examples/hardware_sim, the robot side of the wire is a diagram of its own:

    LCM TALOS_COMMAND, TALOS_ESTOP ─► CommandReceiver ─► station (MakeStation: plant, contact, head camera)
    station.robot.state_estimated, <eff>.wrench_measured ─► StatePublisher ─► TALOS_STATE, TALOS_WRENCHES
    station.head_camera.rgb_image, depth_image ─► CompressedImagePublisher ─► HEAD_CAMERA (30 Hz,
        zlib, depth in mm, each image stamped with its capture time)
    CameraInfoPublisher ─► HEAD_CAMERA_INFO (1 Hz: width, height, fx, fy, cx, cy)

It runs in the controller's process (memq://, stepped in lockstep by apps/hardware.py)
or in a process of its own (udpm://, `run.py hardware --driver-only`). It guards itself as a
robot's firmware must (systems/command_receiver.CommandReceiver): until the first valid
command it holds its posture (diagrams/loop_builder.holding_command); it takes commands only
from a controller that echoes its boot id, one session at a time, in sequence; it holds the
measured posture when commands stop for hardware.driver_command_timeout or on an e-stop.
Its ground truth (the task's frames, the robot's true state) is recorded here, the only
place it exists, for the task's figures (docs/hardware.md).
"""
from __future__ import annotations

import dataclasses as dc
import time

from pydrake.systems.framework import Diagram, DiagramBuilder

from common import signals
from diagrams.camera import HEAD_CAMERA, head_camera_config
from diagrams.hardware_station import command_limits, scenario_camera_info
from diagrams.loop_builder import AddGroundTruth, holding_command
from diagrams.station import MakeStation, station_plant
from systems.image_publisher import CompressedImagePublisher
from systems.lcm_robot_interface import new_id
from systems.recorder import SignalRecorder
from systems.camera_info_publisher import CameraInfoPublisher
from systems.command_receiver import CommandReceiver
from systems.state_publisher import StatePublisher
from systems.robot_model import EFFECTORS

CAMERA_INFO_PERIOD = 1.0  # s


@dc.dataclass
class RobotDriver:
    diagram: Diagram
    station: Diagram
    recorder: SignalRecorder  # sim.robot.state (the true state), truth.<frame>.pose
    boot: int  # this driver's boot id (every state carries it, every command must echo it)


def MakeRobotDriver(scenario, *, lcm, seed: int, drop_state_after: float | None = None,
                    camera: bool = True, meshcat=None, boot: int | None = None, clock=time.monotonic) -> RobotDriver:
    """Builds the simulated robot driver on `lcm` (the scenario's hardware.channels).

    .. pydrake_system::

        name: robot driver
        input_ports: []
        output_ports: []

    A closed diagram (its inputs and outputs are LCM channels): the simulated `station`, the
    `command_receiver` (driver.status: what it accepted, refused and held), the
    `state_publisher`, with `camera` the `camera_publisher` and the `camera_info_publisher`,
    the `ground_truth` and its recorder.

    Args:
        scenario: the task's scenario (the station, hardware.channels and rates).
        lcm: the DrakeLcm to talk on (memq:// shared with the controller, or udpm://).
        seed: the scene seed (randomised poses).
        drop_state_after: s of simulated time after which no state or wrench is published
            (the watchdog's exercise), or None.
        camera: whether to publish the head camera (the stand mode reads no image).
        meshcat: Drake's Meshcat to draw the simulated robot in, or None.
        boot: the driver's boot id (None: a random one, as a robot's at each boot).
        clock: the receipt clock of the commands' gaps (the lockstep's in one process).
    """
    hw, ch = scenario.hardware, scenario.hardware.channels
    boot = new_id() if boot is None else int(boot)
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario, meshcat=meshcat, seed=seed))
    step = scenario.plant_config.time_step
    hold = holding_command(station_plant(station), scenario)
    _, _, index = command_limits(scenario)
    x0 = station.GetOutputPort("robot.state_estimated").Eval(station.CreateDefaultContext())
    receiver = builder.AddNamedSystem("command_receiver", CommandReceiver(
        hold, lcm=lcm, period=step, boot=boot, joint_index=index, hold_offset=hold - x0[index],
        command_timeout=hw.driver_command_timeout, channel=ch.command, estop_channel=ch.estop, clock=clock))
    builder.Connect(station.GetOutputPort("robot.state_estimated"), receiver.GetInputPort("robot.state"))
    builder.Connect(receiver.GetOutputPort("robot.joint_position_command"),
                    station.GetInputPort("robot.joint_position_command"))
    pub = builder.AddNamedSystem("state_publisher", StatePublisher(
        lcm=lcm, period=hw.driver_state_period or step, state_channel=ch.state,
        wrench_channel=ch.wrenches, boot=boot, silent_after=drop_state_after))
    builder.Connect(station.GetOutputPort("robot.state_estimated"), pub.GetInputPort("robot.state"))
    for e in EFFECTORS:
        builder.Connect(station.GetOutputPort(signals.wrench_measured(e)), pub.GetInputPort(signals.wrench_measured(e)))
    if camera:
        _AddCameraPublishers(builder, station, scenario, lcm)
    rec = SignalRecorder(builder)
    rec.add("sim.robot.state", station.GetOutputPort("robot.state_estimated"))
    for name, port in AddGroundTruth(builder, station, scenario).items():
        rec.add(signals.truth_pose(name), port)
    diagram = builder.Build()
    diagram.set_name("robot driver")
    return RobotDriver(diagram, station, rec, boot)


def _AddCameraPublishers(builder: DiagramBuilder, station, scenario, lcm) -> None:
    """The head camera's whole frames at its rate (compressed, systems/image_publisher.py,
    stamped with the render time: the capture time) and its intrinsics on the camera-info
    channel."""
    ch = scenario.hardware.channels
    info = scenario_camera_info(scenario)
    pub = builder.AddNamedSystem("camera_publisher", CompressedImagePublisher(
        lcm=lcm, channel=ch.camera, period=1.0 / head_camera_config(scenario).fps,
        width=info.width(), height=info.height()))
    builder.Connect(station.GetOutputPort(f"{HEAD_CAMERA}.rgb_image"), pub.GetInputPort("color_image"))
    builder.Connect(station.GetOutputPort(f"{HEAD_CAMERA}.depth_image"), pub.GetInputPort("depth_image"))
    builder.AddNamedSystem("camera_info_publisher", CameraInfoPublisher(
        lcm=lcm, channel=ch.camera_info, info=info, period=CAMERA_INFO_PERIOD))
