"""The robot model alone: its parser, its plant and its initial positions.

The station adds the robot with these; the controllers (SEIKO, the tag detector) read a
robot-only plant, the model a controller on the real robot has (docs/architecture.md §Robot
model): SharedControllerPlant, parsed once per process, or MakeControllerPlant, a new one.
"""
from __future__ import annotations

import functools

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from common.errors import UserError
from diagrams.scenario import RobotConfig, Scenario
from systems.robot_model import JOINTS, PACKAGE_XML


def MakeParser(plant: MultibodyPlant) -> Parser:
    """A parser that knows the project's models package (package://multisupport_models)."""
    parser = Parser(plant)
    parser.package_map().AddPackageXml(PACKAGE_XML)
    # a model's warnings are its errors (an invalid inertia is only a warning, and Drake
    # would simulate a placeholder mass instead of the one the model gives)
    parser.SetStrictParsing()
    return parser


def parse_guard(what: str, fn):
    """Turns Drake's parsing errors (missing file, bad XML) into one line naming the file."""
    try:
        return fn()
    except RuntimeError as e:
        msg = " ".join(str(e).split()).removeprefix("error: ")
        raise UserError(f"cannot load {what}: {msg}") from None


def ApplyRobot(scenario: Scenario, plant: MultibodyPlant, parser: Parser):
    """Adds the robot; returns its model instance."""
    (robot,) = parse_guard(scenario.robot.model, lambda: parser.AddModels(url=scenario.robot.model))
    missing = [j for j in JOINTS if not plant.HasJointNamed(j, robot)]
    if missing:
        raise UserError(f"robot model {scenario.robot.model!r} lacks joints {missing}")
    return robot


def initial_robot_positions(plant: MultibodyPlant, robot, scenario: Scenario) -> np.ndarray:
    """Robot q (base + joints) in the initial posture with both soles flat on z = 0."""
    context = plant.CreateDefaultContext()
    for name in scenario.robot.initial_posture:
        if not plant.HasJointNamed(name, robot):
            raise UserError(f"robot.initial_posture names an unknown joint {name!r}")
    for j in JOINTS:
        plant.GetJointByName(j, robot).set_angle(context, scenario.robot.initial_posture.get(j, 0.0))
    x, y, yaw = scenario.robot.base_xy_yaw
    base = plant.GetBodyByName("base_link", robot)
    X_WB = RigidTransform(RollPitchYaw(0, 0, np.deg2rad(yaw)), [x, y, 0.0])
    plant.SetFreeBodyPose(context, base, X_WB)
    sole = plant.GetFrameByName("left_sole_link", robot).CalcPoseInWorld(context)
    X_WB.set_translation(X_WB.translation() - [0, 0, sole.translation()[2]])
    plant.SetFreeBodyPose(context, base, X_WB)
    return plant.GetPositions(context, robot)


def MakeControllerPlant(scenario: Scenario) -> MultibodyPlant:
    """The robot alone (no scene), for the controllers' kinematics and dynamics: a new plant,
    the caller's own to change (default positions, added frames)."""
    plant = MultibodyPlant(0.0)
    ApplyRobot(scenario, plant, MakeParser(plant))
    plant.Finalize()
    return plant


def SharedControllerPlant(scenario: Scenario) -> MultibodyPlant:
    """The robot-only plant of `scenario.robot.model`, parsed once per process and shared by
    the systems of every loop built in it (SEIKO's two, the tag detector, the start poses).
    A finalized plant is only read by them, each through a Context of its own, so sharing it
    changes no result; parsing Talos costs ~0.1 s, five times per closed loop, so an
    evaluation worker parsed it five times per trial (docs/performance.md §Building and
    freeing a loop).
    Never change it: a caller that needs to, makes its own with MakeControllerPlant."""
    return _shared_plant(scenario.robot.model)


@functools.lru_cache(maxsize=4)
def _shared_plant(model: str) -> MultibodyPlant:
    return MakeControllerPlant(Scenario(robot=RobotConfig(model=model)))
