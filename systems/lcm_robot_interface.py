"""Message translators of the hardware-interface station (LCM), same ports as the simulation.

Protocol (Drake's lcmtypes, so no message compilation is needed):
- `TALOS_STATE` (lcmt_robot_state) from the robot's state estimator: one entry per
  coordinate, named `q:<name>` for the 29 positions (base_qw, base_qx, base_qy, base_qz,
  base_x, base_y, base_z, then the joints) and `v:<name>` for the 28 velocities (base_wx,
  base_wy, base_wz, base_vx, base_vy, base_vz, then the joints). Matching is by name, so the
  sender's order does not matter; a message missing a coordinate is an error naming it.
- `TALOS_COMMAND` (lcmt_robot_state): the 22 joint position commands, named as the joints.
"""
from __future__ import annotations

import numpy as np
from drake import lcmt_robot_state
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from systems.robot_model import JOINTS

BASE_Q = ["base_qw", "base_qx", "base_qy", "base_qz", "base_x", "base_y", "base_z"]
BASE_V = ["base_wx", "base_wy", "base_wz", "base_vx", "base_vy", "base_vz"]
STATE_NAMES = [f"q:{n}" for n in BASE_Q + JOINTS] + [f"v:{n}" for n in BASE_V + JOINTS]


def encode_state(x: np.ndarray, utime: int = 0) -> lcmt_robot_state:
    """A robot state vector (the station's robot.state_estimated layout) as a message."""
    msg = lcmt_robot_state()
    msg.utime = int(utime)
    msg.num_joints = len(STATE_NAMES)
    msg.joint_name = list(STATE_NAMES)
    msg.joint_position = [float(v) for v in x]
    return msg


def decode_state(msg: lcmt_robot_state) -> np.ndarray:
    index = {name: k for k, name in enumerate(msg.joint_name)}
    missing = [n for n in STATE_NAMES if n not in index]
    if missing:
        raise ValueError(f"TALOS_STATE message lacks {missing[:3]}{'...' if len(missing) > 3 else ''}: "
                         f"expected every coordinate named as in systems/lcm_robot_interface.STATE_NAMES")
    return np.array([msg.joint_position[index[n]] for n in STATE_NAMES])


class RobotStateDecoder(LeafSystem):
    """Input lcmt_robot_state (abstract). Output robot.state_estimated (57).
    Holds the initial state until the first message arrives (utime 0 = no message yet)."""

    def __init__(self, initial_state: np.ndarray):
        super().__init__()
        self._initial = np.asarray(initial_state, float)
        self.DeclareAbstractInputPort("lcmt_robot_state", AbstractValue.Make(lcmt_robot_state()))
        self.DeclareVectorOutputPort("robot.state_estimated", len(STATE_NAMES), self._calc)

    def _calc(self, context, output):
        msg = self.get_input_port().Eval(context)
        output.SetFromVector(self._initial if msg.num_joints == 0 else decode_state(msg))


class JointCommandEncoder(LeafSystem):
    """Input robot.joint_position_command (22). Output lcmt_robot_state (abstract)."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorInputPort("robot.joint_position_command", len(JOINTS))
        self.DeclareAbstractOutputPort("lcmt_robot_state", lambda: AbstractValue.Make(lcmt_robot_state()), self._calc)

    def _calc(self, context, output):
        q = self.get_input_port().Eval(context)
        msg = lcmt_robot_state()
        msg.utime = int(context.get_time() * 1e6)
        msg.num_joints = len(JOINTS)
        msg.joint_name = list(JOINTS)
        msg.joint_position = [float(v) for v in q]
        output.set_value(msg)
