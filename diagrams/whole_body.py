"""Builder of the whole-body low level: SEIKO retargeting + SEIKO controller on a station.

    AddWholeBodyController(builder, station, scenario, *, retarget_params=None,
                           controller_params=None, reset_posture=None) -> WholeBody

adds to `builder` (which already holds `station`, a MakeStation diagram, simulated or
hardware: only the ports both export are used):
  - `seiko_retargeting`   SeikoRetargeting (systems/seiko/system.py)
  - `seiko_controller`    SeikoController  (systems/seiko_controller.py)
and wires the station's `<eff>.wrench_measured` -> controller (and the contact effectors'
-> retargeting), retargeting -> controller -> station's `robot.joint_position_command`,
station's `robot.state_estimated` -> both. The command
inputs of the retargeting (`left_hand.pose_command`, `right_hand.pose_command`,
`right_hand.contact_command`) are left for the caller to connect (unconnected = hold).
"""
from __future__ import annotations

import dataclasses as dc

from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from common import signals
from diagrams.robot_plant import SharedControllerPlant, initial_robot_positions
from diagrams.station import MakeStation
from systems.pose_command_source import PoseCommandSource
from systems.robot_model import CONTACT_EFFECTORS, EFFECTORS, HAND_EFFECTORS
from systems.seiko_controller import SeikoController, SeikoControllerParams
from systems.seiko.params import SeikoParams
from systems.seiko.system import SeikoRetargeting


@dc.dataclass
class WholeBody:
    retargeting: SeikoRetargeting
    controller: SeikoController

    def initial_hand_poses(self) -> dict:
        """The hands' pose commands of the initial retargeting state (7 each)."""
        return {e: v.copy() for e, v in self.retargeting.default_state().last_command.items()}


def AddWholeBodyController(builder: DiagramBuilder, station: Diagram, scenario, *,
                           retarget_params: SeikoParams | None = None,
                           controller_params: SeikoControllerParams | None = None,
                           reset_posture: dict | None = None, tick: float | None = None) -> WholeBody:
    """Adds SEIKO's retargeting and controller to `builder` and wires them to `station`.

    .. pydrake_system::

        name: seiko_retargeting
        input_ports:
        - robot_state
        - left_hand.pose_command
        - right_hand.pose_command
        - right_hand.contact_command
        - right_hand.wrench_measured
        output_ports:
        - <effector>.contact_state
        - <effector>.contact_phase
        - <effector>.pose_retargeted
        - <effector>.wrench_planned
        - robot.positions_retargeted
        - joint_positions_retargeted
        - joint_torques_planned
        - contact_states
        - status

    .. pydrake_system::

        name: seiko_controller
        input_ports:
        - robot_state
        - robot.positions_retargeted
        - joint_torques_planned
        - contact_states
        - <effector>.wrench_planned
        - <effector>.wrench_measured
        output_ports:
        - robot.joint_position_command

    <effector> is each of left_foot, right_foot, left_hand, right_hand. Every input is
    connected here except the retargeting's pose and contact commands,
    which the caller connects (unconnected: hold); see this module's docstring and
    docs/seiko.md.

    Args:
        builder: the builder that already holds `station`.
        station: a MakeStation diagram, simulated or hardware (only the ports both export).
        scenario: the task's scenario (robot model, initial posture, SEIKO weights, time step).
        retarget_params: SEIKO's retargeting parameters (default: the scenario's weights at
            one tick per plant step).
        controller_params: the controller's parameters (default: at the retargeting's dt).
        reset_posture: joint name -> rad, the posture SEIKO is pulled toward (default: the
            scenario's initial posture).
        tick: SEIKO's period (s), the station's: None for one tick per plant step (the
            simulated station); the hardware station's is scenario.hardware.control_period.
    Returns the WholeBody (retargeting, controller).
    """
    # The robot model alone: the station may be the hardware one, which holds no plant.
    plant = SharedControllerPlant(scenario)
    q0 = initial_robot_positions(plant, plant.GetModelInstanceByName("talos"), scenario)
    # One tick per plant step in simulation (the plant samples its command once per step).
    rp = retarget_params or SeikoParams(dt=tick or scenario.plant_config.time_step, **dc.asdict(scenario.seiko))
    cp = controller_params or SeikoControllerParams(dt=rp.dt)
    posture = dict(scenario.robot.initial_posture) if reset_posture is None else reset_posture
    retarget = builder.AddNamedSystem("seiko_retargeting", SeikoRetargeting(
        plant, q0, rp, posture))
    controller = builder.AddNamedSystem("seiko_controller", SeikoController(plant, cp))
    state = station.GetOutputPort("robot.state_estimated")
    builder.Connect(state, retarget.GetInputPort("robot_state"))
    builder.Connect(state, controller.GetInputPort("robot_state"))
    for name in ("robot.positions_retargeted", "joint_torques_planned", "contact_states", "effector_jacobians"):
        builder.Connect(retarget.GetOutputPort(name), controller.GetInputPort(name))
    for e in EFFECTORS:
        builder.Connect(retarget.GetOutputPort(f"{e}.wrench_planned"), controller.GetInputPort(f"{e}.wrench_planned"))
        builder.Connect(station.GetOutputPort(signals.wrench_measured(e)), controller.GetInputPort(signals.wrench_measured(e)))
    for e in CONTACT_EFFECTORS:
        builder.Connect(station.GetOutputPort(signals.wrench_measured(e)), retarget.GetInputPort(signals.wrench_measured(e)))
    builder.Connect(controller.GetOutputPort("robot.joint_position_command"),
                    station.GetInputPort("robot.joint_position_command"))
    return WholeBody(retarget, controller)


def build_whole_body(scenario, *, seed=None, meshcat=None, retarget_params=None, controller_params=None,
                     sway: dict | None = None, log_period: float | None = None):
    """Station + SEIKO + a PoseCommandSource holding the initial hand poses (the SEIKO
    bench's and tests' command source, settable between steps). Returns (diagram, parts)
    with parts a dict of the station, the WholeBody systems, the source and the loggers
    (when log_period is set)."""
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario, meshcat=meshcat, seed=seed))
    wb = AddWholeBodyController(builder, station, scenario, retarget_params=retarget_params,
                                controller_params=controller_params)
    source = builder.AddNamedSystem("pose_commands", PoseCommandSource(wb.initial_hand_poses(), sway=sway))
    for h in HAND_EFFECTORS:
        builder.Connect(source.GetOutputPort(signals.pose_command(h)), wb.retargeting.GetInputPort(signals.pose_command(h)))
    for e in CONTACT_EFFECTORS:
        builder.Connect(source.GetOutputPort(signals.contact_command(e)),
                        wb.retargeting.GetInputPort(signals.contact_command(e)))
    logs = {}
    if log_period:
        logs["state"] = LogVectorOutput(station.GetOutputPort("robot.state_estimated"), builder, log_period)
        for e in EFFECTORS:
            logs[f"{e}.wrench"] = LogVectorOutput(station.GetOutputPort(signals.wrench_measured(e)), builder, log_period)
            logs[f"{e}.wrench_planned"] = LogVectorOutput(wb.retargeting.GetOutputPort(f"{e}.wrench_planned"),
                                                          builder, log_period)
        logs["status"] = LogVectorOutput(wb.retargeting.GetOutputPort("status"), builder, log_period)
        logs["positions_retargeted"] = LogVectorOutput(
            wb.retargeting.GetOutputPort("robot.positions_retargeted"), builder, log_period)
    diagram = builder.Build()
    return diagram, {"station": station, "whole_body": wb, "source": source, "logs": logs}
