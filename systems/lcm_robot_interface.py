"""Message translators of the hardware-interface station (LCM), same ports as the simulation.

Protocol (Drake's lcmtypes, so no message compilation is needed):
- `TALOS_STATE` (lcmt_robot_state) from the robot's state estimator: one entry per
  coordinate, named `q:<name>` for the 29 positions (base_qw, base_qx, base_qy, base_qz,
  base_x, base_y, base_z, then the joints) and `v:<name>` for the 28 velocities (base_wx,
  base_wy, base_wz, base_vx, base_vy, base_vz, then the joints). Matching is by name, so the
  sender's order does not matter; a message missing a coordinate is an error naming it.
- `TALOS_COMMAND` (lcmt_robot_state): the 22 joint position commands, named as the joints.
- `TALOS_WRENCHES` (lcmt_robot_state) from the robot's force-torque sensors: 24 entries
  named `<effector>:<tx|ty|tz|fx|fy|fz>` (WRENCH_NAMES), the wrench applied by the world on
  the robot about the effector frame's origin, in the world frame (the simulation's
  EffectorContactWrenches convention); an effector without a sensor sends zeros.
"""
from __future__ import annotations

import numpy as np
from drake import lcmt_robot_state
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from systems.robot_model import EFFECTORS, JOINTS

BASE_Q = ["base_qw", "base_qx", "base_qy", "base_qz", "base_x", "base_y", "base_z"]
BASE_V = ["base_wx", "base_wy", "base_wz", "base_vx", "base_vy", "base_vz"]
STATE_NAMES = [f"q:{n}" for n in BASE_Q + JOINTS] + [f"v:{n}" for n in BASE_V + JOINTS]
WRENCH_NAMES = [f"{e}:{c}" for e in EFFECTORS for c in ("tx", "ty", "tz", "fx", "fy", "fz")]


def encode_state(x: np.ndarray, utime: int = 0) -> lcmt_robot_state:
    """A robot state vector (the station's robot.state_estimated layout) as a message."""
    msg = lcmt_robot_state()
    msg.utime = int(utime)
    msg.num_joints = len(STATE_NAMES)
    msg.joint_name = list(STATE_NAMES)
    msg.joint_position = [float(v) for v in x]
    return msg


def _decode(msg: lcmt_robot_state, names: list, channel: str, what: str) -> np.ndarray:
    index = {name: k for k, name in enumerate(msg.joint_name)}
    missing = [n for n in names if n not in index]
    if missing:
        raise ValueError(f"{channel} message lacks {missing[:3]}{'...' if len(missing) > 3 else ''}: "
                         f"expected {what}")
    return np.array([msg.joint_position[index[n]] for n in names])


def decode_state(msg: lcmt_robot_state) -> np.ndarray:
    return _decode(msg, STATE_NAMES, "TALOS_STATE",
                   "every coordinate named as in systems/lcm_robot_interface.STATE_NAMES")


def encode_wrenches(wrenches: dict, utime: int = 0) -> lcmt_robot_state:
    """{effector: 6-vector [torque, force]} as a TALOS_WRENCHES message."""
    msg = lcmt_robot_state()
    msg.utime = int(utime)
    msg.num_joints = len(WRENCH_NAMES)
    msg.joint_name = list(WRENCH_NAMES)
    msg.joint_position = [float(v) for e in EFFECTORS for v in np.asarray(wrenches.get(e, np.zeros(6)))]
    return msg


class WrenchDecoder(LeafSystem):
    """Input lcmt_robot_state (abstract, TALOS_WRENCHES). Outputs <effector>.wrench_measured
    (6 each). Zero until the first message arrives."""

    def __init__(self):
        super().__init__()
        self.DeclareAbstractInputPort("lcmt_robot_state", AbstractValue.Make(lcmt_robot_state()))
        for k, e in enumerate(EFFECTORS):
            self.DeclareVectorOutputPort(f"{e}.wrench_measured", 6,
                                         lambda c, o, k=k: o.SetFromVector(self._wrenches(c)[6 * k:6 * k + 6]))

    def _wrenches(self, context) -> np.ndarray:
        msg = self.get_input_port().Eval(context)
        if msg.num_joints == 0:
            return np.zeros(len(WRENCH_NAMES))
        return _decode(msg, WRENCH_NAMES, "TALOS_WRENCHES",
                       "a [torque, force] per effector named as in systems/lcm_robot_interface.WRENCH_NAMES")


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
