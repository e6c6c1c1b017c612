"""Facts about the derived Talos model (models/talos/talos.sdf) shared by the systems.

A plain module (no Drake system): names of the controlled joints, the effectors and their
frames, the joint stiffness of the position controller, the standing posture.
"""
from __future__ import annotations

import os
import typing

import numpy as np

from common import signals

MODELS_DIR = os.path.normpath(os.path.join(os.path.dirname(__file__), "..", "models"))
PACKAGE_XML = os.path.join(MODELS_DIR, "package.xml")

LEG_JOINTS = [f"leg_{s}_{i}_joint" for s in ("left", "right") for i in range(1, 7)]
TORSO_JOINTS = ["torso_1_joint", "torso_2_joint"]
ARM_JOINTS = [f"arm_{s}_{i}_joint" for s in ("left", "right") for i in range(1, 5)]
# The 22 position-controlled joints, in the order of every joint vector of the project.
JOINTS = LEG_JOINTS + TORSO_JOINTS + ARM_JOINTS

# Effector name -> (frame of the model, contact kind). Plane contacts carry a 6-D wrench,
# point contacts a 3-D force (docs/architecture.md §Robot model, docs/seiko.md).
EFFECTORS = {
    "left_foot": ("left_sole_link", "plane"),
    "right_foot": ("right_sole_link", "plane"),
    "left_hand": ("left_hand_tool", "point"),
    "right_hand": ("right_hand_ball", "point"),
}
HAND_EFFECTORS = signals.HANDS
# Effectors that may switch contact in these tasks (the left hand only manipulates).
CONTACT_EFFECTORS = signals.SUPPORT_HANDS
BALL_RADIUS = 0.05  # m, radius of the right ball hand (tools/derive_talos.py)


class RobotSizes(typing.NamedTuple):
    """Vector sizes of the robot-only plant: positions (base quaternion wxyz, base position,
    joints), velocities (base [w, v], joints), state = [q; v], and the controlled joints."""

    nq: int
    nv: int
    nx: int
    joints: int


def robot_sizes(plant) -> RobotSizes:
    """The sizes of `plant`, checked against JOINTS: the one place the SEIKO systems get
    their port and state sizes from (a floating base and the 22 JOINTS: 29, 28, 57)."""
    nq, nv = plant.num_positions(), plant.num_velocities()
    if (nq, nv) != (7 + len(JOINTS), 6 + len(JOINTS)):
        raise ValueError(f"expected the robot-only plant (a floating base and {len(JOINTS)} joints), "
                         f"got {nq} positions and {nv} velocities")
    return RobotSizes(nq, nv, nq + nv, len(JOINTS))


def joint_stiffness(joint: str) -> float:
    """Position-control stiffness (Nm/rad) = SEIKO's joint flexibility model (docs/architecture.md §Robot model)."""
    if joint.startswith("leg"):
        return 5000.0
    if joint.startswith("torso"):
        return 10000.0
    return {"1": 10000.0, "2": 10000.0, "3": 5000.0, "4": 10000.0}[joint.split("_")[2]]


STIFFNESS = np.array([joint_stiffness(j) for j in JOINTS])

# Talos "half-sitting" posture (from talos_data's SRDF), the reset posture of every task.
HALF_SITTING = {
    "leg_left_3_joint": -0.411354, "leg_left_4_joint": 0.859395,
    "leg_left_5_joint": -0.448041, "leg_left_6_joint": -0.001708,
    "leg_right_3_joint": -0.411354, "leg_right_4_joint": 0.859395,
    "leg_right_5_joint": -0.448041, "leg_right_6_joint": -0.001708,
    "torso_2_joint": 0.006761,
    "arm_left_1_joint": 0.25847, "arm_left_2_joint": 0.173046,
    "arm_left_3_joint": -0.0002, "arm_left_4_joint": -0.525366,
    "arm_right_1_joint": -0.25847, "arm_right_2_joint": -0.173046,
    "arm_right_3_joint": 0.0002, "arm_right_4_joint": -0.525366,
}
