"""The hardware-interface station: the real robot over LCM, with the simulation's port names.

    robot.joint_position_command ─► CommandGuard ─► LCM TALOS_COMMAND (500 Hz, once a valid state came)
    LCM TALOS_ESTOP ─────────────────────┘ (latches; a release message and a fresh state end it)
    LCM TALOS_STATE  ─► StateWatchdog ─► robot.state_estimated, robot.state_valid, watchdog.status
    LCM HEAD_CAMERA  ─► CameraDecoder (checked) ─► head_camera.rgb_image, .depth_image, .capture_time
    LCM TALOS_WRENCHES ─► WrenchDecoder ─► <effector>.wrench_measured (force-torque sensors)

Each of the four subscribes to its channel itself (systems/lcm_wire.py) and reads, at every
tick, every message that arrived since the last, in order; a message that does not decode is
counted and never raised.

Everything the controller side needs from the station crosses these ports, so the same
controller diagram runs against MakeStation(hardware=False) in simulation and against this
(docs/hardware.md). The channel names, the tick and the safety limits are the scenario's
`hardware` (diagrams/scenario.HardwareConfig). Simulation-only outputs (contact_results,
body_poses, sim.*) do not exist here; the hardware-only ones are HARDWARE_ONLY_OUTPUTS.
"""
from __future__ import annotations

import dataclasses as dc
import time
import typing

import numpy as np

from pydrake.lcm import DrakeLcm
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.sensors import CameraInfo

from common import signals
from diagrams.camera import head_camera_config
from diagrams.robot_plant import SharedControllerPlant, initial_robot_positions
from systems.command_guard import CommandGuard
from systems.camera_decoder import CameraDecoder
from systems.lcm_robot_interface import STATE_JOINTS, new_id
from systems.wrench_decoder import WrenchDecoder
from systems.robot_model import EFFECTORS, JOINTS
from systems.state_watchdog import StateWatchdog

# What only the hardware station outputs (its safety flags, what was really sent).
CAMERA_TICK = 0.01  # s: the camera decoder reads its channel at 100 Hz (a frame waits at most 10 ms)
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


def joint_rate_limits(scenario, state: np.ndarray) -> tuple:
    """(speed rad/s, acceleration rad/s²) limits of the final joint command, per joint
    (JOINTS order), from the model at the robot state `state` (57):

    - speed: hardware.velocity_scale × the joint's velocity limit (the SDF's), at most
      hardware.max_joint_speed;
    - acceleration: hardware.acceleration_scale × the acceleration the joint's effort limit
      gives it alone, the feet on the ground: effort × (M⁻¹ − M⁻¹Jᵀ(JM⁻¹Jᵀ)⁻¹JM⁻¹)ᵢᵢ, M the mass
      matrix and J the feet's Jacobian at that posture (an ankle that tips the whole robot
      gets 8 rad/s², a light shoulder joint 1,400). A command that asks more cannot be
      followed by the servo anyway, so it is a bound on what the controller may ask.
    A `state` that is no posture (a placeholder before the first state) gives the nominal one's."""
    hw = scenario.hardware
    plant = SharedControllerPlant(scenario)
    robot = plant.GetModelInstanceByName("talos")
    context = plant.CreateDefaultContext()
    q = np.asarray(state, float)[:plant.num_positions(robot)]
    if not (np.all(np.isfinite(q)) and abs(np.linalg.norm(q[:4]) - 1.0) < 1e-2):  # no posture yet: the nominal
        q = initial_robot_positions(plant, robot, scenario)
    plant.SetPositions(context, robot, q)
    M_inv = np.linalg.inv(plant.CalcMassMatrix(context))
    J = np.vstack([plant.CalcJacobianSpatialVelocity(
        context, JacobianWrtVariable.kV, plant.GetFrameByName(EFFECTORS[e][0], robot), np.zeros(3),
        plant.world_frame(), plant.world_frame()) for e in signals.FEET])
    MJ = M_inv @ J.T
    P = M_inv - MJ @ np.linalg.solve(J @ MJ, MJ.T)
    effort = {plant.get_joint_actuator(a).joint().name(): plant.get_joint_actuator(a).effort_limit()
              for a in plant.GetJointActuatorIndices(robot)}
    joints = [plant.GetJointByName(j, robot) for j in JOINTS]
    speed = np.minimum(hw.velocity_scale * np.array([j.velocity_upper_limits()[0] for j in joints]),
                       hw.max_joint_speed)
    acceleration = np.array([hw.acceleration_scale * effort[j.name()] * P[j.velocity_start(), j.velocity_start()]
                             for j in joints])
    return speed, acceleration


