"""The command guard: the last system before TALOS_COMMAND (docs/hardware.md §Safety).

It applies to the FINAL joint command, after SEIKO's flexibility and damping offsets:
- nothing is published before the first valid state (`robot.state_valid`); the first
  command starts from the measured joints, at rest, and moves toward the controller's;
- every command is clamped to the joint position limits (margin applied) and moves at most
  at each joint's speed limit and changes speed at most at its acceleration limit (both per
  joint, from the model: systems' callers pass them, diagrams/hardware_station.py), slowing
  down in time to stop at the target;
- while the state is invalid (stale, malformed, the loop behind) the last published command
  is held, at rest;
- a non-finite command is rejected (logged, counted) and the last one held;
- following error: a measured joint farther than `following_error` from the command for
  `following_error_time` trips the guard (the command is held, as for the e-stop);
- the e-stop channel (subscribed here, every message in order: a pulse of any length
  latches, and so does any message that is not a readable e-stop, lcm_robot_interface.
  estop_action) freezes the command. Releasing it, or a following-error trip, takes a
  release message and then a valid state received after it; the guard then starts again
  from the measured joints, as at the first command.
The held or frozen command keeps being published every period, a heartbeat for the robot,
with the robot side's boot id, this controller's session id and a sequence number.
"""
from __future__ import annotations

import logging

import numpy as np
from drake import lcmt_robot_state
from pydrake.systems.framework import LeafSystem

from systems.lcm_robot_interface import encode_command, estop_action
from systems.lcm_wire import LcmWire
from systems.robot_model import JOINTS
from systems.state_watchdog import WATCHDOG_FIELDS

log = logging.getLogger(__name__)

GUARD_FIELDS = ("started", "estop", "holding", "commands_sent", "commands_rejected", "first_command_step_rad",
                "following_error_tripped", "max_following_error_rad", "max_step_rad", "releases",
                "estop_messages", "undecodable", "release_pending")
_INTERNAL = ("cursor", "last_log", "error_since", "states_at_release")
_G = {name: k for k, name in enumerate(GUARD_FIELDS + _INTERNAL)}
_RECEIVED = WATCHDOG_FIELDS.index("states_received")


def rate_limited(target, current, speed, *, lower, upper, max_speed, max_acceleration, dt):
    """The next command from `current` (moving at `speed` rad/s) toward `target`: within the
    position limits, at most `max_speed`, its speed changed by at most `max_acceleration` × dt,
    and no faster than it can still stop at the target. Returns (command, speed)."""
    error = np.minimum(np.maximum(target, lower), upper) - current
    step = max_acceleration * dt
    # The fastest speed from which slowing down by `step` each tick ends exactly at the target:
    # speeds step·k + r, step·(k-1) + r, ..., r cover (k+1)·r·dt + step·dt·k(k+1)/2.
    distance = np.abs(error)
    k = np.floor(np.sqrt(0.25 + 2.0 * distance / (step * dt)) - 0.5)
    reach = np.minimum(max_speed, step * k + (distance / dt - step * k * (k + 1) / 2) / (k + 1))
    wanted = np.minimum(np.maximum(error / dt, -reach), reach)
    new_speed = np.minimum(np.maximum(wanted, speed - step), speed + step)
    new_speed = np.minimum(np.maximum(new_speed, -max_speed), max_speed)
    command = np.minimum(np.maximum(current + new_speed * dt, lower), upper)
    return command, (command - current) / dt


