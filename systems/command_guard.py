"""The command guard: the last system before TALOS_COMMAND (docs/hardware.md §Safety).

It applies to the FINAL joint command, after SEIKO's flexibility and damping offsets:
- nothing is published before the first valid state (`robot.state_valid`); the first
  command starts from the measured joints and moves toward the controller's by the step limit;
- while the state is invalid (stale, malformed) the last published command is held;
- a non-finite command is rejected (logged, counted) and the last one held;
- the joint position limits (with a margin) and a per-tick step limit clamp every command;
- an e-stop message (entry `estop` >= 0.5, or a non-finite one) freezes the command for the
  rest of the run (latched: restarting the controller is the reset).
The held or frozen command keeps being published every period, a heartbeat for the robot.
"""
from __future__ import annotations

import logging

import numpy as np
from drake import lcmt_robot_state
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from systems.lcm_robot_interface import ESTOP_NAME, encode_command
from systems.robot_model import JOINTS

log = logging.getLogger(__name__)

GUARD_FIELDS = ("started", "estop", "holding", "commands_sent", "commands_rejected", "first_command_step_rad")
_G = {name: k for k, name in enumerate(GUARD_FIELDS)}


def estop_requested(msg: lcmt_robot_state) -> bool:
    """An e-stop message asks to stop when its `estop` entry is >= 0.5 or not finite."""
    if msg.num_joints == 0 or ESTOP_NAME not in msg.joint_name:
        return False
    value = msg.joint_position[list(msg.joint_name).index(ESTOP_NAME)]
    return not np.isfinite(value) or value >= 0.5


class CommandGuard(LeafSystem):
    """Inputs robot.joint_position_command (22), robot.state_estimated (57), robot.state_valid
    (1), estop (abstract lcmt_robot_state). Outputs robot.joint_position_command_sent (22:
    what is published) and command_guard.status (GUARD_FIELDS). Publishes the command on
    `channel` of `lcm` every `period` once started (see the module docstring).

    lower, upper: the joints' position limits (rad, JOINTS order), margin already applied;
    max_step: rad per period; joint_index: where each of JOINTS is in the state vector."""

    def __init__(self, *, lcm, channel: str, period: float, lower, upper, max_step: float, joint_index):
        super().__init__()
        self._joint_index = np.asarray(joint_index, int)
        self._lcm, self._channel = lcm, channel
        self._lo, self._hi = np.asarray(lower, float), np.asarray(upper, float)
        self._max_step = float(max_step)
        n = len(JOINTS)
        self._cmd_in = self.DeclareVectorInputPort("robot.joint_position_command", n)
        self._state_in = self.DeclareVectorInputPort("robot.state_estimated", 7 + n + 6 + n)
        self._valid_in = self.DeclareVectorInputPort("robot.state_valid", 1)
        self._estop_in = self.DeclareAbstractInputPort("estop", AbstractValue.Make(lcmt_robot_state()))
        self._x = self.DeclareDiscreteState(np.zeros(n + len(GUARD_FIELDS)))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)  # a publish on demand (tests, tools)
        tickets = {self.xd_ticket()}
        self.DeclareVectorOutputPort("robot.joint_position_command_sent", n,
                                     lambda c, o: o.SetFromVector(self._xd(c)[:n]), prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("command_guard.status", len(GUARD_FIELDS),
                                     lambda c, o: o.SetFromVector(self._xd(c)[n:]), prerequisites_of_calc=tickets)

    def _xd(self, context) -> np.ndarray:
        return context.get_discrete_state(self._x).value()

    def _limited(self, target: np.ndarray, current: np.ndarray) -> np.ndarray:
        """The position limits, then the step limit from `current`."""
        target = np.clip(target, self._lo, self._hi)
        return current + np.clip(target - current, -self._max_step, self._max_step)

    def _update(self, context, discrete_state):
        n = len(JOINTS)
        x = np.array(self._xd(context))
        cmd, g = x[:n], x[n:]  # views into x
        valid = self._valid_in.Eval(context)[0] > 0.5
        if g[_G["estop"]] < 0.5 and estop_requested(self._estop_in.Eval(context)):
            g[_G["estop"]] = 1.0
            log.warning("command guard: e-stop at t=%.3f s: the command is frozen", context.get_time())
        if g[_G["started"]] < 0.5:
            if valid and g[_G["estop"]] < 0.5:
                measured = np.asarray(self._state_in.Eval(context))[self._joint_index]
                target = self._cmd_in.Eval(context)
                start = np.clip(measured, self._lo, self._hi)
                cmd[:] = self._limited(target, start) if np.all(np.isfinite(target)) else start
                g[_G["started"]], g[_G["first_command_step_rad"]] = 1.0, float(np.max(np.abs(cmd - measured)))
                g[_G["commands_sent"]] = 1.0
            discrete_state.get_mutable_vector(self._x).SetFromVector(x)
            return
        g[_G["holding"]] = float(not valid or g[_G["estop"]] > 0.5)
        if g[_G["holding"]] < 0.5:
            target = self._cmd_in.Eval(context)
            if np.all(np.isfinite(target)):
                cmd[:] = self._limited(target, cmd)
            else:
                g[_G["commands_rejected"]] += 1
                g[_G["holding"]] = 1.0
                if g[_G["commands_rejected"]] <= 5 or g[_G["commands_rejected"]] % 500 == 0:
                    log.warning("command guard: rejected a non-finite joint command at t=%.3f s; "
                                "holding the last one (%d rejected)", context.get_time(),
                                int(g[_G["commands_rejected"]]))
        g[_G["commands_sent"]] += 1
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)

    def _publish(self, context):
        x = self._xd(context)
        if x[len(JOINTS) + _G["started"]] > 0.5:
            msg = encode_command(x[:len(JOINTS)], utime=int(round(context.get_time() * 1e6)))
            self._lcm.Publish(self._channel, msg.encode())
