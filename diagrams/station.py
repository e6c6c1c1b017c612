"""The station: the robot and its world, simulated or its hardware interface, same ports.

Like the manipulation course's MakeHardwareStation: small composable builder functions and
one MakeStation(scenario, ...) whose exported port names do not depend on the variant, so the
controller diagram is wired identically against a simulated or a real robot.

Exported ports:
  input  robot.joint_position_command   22 joint position commands (order: robot_model.JOINTS)
  output robot.state_estimated          [q (7 base quaternion+position, 22 joints), v (6+22)]
  output <eff>.wrench_measured          6 per effector (left_foot, right_foot, left_hand,
                                        right_hand): [torque, force] of the world on the robot
                                        about the effector origin, world frame (the robot's
                                        force-torque sensors; here from the contact results)
  output contact_results                (simulation) the plant's contact results
  output query_object, body_poses       (simulation) for cameras and visualisers
  output sim.plant_positions            (simulation) every position of the plant, for replay
  output sim.disturbance_pull_started   (simulation, with scenario.disturbances) when each
                                        scripted drawer pull started (s; -1 before)
  output head_camera.rgb_image          head RGB-D camera colour image (Rgba8U, rendered when read)
  output head_camera.depth_image        its depth image registered to colour (Depth32F, m)
  input  head_camera.region_of_interest (simulation) [u0, v0, w, h] per scenario tag: render
                                        only these boxes (the tag detector's; unconnected:
                                        whole frames)
"""
from __future__ import annotations

import copy
import logging

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.multibody.parsing import ModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.meshcat import ContactVisualizer, ContactVisualizerParams
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.common.schema import Transform
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import MatrixGain
from pydrake.visualization import ApplyVisualizationConfig

from common import random_streams, signals
from common.errors import UserError
from diagrams.camera import ApplyHeadCamera, ApplyTags, ExportCameraPorts
from diagrams.disturbances import ApplyDisturbances
from diagrams.hardware_station import MakeHardwareInterface
from diagrams.robot_plant import (ApplyRobot, MakeControllerPlant, MakeParser,  # noqa: F401 (re-exported)
                                  initial_robot_positions, parse_guard)
from diagrams.scenario import Scenario, apply_planar_offset, check_randomized_models, draw
from systems.contact_wrenches import EffectorContactWrenches
from systems.robot_model import EFFECTORS, JOINTS

# The floor is a half space (cheapest contact against the soft soles); Drake warns that half
# spaces take no part in deformable contact, and this project has no deformable bodies.
# Meshcat does not draw half spaces either; the floor has a box for its visual.
_QUIET = ("half spaces are not currently supported for deformable", "does not display HalfSpace")
logging.getLogger("drake").addFilter(lambda record: not any(q in record.getMessage() for q in _QUIET))


def SampleScene(scenario: Scenario, seed: int) -> dict:
    """Draws this episode's randomised offsets: {model or effector: offset array}, from the
    seed's scene stream (common/random_streams.py)."""
    rng = random_streams.generator(seed, random_streams.SCENE)
    draws = {}
    for r in scenario.randomization:
        draws[r.model] = draw(rng, inner=r.in_distribution, outer=r.out_of_distribution,
                              distribution=scenario.distribution)
    for e in scenario.effector_start:
        draws[e.effector] = draw(rng, inner=e.in_distribution, outer=e.out_of_distribution,
                                 distribution=scenario.distribution)
    return draws


def ApplySceneDirectives(scenario: Scenario, plant: MultibodyPlant, parser: Parser, draws: dict):
    """Adds the scene models, welds offset by this episode's draws (free bodies later)."""
    directives, welded = [], set()
    for d in scenario.directives:
        if d.add_weld is not None:
            child_model = d.add_weld.child.split("::")[0]
            if child_model in draws:
                d = copy.deepcopy(d)  # the scenario's own directive stays undrawn (replay redraws it)
                X = d.add_weld.X_PC.GetDeterministicValue()
                d.add_weld.X_PC = Transform(apply_planar_offset(X, draws[child_model]))
                welded.add(child_model)
        directives.append(d)
    # Drake warns that half-space floors take no part in deformable contact; we have none.
    parse_guard("scenario directives", lambda: ProcessModelDirectives(
        ModelDirectives(directives=directives), plant, parser))
    # models added by nested directives are known only now (validate_scenario checks the rest)
    check_randomized_models(scenario, [plant.GetModelInstanceName(ModelInstanceIndex(i))
                                       for i in range(plant.num_model_instances())])
    for name, offset in draws.items():
        if name in welded or not plant.HasModelInstanceNamed(name):
            continue  # effector offsets and welded models are handled elsewhere
        for body_index in plant.GetBodyIndices(plant.GetModelInstanceByName(name)):
            body = plant.get_body(body_index)
            plant.SetDefaultFloatingBaseBodyPose(body, apply_planar_offset(plant.GetDefaultFloatingBaseBodyPose(body), offset))


def ApplySceneJointPositions(scenario: Scenario, plant: MultibodyPlant) -> None:
    for scoped, value in scenario.scene_joint_positions.items():
        model, _, name = scoped.rpartition("::")
        if not model or not plant.HasModelInstanceNamed(model) or \
                not plant.HasJointNamed(name, plant.GetModelInstanceByName(model)):
            raise UserError(f"scene_joint_positions: no joint {scoped!r} (expected 'model::joint')")
        joint = plant.GetJointByName(name, plant.GetModelInstanceByName(model))
        joint.set_default_positions([value])


# Contact forces drawn at a scale that stays in view: Drake's default (10 N per metre) draws
# the feet's ~500 N each 50 m long, up through the head and off the page. At 2,000 N per
# metre the robot's weight (~980 N) is under half a metre; a hand's support (~100 N) 5 cm.
CONTACT_NEWTONS_PER_METRE = 2000.0
CONTACT_NEWTON_METRES_PER_METRE = 200.0


