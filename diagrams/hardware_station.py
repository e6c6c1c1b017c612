"""The hardware-interface station: the real robot over LCM, with the simulation's port names.

    robot.joint_position_command ─► CommandGuard ─► LCM TALOS_COMMAND (500 Hz, once a valid state came)
    LCM TALOS_ESTOP ─────────────────────┘ (freezes the command)
    LCM TALOS_STATE  ─► StateWatchdog ─► robot.state_estimated, robot.state_valid, watchdog.status
    LCM HEAD_CAMERA  ─► CameraDecoder (checked) ─► head_camera.rgb_image, .depth_image, .capture_time
    LCM TALOS_WRENCHES ─► WrenchDecoder ─► <effector>.wrench_measured (force-torque sensors)

Everything the controller side needs from the station crosses these ports, so the same
controller diagram runs against MakeStation(hardware=False) in simulation and against this
(docs/hardware.md). The channel names, the tick and the safety limits are the scenario's
`hardware` (diagrams/scenario.HardwareConfig). Simulation-only outputs (contact_results,
body_poses, sim.*) do not exist here; the hardware-only ones are HARDWARE_ONLY_OUTPUTS.
"""
from __future__ import annotations

import dataclasses as dc

import numpy as np
from drake import lcmt_image_array, lcmt_robot_state
from pydrake.lcm import DrakeLcm
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.lcm import LcmInterfaceSystem, LcmSubscriberSystem
from pydrake.systems.sensors import CameraInfo

from diagrams.camera import head_camera_config
from diagrams.robot_plant import SharedControllerPlant
from systems.command_guard import CommandGuard
from systems.lcm_robot_interface import CameraDecoder, WrenchDecoder
from systems.robot_model import EFFECTORS, JOINTS
from systems.state_watchdog import StateWatchdog

# What only the hardware station outputs (its safety flags, what was really sent).
HARDWARE_ONLY_OUTPUTS = ("robot.state_valid", "watchdog.status", "wrenches.status",
                         "command_guard.status", "robot.joint_position_command_sent",
                         "head_camera.capture_time")


def command_limits(scenario) -> tuple:
    """(lower, upper) rad of the final joint command: the model's joint limits less the
    scenario's hardware.joint_limit_margin (JOINTS order); and where each joint's position is
    in the robot state vector."""
    plant = SharedControllerPlant(scenario)
    margin = scenario.hardware.joint_limit_margin
    joints = [plant.GetJointByName(j) for j in JOINTS]
    lo = np.array([j.position_lower_limits()[0] for j in joints]) + margin
    hi = np.array([j.position_upper_limits()[0] for j in joints]) - margin
    return lo, hi, np.array([j.position_start() for j in joints])


def MakeHardwareInterface(scenario, *, initial_state, lcm: DrakeLcm | None = None,
                          measured: tuple | None = None, camera_info: CameraInfo | None = None) -> Diagram:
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
        - robot.state_valid
        - watchdog.status
        - wrenches.status
        - command_guard.status
        - robot.joint_position_command_sent
        - head_camera.capture_time

    The first seven: the same names, sizes and units as MakeStation's (diagrams/station.py).

    Args:
        scenario: the task's scenario (its lcm_url unless `lcm` is given; its `hardware`).
        initial_state: the robot state [q, v] `robot.state_estimated` shows before the
            first valid state (flagged invalid: nothing is published meanwhile).
        lcm: the LCM interface to use (tests pass a memq:// one), or None for scenario.lcm_url.
        measured: (state, utime µs) of a state already received, the one the controller
            diagram is built from (diagrams/hardware.py), held as valid from the start.
        camera_info: the head camera's intrinsics (the camera-info channel), or None for the
            scenario's camera: the size the images are checked against.
    """
    hw = scenario.hardware
    ch = hw.channels
    builder = DiagramBuilder()
    lcm = lcm or DrakeLcm(scenario.lcm_url)
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))

    def subscribe(name, channel, kind, **kw):
        return builder.AddNamedSystem(name, LcmSubscriberSystem.Make(channel=channel, lcm_type=kind, lcm=lcm, **kw))

    watchdog = builder.AddNamedSystem("state_watchdog", StateWatchdog(
        initial_state, period=hw.control_period, max_age=hw.max_state_age, measured=measured, channel=ch.state))
    builder.Connect(subscribe("state_subscriber", ch.state, lcmt_robot_state).get_output_port(),
                    watchdog.get_input_port())
    lo, hi, index = command_limits(scenario)
    guard = builder.AddNamedSystem("command_guard", CommandGuard(
        lcm=lcm, channel=ch.command, period=hw.control_period, lower=lo, upper=hi,
        max_step=hw.max_joint_speed * hw.control_period, joint_index=index))
    builder.Connect(subscribe("estop_subscriber", ch.estop, lcmt_robot_state).get_output_port(),
                    guard.GetInputPort("estop"))
    for name in ("robot.state_estimated", "robot.state_valid"):
        builder.Connect(watchdog.GetOutputPort(name), guard.GetInputPort(name))
    info = camera_info or scenario_camera_info(scenario)
    check = builder.AddNamedSystem("camera_decoder", CameraDecoder(info.width(), info.height()))
    builder.Connect(subscribe("camera_subscriber", ch.camera, lcmt_image_array).get_output_port(),
                    check.get_input_port())
    wrenches = builder.AddNamedSystem("wrench_decoder", WrenchDecoder(hw.control_period, ch.wrenches))
    builder.Connect(subscribe("wrench_subscriber", ch.wrenches, lcmt_robot_state).get_output_port(),
                    wrenches.get_input_port())

    builder.ExportInput(guard.GetInputPort("robot.joint_position_command"), "robot.joint_position_command")
    for e in EFFECTORS:
        builder.ExportOutput(wrenches.GetOutputPort(f"{e}.wrench_measured"), f"{e}.wrench_measured")
    builder.ExportOutput(watchdog.GetOutputPort("robot.state_estimated"), "robot.state_estimated")
    builder.ExportOutput(check.GetOutputPort("color_image"), "head_camera.rgb_image")
    builder.ExportOutput(check.GetOutputPort("depth_image"), "head_camera.depth_image")
    builder.ExportOutput(check.GetOutputPort("capture_time"), "head_camera.capture_time")
    for system, name in ((watchdog, "robot.state_valid"), (watchdog, "watchdog.status"),
                         (wrenches, "wrenches.status"), (guard, "command_guard.status"),
                         (guard, "robot.joint_position_command_sent")):
        builder.ExportOutput(system.GetOutputPort(name), name)
    diagram = builder.Build()
    diagram.set_name("station")
    return diagram


def scenario_camera_info(scenario) -> CameraInfo:
    """The head camera's colour intrinsics as the scenario configures it."""
    color, _ = head_camera_config(scenario).MakeCameras()
    return color.core().intrinsics()


@dc.dataclass
class HardwareLink:
    """What the controller diagram needs to run against the hardware station
    (diagrams/loop_builder.build_loop(hardware=...), diagrams/hardware.py)."""

    lcm: DrakeLcm  # the LCM the station talks on
    measured: tuple  # (state 57, utime µs): the first valid state, the controller starts from it
    camera_info: CameraInfo | None = None  # the camera-info channel's intrinsics (None: the scenario's)


def MakeLinkedHardwareInterface(scenario, link: HardwareLink) -> Diagram:
    """The hardware station the controller diagram is built on: started from the link's first
    measured state and camera intrinsics (diagrams/loop_builder.py)."""
    return MakeHardwareInterface(scenario, initial_state=link.measured[0], lcm=link.lcm,
                                 measured=link.measured, camera_info=link.camera_info)
