"""The hardware-interface station: the real robot over LCM, with the simulation's port names.

    robot.joint_position_command ─► JointCommandEncoder ─► LCM TALOS_COMMAND (500 Hz)
    LCM TALOS_STATE  ─► RobotStateDecoder ─► robot.state_estimated
    LCM HEAD_CAMERA  ─► LcmImageArrayToImages ─► head_camera.rgb_image, head_camera.depth_image
    LCM TALOS_WRENCHES ─► WrenchDecoder ─► <effector>.wrench_measured (force-torque sensors)

Everything the controller side needs from the station crosses these ports, so the same
controller diagram runs against MakeStation(hardware=False) in simulation and against this.
Simulation-only outputs (contact_results, body_poses, sim.*) do not exist here.
"""
from __future__ import annotations

from drake import lcmt_image_array, lcmt_robot_state
from pydrake.lcm import DrakeLcm
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.sensors import LcmImageArrayToImages

from systems.lcm_robot_interface import JointCommandEncoder, RobotStateDecoder, WrenchDecoder
from systems.robot_model import EFFECTORS

COMMAND_PERIOD = 0.002  # s: 500 Hz, the rate of SEIKO on the robot


def MakeHardwareInterface(scenario, *, initial_state, lcm: DrakeLcm | None = None) -> Diagram:
    """Builds the hardware-interface station: the real robot over LCM.

    .. pydrake_system::

        name: station
        input_ports:
        - robot.joint_position_command
        output_ports:
        - left_foot.wrench_measured
        - right_foot.wrench_measured
        - left_hand.wrench_measured
        - right_hand.wrench_measured
        - robot.state_estimated
        - head_camera.rgb_image
        - head_camera.depth_image

    The same names, sizes and units as MakeStation's (diagrams/station.py).

    Args:
        scenario: the task's scenario (its lcm_url, unless `lcm` is given).
        initial_state: the robot state [q, v] `robot.state_estimated` holds until the
            first TALOS_STATE message arrives.
        lcm: the LCM interface to use (tests pass a memq:// one), or None for scenario.lcm_url.
    """
    builder = DiagramBuilder()
    lcm = lcm or DrakeLcm(scenario.lcm_url)
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    state_sub = builder.AddNamedSystem("state_subscriber", LcmSubscriberSystem.Make(
        channel="TALOS_STATE", lcm_type=lcmt_robot_state, lcm=lcm))
    decoder = builder.AddNamedSystem("state_decoder", RobotStateDecoder(initial_state))
    builder.Connect(state_sub.get_output_port(), decoder.get_input_port())
    encoder = builder.AddNamedSystem("command_encoder", JointCommandEncoder())
    pub = builder.AddNamedSystem("command_publisher", LcmPublisherSystem.Make(
        channel="TALOS_COMMAND", lcm_type=lcmt_robot_state, lcm=lcm, publish_period=COMMAND_PERIOD))
    builder.Connect(encoder.get_output_port(), pub.get_input_port())
    cam_sub = builder.AddNamedSystem("camera_subscriber", LcmSubscriberSystem.Make(
        channel="HEAD_CAMERA", lcm_type=lcmt_image_array, lcm=lcm, use_cpp_serializer=True))
    images = builder.AddNamedSystem("camera_decoder", LcmImageArrayToImages())
    builder.Connect(cam_sub.get_output_port(), images.GetInputPort("image_array_t"))

    wrench_sub = builder.AddNamedSystem("wrench_subscriber", LcmSubscriberSystem.Make(
        channel="TALOS_WRENCHES", lcm_type=lcmt_robot_state, lcm=lcm))
    wrenches = builder.AddNamedSystem("wrench_decoder", WrenchDecoder())
    builder.Connect(wrench_sub.get_output_port(), wrenches.get_input_port())

    builder.ExportInput(encoder.get_input_port(), "robot.joint_position_command")
    for e in EFFECTORS:
        builder.ExportOutput(wrenches.GetOutputPort(f"{e}.wrench_measured"), f"{e}.wrench_measured")
    builder.ExportOutput(decoder.get_output_port(), "robot.state_estimated")
    builder.ExportOutput(images.GetOutputPort("color_image"), "head_camera.rgb_image")
    builder.ExportOutput(images.GetOutputPort("depth_image"), "head_camera.depth_image")
    diagram = builder.Build()
    diagram.set_name("station")
    return diagram
