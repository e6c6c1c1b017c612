"""The simulated robot driver's command input (diagrams/robot_driver.py, docs/hardware.md).

The robot's side of the hardware-interface protocol (systems/lcm_robot_interface.py): the
driver publishes the state estimate and the force-torque wrenches, stamped with the robot's
clock (`utime` = its simulated time) and its boot id (systems/state_publisher.py), and the
camera intrinsics (systems/camera_info_publisher.py); it takes the joint commands and guards
itself as a robot's firmware must (CommandReceiver):
- every command and e-stop message is read in order (systems/lcm_wire.py); one that does
  not decode is counted and ignored;
- a command is accepted only when it echoes this driver's boot id (the controller began
  after the driver: it read the id from a state), comes from the session that holds the
  driver (the first one accepted, until it has been silent SESSION_TIMEOUT) and carries a
  sequence number above the last one;
- with no valid command for `command_timeout` (20 ms) it holds the measured posture (the
  servos' damping brings it to rest) and reports it, until a valid command comes;
- it acts on the e-stop channel itself: a stop holds the measured posture until a release
  message and then a valid command;
- before the first valid command it holds its own posture-hold command.
"""
from __future__ import annotations

import logging
import time

import numpy as np
from drake import lcmt_robot_state
from pydrake.systems.framework import LeafSystem

from systems.lcm_robot_interface import (COMMAND_META, META_BOOT, META_SEQ, META_SESSION, SEQ_MODULUS, STATE_NAMES,
                                         check_command, estop_action)
from systems.lcm_wire import LcmWire
from systems.robot_model import JOINTS

log = logging.getLogger(__name__)

SESSION_TIMEOUT = 0.5  # s: a controller silent this long gives the driver up to another session
DRIVER_FIELDS = ("commands_received", "commands_rejected", "undecodable", "rejected_foreign", "rejected_order",
                 "holding", "timeouts", "estop", "max_command_gap_ms", "session", "estop_messages", "releases")
_INTERNAL = ("cursor", "estop_cursor", "last_valid", "last_seq", "last_receipt", "last_log", "release_pending")
_D = {name: k for k, name in enumerate(DRIVER_FIELDS + _INTERNAL)}
assert COMMAND_META == (META_BOOT, META_SESSION, META_SEQ)