class CommandGuard(LeafSystem):
    """Inputs robot.joint_position_command (22), robot.state_estimated (57), robot.state_valid
    (1), watchdog.status (WATCHDOG_FIELDS). Outputs robot.joint_position_command_sent (22:
    what is published) and command_guard.status (GUARD_FIELDS). Subscribes to `estop_channel`
    on `lcm` and publishes the command on `channel` every `period` once started (see the
    module docstring).

    lower, upper: the joints' position limits (rad, JOINTS order), margin already applied;
    max_speed (rad/s), max_acceleration (rad/s²): per joint; joint_index: where each of
    JOINTS is in the state vector; boot, session: the ids every command carries."""

    def __init__(self, *, lcm, channel: str, period: float, lower, upper, max_speed, max_acceleration,
                 joint_index, estop_channel: str = "TALOS_ESTOP", following_error: float = np.inf,
                 following_error_time: float = 0.0, boot: int = 0, session: int = 0):
        super().__init__()
        n = len(JOINTS)
        self._joint_index = np.asarray(joint_index, int)
        self._lcm, self._channel, self._period = lcm, channel, float(period)
        self._limits = dict(lower=np.asarray(lower, float), upper=np.asarray(upper, float),
                            max_speed=np.broadcast_to(np.asarray(max_speed, float), (n,)).copy(),
                            max_acceleration=np.broadcast_to(np.asarray(max_acceleration, float), (n,)).copy(),
                            dt=self._period)
        self._following = (float(following_error), float(following_error_time))
        self._ids = (int(boot), int(session))
        self._estop = LcmWire(lcm, estop_channel, lcmt_robot_state, capacity=4096)
        self._cmd_in = self.DeclareVectorInputPort("robot.joint_position_command", n)
        self._state_in = self.DeclareVectorInputPort("robot.state_estimated", 7 + n + 6 + n)
        self._valid_in = self.DeclareVectorInputPort("robot.state_valid", 1)
        self._watchdog_in = self.DeclareVectorInputPort("watchdog.status", len(WATCHDOG_FIELDS))
        x0 = np.zeros(2 * n + len(_G))
        x0[2 * n + _G["last_log"]], x0[2 * n + _G["error_since"]] = -np.inf, np.nan
        self._x = self.DeclareDiscreteState(x0)  # [command (22), its speed (22), the fields]
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)  # a publish on demand (tests, tools)
        tickets = {self.xd_ticket()}
        self.DeclareVectorOutputPort("robot.joint_position_command_sent", n,
                                     lambda c, o: o.SetFromVector(self._xd(c)[:n]), prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("command_guard.status", len(GUARD_FIELDS),
                                     lambda c, o: o.SetFromVector(self._xd(c)[2 * n:2 * n + len(GUARD_FIELDS)]),
                                     prerequisites_of_calc=tickets)

    def _xd(self, context) -> np.ndarray:
        return context.get_discrete_state(self._x).value()

    def _read_estop(self, g: np.ndarray, context) -> None:
        """Every e-stop message since the last tick, in order: a stop latches, a release (while
        latched) waits for a fresh valid state."""
        taken = self._estop.take(g[_G["cursor"]])
        g[_G["cursor"]] = taken.cursor
        actions = ["stop"] * taken.dropped  # messages lost on the safety channel: as a stop
        for _, msg, _ in taken.messages:
            g[_G["estop_messages"]] += 1
            if msg is None:
                g[_G["undecodable"]] += 1
                g[_G["last_log"]] = self._estop.log_undecodable("command guard", g[_G["undecodable"]],
                                                                g[_G["last_log"]], context.get_time())
            actions.append(estop_action(msg))
        for action in actions:
            if action == "stop":
                if g[_G["estop"]] < 0.5:
                    log.warning("command guard: e-stop at t=%.3f s: the command is frozen until a release "
                                "message and a fresh valid state", context.get_time())
                g[_G["estop"]], g[_G["release_pending"]] = 1.0, 0.0
            elif action == "release" and (g[_G["estop"]] > 0.5 or g[_G["following_error_tripped"]] > 0.5):
                g[_G["release_pending"]] = 1.0
                g[_G["states_at_release"]] = self._watchdog_in.Eval(context)[_RECEIVED]

    def _release(self, g: np.ndarray, valid: bool, context) -> None:
        """Ends a latched stop once a valid state arrived after the release message."""
        if g[_G["release_pending"]] > 0.5 and valid and \
                self._watchdog_in.Eval(context)[_RECEIVED] > g[_G["states_at_release"]]:
            g[_G["estop"]] = g[_G["following_error_tripped"]] = g[_G["release_pending"]] = 0.0
            g[_G["started"]], g[_G["error_since"]] = 0.0, np.nan
            g[_G["releases"]] += 1
            log.warning("command guard: released at t=%.3f s: starting again from the measured joints",
                        context.get_time())

    def _follow(self, g: np.ndarray, cmd: np.ndarray, measured: np.ndarray, context) -> None:
        """The following-error trip: the command farther than the bound from the measured
        joints for longer than the time."""
        bound, duration = self._following
        error = float(np.max(np.abs(cmd - measured)))
        g[_G["max_following_error_rad"]] = max(g[_G["max_following_error_rad"]], error)
        t = context.get_time()
        if error <= bound:
            g[_G["error_since"]] = np.nan
        elif np.isnan(g[_G["error_since"]]):
            g[_G["error_since"]] = t
        elif t - g[_G["error_since"]] >= duration - 1e-9 and g[_G["following_error_tripped"]] < 0.5:
            g[_G["following_error_tripped"]] = 1.0
            log.warning("command guard: following error %.3f rad (limit %.3f) for %.0f ms at t=%.3f s: the "
                        "command is held until a release", error, bound, duration * 1e3, t)

    def _update(self, context, discrete_state):
        n = len(JOINTS)
        x = np.array(self._xd(context))
        cmd, speed, g = x[:n], x[n:2 * n], x[2 * n:]  # views into x
        valid = self._valid_in.Eval(context)[0] > 0.5
        self._read_estop(g, context)
        self._release(g, valid, context)
        latched = g[_G["estop"]] > 0.5 or g[_G["following_error_tripped"]] > 0.5
        measured = np.asarray(self._state_in.Eval(context))[self._joint_index]
        if g[_G["started"]] < 0.5:
            if valid and not latched:
                target = self._cmd_in.Eval(context)
                start = np.clip(measured, self._limits["lower"], self._limits["upper"])
                cmd[:], speed[:] = (rate_limited(target, start, np.zeros(n), **self._limits)
                                    if np.all(np.isfinite(target)) else (start, np.zeros(n)))
                if g[_G["commands_sent"]] == 0:
                    g[_G["first_command_step_rad"]] = float(np.max(np.abs(cmd - measured)))
                g[_G["started"]], g[_G["holding"]] = 1.0, 0.0
                g[_G["commands_sent"]] += 1
            discrete_state.get_mutable_vector(self._x).SetFromVector(x)
            return
        if valid and not latched:
            self._follow(g, cmd, measured, context)
            latched = g[_G["following_error_tripped"]] > 0.5
        else:  # a held or stale state says nothing about following
            g[_G["error_since"]] = np.nan
        g[_G["holding"]] = float(not valid or latched)
        target = self._cmd_in.Eval(context)
        if g[_G["holding"]] > 0.5:
            speed[:] = 0.0
        elif np.all(np.isfinite(target)):
            new, speed[:] = rate_limited(target, cmd, speed, **self._limits)
            g[_G["max_step_rad"]] = max(g[_G["max_step_rad"]], float(np.max(np.abs(new - cmd))))
            cmd[:] = new
        else:
            g[_G["commands_rejected"]] += 1
            g[_G["holding"]], speed[:] = 1.0, 0.0
            if g[_G["commands_rejected"]] <= 5 or g[_G["commands_rejected"]] % 500 == 0:
                log.warning("command guard: rejected a non-finite joint command at t=%.3f s; "
                            "holding the last one (%d rejected)", context.get_time(),
                            int(g[_G["commands_rejected"]]))
        g[_G["commands_sent"]] += 1
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)

    def _publish(self, context):
        n = len(JOINTS)
        x = self._xd(context)
        g = x[2 * n:]
        if g[_G["started"]] > 0.5 or g[_G["commands_sent"]] > 0:  # after a release: the hold goes on
            boot, session = self._ids
            msg = encode_command(x[:n], utime=int(round(context.get_time() * 1e6)), boot=boot, session=session,
                                 seq=int(g[_G["commands_sent"]]))
            self._lcm.Publish(self._channel, msg.encode())