def state_limits(scenario) -> tuple:
    """(lower, upper, speed): the model's position limits (rad) and velocity limits (rad/s) of
    the joints in the state vector's order (STATE_JOINTS): what a measured state must obey."""
    plant = SharedControllerPlant(scenario)
    joints = [plant.GetJointByName(j) for j in STATE_JOINTS]
    return (np.array([j.position_lower_limits()[0] for j in joints]),
            np.array([j.position_upper_limits()[0] for j in joints]),
            np.array([j.velocity_upper_limits()[0] for j in joints]))


def MakeHardwareInterface(scenario, *, initial_state, lcm: DrakeLcm | None = None,
                          measured: tuple | None = None, camera_info: CameraInfo | None = None,
                          clock: typing.Callable[[], float] | None = None, boot: int | None = None,
                          session: int | None = None) -> Diagram:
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
            first valid state (flagged invalid: nothing is published meanwhile); the command
            guard's acceleration limits are the model's at this posture.
        lcm: the LCM interface to use (tests pass a memq:// one), or None for scenario.lcm_url.
        measured: (state, utime µs[, receipt s]) of a state already received, the one the
            controller diagram is built from (apps/hardware.py), held as valid from the start.
        camera_info: the head camera's intrinsics (the camera-info channel), or None for the
            scenario's camera: the size the images are checked against.
        clock: the receipt clock (s) the watchdog measures ages and ticks on: None for the
            monotonic clock; the lockstep's clock when the robot is simulated in this process.
        boot: the robot side's boot id (from its first state): states must carry it, commands
            echo it; None: the first state's.
        session: this controller's session id on every command (None: a random one).
    """
    hw = scenario.hardware
    ch = hw.channels
    builder = DiagramBuilder()
    lcm = lcm or DrakeLcm(scenario.lcm_url)
    lower, upper, speed = state_limits(scenario)
    watchdog = builder.AddNamedSystem("state_watchdog", StateWatchdog(
        initial_state, lcm=lcm, period=hw.control_period, max_age=hw.max_state_age, lower=lower, upper=upper,
        speed=speed, clock=clock or time.monotonic, boot=boot, measured=measured, channel=ch.state))
    lo, hi, index = command_limits(scenario)
    max_speed, max_acceleration = joint_rate_limits(scenario, initial_state)
    guard = builder.AddNamedSystem("command_guard", CommandGuard(
        lcm=lcm, channel=ch.command, estop_channel=ch.estop, period=hw.control_period, lower=lo, upper=hi,
        max_speed=max_speed, max_acceleration=max_acceleration, joint_index=index,
        following_error=hw.following_error, following_error_time=hw.following_error_time,
        boot=boot or 0, session=new_id() if session is None else session))
    for name in ("robot.state_estimated", "robot.state_valid", "watchdog.status"):
        builder.Connect(watchdog.GetOutputPort(name), guard.GetInputPort(name))
    info = camera_info or scenario_camera_info(scenario)
    check = builder.AddNamedSystem("camera_decoder", CameraDecoder(  # frames come at 30 Hz: 100 Hz is enough
        info.width(), info.height(), lcm=lcm, channel=ch.camera, period=max(hw.control_period, CAMERA_TICK)))
    wrenches = builder.AddNamedSystem("wrench_decoder", WrenchDecoder(hw.control_period, ch.wrenches, lcm=lcm))

    builder.ExportInput(guard.GetInputPort("robot.joint_position_command"), "robot.joint_position_command")
    for e in EFFECTORS:
        builder.ExportOutput(wrenches.GetOutputPort(signals.wrench_measured(e)), signals.wrench_measured(e))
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
    (diagrams/loop_builder.build_loop(hardware=...), apps/hardware.py)."""

    lcm: DrakeLcm  # the LCM the station talks on
    measured: tuple  # (state 57, utime µs[, receipt s]): the first valid state, the controller starts from it
    camera_info: CameraInfo | None = None  # the camera-info channel's intrinsics (None: the scenario's)
    clock: typing.Callable[[], float] | None = None  # the receipt clock (None: monotonic)
    boot: int | None = None  # the robot side's boot id (None: the first state's)
    session: int | None = None  # this controller's session id (None: a random one)


def MakeLinkedHardwareInterface(scenario, link: HardwareLink) -> Diagram:
    """The hardware station the controller diagram is built on: started from the link's first
    measured state and camera intrinsics (diagrams/loop_builder.py)."""
    return MakeHardwareInterface(scenario, initial_state=link.measured[0], lcm=link.lcm,
                                 measured=link.measured, camera_info=link.camera_info, clock=link.clock,
                                 boot=link.boot, session=link.session)