def ApplyVisualization(scenario: Scenario, builder: DiagramBuilder, plant: MultibodyPlant,
                       meshcat: Meshcat) -> None:
    """Drake's visualisation of the scenario (scenario.visualization), its contact forces
    drawn at CONTACT_NEWTONS_PER_METRE."""
    config = copy.copy(scenario.visualization)
    contacts, config.publish_contacts = config.publish_contacts, False
    ApplyVisualizationConfig(config, builder, meshcat=meshcat)
    if contacts:
        ContactVisualizer.AddToBuilder(builder, plant, meshcat, ContactVisualizerParams(
            newtons_per_meter=CONTACT_NEWTONS_PER_METRE, newton_meters_per_meter=CONTACT_NEWTON_METRES_PER_METRE))


def MakeStation(scenario: Scenario, *, meshcat: Meshcat | None = None, hardware: bool = False,
                seed: int | None = None) -> Diagram:
    """Builds the station diagram; the same exported port names for sim and hardware.

    .. pydrake_system::

        name: station
        input_ports:
        - robot.joint_position_command
        - head_camera.region_of_interest (simulation)
        output_ports:
        - robot.state_estimated
        - left_foot.wrench_measured
        - right_foot.wrench_measured
        - left_hand.wrench_measured
        - right_hand.wrench_measured
        - head_camera.rgb_image
        - head_camera.depth_image
        - contact_results (simulation)
        - query_object (simulation)
        - body_poses (simulation)
        - sim.plant_positions (simulation)

    The ports' sizes, frames and units are in this module's docstring; a scenario camera
    other than the head camera adds its own `<camera>.rgb_image` and `<camera>.depth_image`.

    Args:
        scenario: the task's scenario (robot, scene directives, tags, cameras, plant config).
        meshcat: Drake's Meshcat to draw the simulated station in (scenario.visualization),
            or None. Unused by the hardware station.
        hardware: True for the hardware-interface station over LCM at scenario.lcm_url
            (diagrams/hardware_station.py), False for the simulation.
        seed: the scene seed of the randomised poses (None: scenario.random_seed).
    """
    seed = scenario.random_seed if seed is None else seed
    if hardware:
        return _MakeHardwareStation(scenario)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    parser = MakeParser(plant)
    robot = ApplyRobot(scenario, plant, parser)
    draws = SampleScene(scenario, seed)
    ApplySceneDirectives(scenario, plant, parser, draws)
    ApplyTags(scenario, plant)
    plant.Finalize()
    q0 = initial_robot_positions(plant, robot, scenario)
    plant.SetDefaultPositions(robot, q0)
    ApplySceneJointPositions(scenario, plant)

    _ExportJointCommandInput(builder, plant, robot)
    builder.ExportOutput(plant.get_state_output_port(robot), "robot.state_estimated")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    # The effectors' force-torque "sensors": contact wrenches from the contact results, on the
    # same <eff>.wrench_measured ports as the hardware station's.
    wrenches = builder.AddNamedSystem("contact_wrenches", EffectorContactWrenches(plant, scene_graph, robot))
    builder.Connect(plant.get_contact_results_output_port(), wrenches.GetInputPort("contact_results"))
    builder.Connect(plant.get_body_poses_output_port(), wrenches.GetInputPort("body_poses"))
    for eff in EFFECTORS:
        builder.ExportOutput(wrenches.GetOutputPort(signals.wrench_measured(eff)), signals.wrench_measured(eff))
    # Every position of the simulated world (robot, boxes, drawers), for recording and replay.
    positions = builder.AddNamedSystem("plant_positions", MatrixGain(
        np.hstack([np.eye(plant.num_positions()), np.zeros((plant.num_positions(), plant.num_velocities()))])))
    builder.Connect(plant.get_state_output_port(), positions.get_input_port())
    builder.ExportOutput(positions.get_output_port(), "sim.plant_positions")
    ApplyDisturbances(scenario, builder, plant)
    ExportCameraPorts(builder, ApplyHeadCamera(scenario, builder, plant, scene_graph))
    if meshcat is not None:
        ApplyVisualization(scenario, builder, plant, meshcat)
    diagram = builder.Build()
    diagram.set_name("station")
    return diagram


def _MakeHardwareStation(scenario: Scenario) -> Diagram:
    """The hardware-interface station, its state estimate starting in the initial posture."""
    plant = MakeControllerPlant(scenario)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, initial_robot_positions(plant, plant.GetModelInstanceByName("talos"), scenario))
    return MakeHardwareInterface(scenario, initial_state=plant.GetPositionsAndVelocities(context))


def _ExportJointCommandInput(builder: DiagramBuilder, plant: MultibodyPlant, robot) -> None:
    """Position commands in (robot_model.JOINTS order), desired state [q_d, v_d = 0] to the
    plant's PD actuators (in the plant's actuator order)."""
    n = len(JOINTS)
    actuator_joints = [plant.get_joint_actuator(i).joint().name() for i in plant.GetJointActuatorIndices(robot)]
    order = [JOINTS.index(name) for name in actuator_joints]
    D = np.zeros((2 * n, n))
    D[np.arange(n), order] = 1.0
    to_desired = builder.AddNamedSystem("joint_command_to_desired_state", MatrixGain(D))
    builder.Connect(to_desired.get_output_port(), plant.get_desired_state_input_port(robot))
    builder.ExportInput(to_desired.get_input_port(), "robot.joint_position_command")


def station_plant(station: Diagram) -> MultibodyPlant:
    return station.GetSubsystemByName("plant")
