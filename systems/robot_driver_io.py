"""The simulated robot driver's LCM ends (diagrams/robot_driver.py, docs/hardware.md).

The robot's side of the hardware-interface protocol (systems/lcm_robot_interface.py): the
driver publishes the state estimate and the force-torque wrenches, stamped with the robot's
clock (`utime` = its simulated time), and the camera intrinsics; it takes the joint
commands, holding its own posture-hold command until the first valid one arrives (what a
robot's firmware does when no controller is connected).
"""
from __future__ import annotations

import logging

import numpy as np
from drake import lcmt_robot_state
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from systems.lcm_robot_interface import (STATE_NAMES, check_named_message, encode_camera_info,
                                         encode_state, encode_wrenches)
from systems.robot_model import EFFECTORS, JOINTS

log = logging.getLogger(__name__)


def utime_of(context) -> int:
    """The context's time as an LCM utime (µs)."""
    return int(round(context.get_time() * 1e6))


class CommandReceiver(LeafSystem):
    """Input lcmt_robot_state (abstract, the command channel). Output
    robot.joint_position_command (22): the last valid command, `hold` until the first;
    commands.status (2: [commands received, commands rejected]). Checked every `period`;
    a command that lacks a joint or is not finite is rejected and logged."""

    def __init__(self, hold: np.ndarray, *, period: float, channel: str = "TALOS_COMMAND"):
        super().__init__()
        self._channel = channel
        n = len(JOINTS)
        self.DeclareAbstractInputPort("lcmt_robot_state", AbstractValue.Make(lcmt_robot_state()))
        # [command (22), utime of the last message looked at, received, rejected]
        self._x = self.DeclareDiscreteState(np.concatenate([np.asarray(hold, float), [-1.0, 0.0, 0.0]]))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort("robot.joint_position_command", n,
                                     lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).value()[:n]),
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("commands.status", 2,
                                     lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).value()[n + 1:]),
                                     prerequisites_of_calc={self.xd_ticket()})

    def _update(self, context, discrete_state):
        n = len(JOINTS)
        x = np.array(context.get_discrete_state(self._x).value())
        msg = self.get_input_port().Eval(context)
        if (msg.num_joints or msg.utime) and msg.utime != x[n]:  # a new message
            x[n] = msg.utime
            q, why = check_named_message(msg, JOINTS, self._channel)
            if q is None:
                x[n + 2] += 1
                log.warning("robot driver: rejected %s (%s); holding the last command", self._channel, why)
            else:
                x[:n], x[n + 1] = q, x[n + 1] + 1
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)


class StatePublisher(LeafSystem):
    """Inputs robot.state (57) and <effector>.wrench_measured (6 each). Publishes them every
    `period` on the state and wrench channels of `lcm`, stamped with the robot's clock, until
    `silent_after` s (None: never silent; a dropped link for the watchdog's tests)."""

    def __init__(self, *, lcm, period: float, state_channel: str, wrench_channel: str,
                 silent_after: float | None = None):
        super().__init__()
        self._lcm, self._channels = lcm, (state_channel, wrench_channel)
        self._silent_after = np.inf if silent_after is None else float(silent_after)
        self._state = self.DeclareVectorInputPort("robot.state", len(STATE_NAMES))
        self._wrench = {e: self.DeclareVectorInputPort(f"{e}.wrench_measured", 6) for e in EFFECTORS}
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)

    def _publish(self, context):
        if context.get_time() >= self._silent_after - 1e-9:
            return
        utime = utime_of(context)
        wrenches = {e: port.Eval(context) for e, port in self._wrench.items()}
        self._lcm.Publish(self._channels[0], encode_state(self._state.Eval(context), utime).encode())
        self._lcm.Publish(self._channels[1], encode_wrenches(wrenches, utime).encode())


class CameraInfoPublisher(LeafSystem):
    """Publishes the camera's intrinsics (a CameraInfo) on `channel` every `period`, as a
    camera driver does (a late subscriber gets them within a period)."""

    def __init__(self, *, lcm, channel: str, info, period: float):
        super().__init__()
        self._lcm, self._channel, self._info = lcm, channel, info
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)

    def _publish(self, context):
        self._lcm.Publish(self._channel, encode_camera_info(self._info, utime_of(context)).encode())