class CommandReceiver(LeafSystem):
    """Input robot.state (57: the robot's state, for the posture hold). Outputs
    robot.joint_position_command (22): what the robot's servos are given (see the module
    docstring), and driver.status (DRIVER_FIELDS). Subscribes to `channel` and `estop_channel`
    on `lcm`; ticks every `period`.

    hold: the command before the first valid one; hold_offset: added to the measured joints
    in a posture hold (the servos' deflection under gravity); joint_index: where each of
    JOINTS is in the state vector; boot: this driver's boot id (states carry it); clock: the
    receipt clock of max_command_gap_ms (monotonic; the lockstep's in one process). The command
    timeout is on the robot's own clock, its simulated time."""

    def __init__(self, hold: np.ndarray, *, lcm, period: float, boot: int, joint_index, hold_offset=0.0,
                 command_timeout: float = 0.02, channel: str = "TALOS_COMMAND", estop_channel: str = "TALOS_ESTOP",
                 clock=time.monotonic):
        super().__init__()
        n = len(JOINTS)
        self._channel, self._boot, self._timeout = channel, int(boot), float(command_timeout)
        self._joint_index = np.asarray(joint_index, int)
        self._offset = np.broadcast_to(np.asarray(hold_offset, float), (n,)).copy()
        self._commands = LcmWire(lcm, channel, lcmt_robot_state, clock=clock, capacity=4096)
        self._estop = LcmWire(lcm, estop_channel, lcmt_robot_state, capacity=4096)
        self._state_in = self.DeclareVectorInputPort("robot.state", len(STATE_NAMES))
        x0 = np.zeros(n + len(_D))
        x0[:n] = hold
        f = x0[n:]
        f[_D["holding"]], f[_D["last_seq"]], f[_D["last_log"]] = 1.0, -1.0, -np.inf
        f[_D["last_valid"]], f[_D["last_receipt"]] = -np.inf, np.nan
        self._x = self.DeclareDiscreteState(x0)  # [the servos' command (22), the fields]
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort("robot.joint_position_command", n,
                                     lambda c, o: o.SetFromVector(self._xd(c)[:n]),
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("driver.status", len(DRIVER_FIELDS),
                                     lambda c, o: o.SetFromVector(self._xd(c)[n:n + len(DRIVER_FIELDS)]),
                                     prerequisites_of_calc={self.xd_ticket()})

    def _xd(self, context) -> np.ndarray:
        return context.get_discrete_state(self._x).value()

    def _read_estop(self, f: np.ndarray, t: float) -> None:
        taken = self._estop.take(f[_D["estop_cursor"]])
        f[_D["estop_cursor"]] = taken.cursor
        for action in ["stop"] * taken.dropped + [estop_action(m) for _, m, _ in taken.messages]:
            f[_D["estop_messages"]] += 1
            if action == "stop":
                if f[_D["estop"]] < 0.5:
                    log.warning("robot driver: e-stop at t=%.3f s: holding the measured posture", t)
                f[_D["estop"]], f[_D["release_pending"]] = 1.0, 0.0
            elif action == "release" and f[_D["estop"]] > 0.5:
                f[_D["release_pending"]] = 1.0

    def _refusal(self, f: np.ndarray, msg, t: float) -> tuple:
        """(counter, why) a command is refused, or (q, meta) when it is accepted."""
        if msg is None:
            return "undecodable", "does not decode"
        q, meta, why = check_command(msg, self._channel)
        if q is None:
            return "commands_rejected", why
        if meta[META_BOOT] != self._boot:
            return "rejected_foreign", (f"boot id {meta[META_BOOT]}, this driver's is {self._boot} (a controller "
                                        "that began before this driver)")
        held = f[_D["session"]] > 0 and t - f[_D["last_valid"]] < SESSION_TIMEOUT
        if held and meta[META_SESSION] != f[_D["session"]]:
            return "rejected_foreign", f"session {meta[META_SESSION]} while session {int(f[_D['session']])} holds the driver"
        ahead = (meta[META_SEQ] - f[_D["last_seq"]]) % SEQ_MODULUS
        if meta[META_SESSION] == f[_D["session"]] and f[_D["last_seq"]] >= 0 and not 0 < ahead < SEQ_MODULUS // 2:
            return "rejected_order", f"sequence number {meta[META_SEQ]} after {int(f[_D['last_seq']])}"
        return q, meta

    def _read_commands(self, x: np.ndarray, t: float):
        """Every command since the last tick, in order; the last one accepted, or None."""
        n = len(JOINTS)
        f = x[n:]
        taken = self._commands.take(f[_D["cursor"]])
        f[_D["cursor"]] = taken.cursor
        accepted = None
        for receipt, msg, _ in taken.messages:
            a, b = self._refusal(f, msg, t)
            if isinstance(a, str):
                f[_D[a]] += 1
                if a != "commands_rejected":
                    f[_D["commands_rejected"]] += 1
                if a == "undecodable":
                    f[_D["last_log"]] = self._commands.log_undecodable("robot driver", f[_D["undecodable"]],
                                                                       f[_D["last_log"]], t)
                elif f[_D["commands_rejected"]] <= 5 or f[_D["commands_rejected"]] % 500 == 0:
                    log.warning("robot driver: rejected %s (%s)", self._channel, b)
                continue
            if np.isfinite(f[_D["last_receipt"]]):
                f[_D["max_command_gap_ms"]] = max(f[_D["max_command_gap_ms"]], (receipt - f[_D["last_receipt"]]) * 1e3)
            f[_D["last_receipt"]], f[_D["last_valid"]], accepted = receipt, t, a
            f[_D["last_seq"]], f[_D["session"]] = b[META_SEQ], b[META_SESSION]
            f[_D["commands_received"]] += 1
            if f[_D["estop"]] < 0.5:
                x[:n] = a
        return accepted

    def _update(self, context, discrete_state):
        n = len(JOINTS)
        x = np.array(self._xd(context))
        f = x[n:]
        t = context.get_time()
        self._read_estop(f, t)
        accepted = self._read_commands(x, t)
        if accepted is not None and f[_D["release_pending"]] > 0.5:  # released, then a valid command
            f[_D["estop"]] = f[_D["release_pending"]] = 0.0
            f[_D["releases"]] += 1
            x[:n] = accepted
            log.warning("robot driver: e-stop released at t=%.3f s", t)
        timed_out = f[_D["commands_received"]] > 0 and t - f[_D["last_valid"]] > self._timeout + 1e-9
        if (f[_D["estop"]] > 0.5 or timed_out) and f[_D["holding"]] < 0.5:
            measured = np.asarray(self._state_in.Eval(context))[self._joint_index]
            x[:n] = measured + self._offset
            f[_D["holding"]] = 1.0
            if f[_D["estop"]] < 0.5:
                f[_D["timeouts"]] += 1
                log.warning("robot driver: no valid command for %.0f ms at t=%.3f s: holding the measured posture",
                            (t - f[_D["last_valid"]]) * 1e3, t)
        elif accepted is not None and f[_D["estop"]] < 0.5:
            f[_D["holding"]] = 0.0
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)
