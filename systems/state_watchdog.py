"""The state watchdog of the hardware-interface station (docs/hardware.md §Safety).

Every TALOS_STATE message is checked before it is used (systems/lcm_robot_interface.
check_state: every coordinate once, the right size, finite, a unit base quaternion); a bad
one is rejected and the last valid state held. The state is also too old when its `utime`
lags this system's clock by more than `max_age` (the controller's clock is the robot's: the
hardware runner starts it at the first state's utime, diagrams/hardware.py). Either way
`robot.state_valid` drops to 0, the command guard (systems/command_guard.py) holds the last
safe command, and the transition is logged once. Nothing here raises on a message.
"""
from __future__ import annotations

import logging

import numpy as np
from drake import lcmt_robot_state
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from systems.lcm_robot_interface import STATE_NAMES, check_state

log = logging.getLogger(__name__)

WATCHDOG_FIELDS = ("valid", "age_ms", "states_received", "states_rejected", "max_age_ms", "tripped")
# discrete state layout after the held state: (the fields above, then the last message's
# utime and the held state's utime, s; has-a-state flag; the last message was rejected)
_F = {name: k for k, name in enumerate(WATCHDOG_FIELDS + ("last_utime", "state_time", "have", "bad"))}


class StateWatchdog(LeafSystem):
    """Input lcmt_robot_state (abstract, the state channel). Outputs robot.state_estimated
    (57: the last valid state; `placeholder` before the first), robot.state_valid (1: a valid
    state no older than max_age, and the latest message not rejected) and watchdog.status (WATCHDOG_FIELDS: valid, the held
    state's age ms, states received and rejected, the largest age ms since the
    first state, whether it ever tripped after the first state). Checked every `period`.

    measured: (state, utime µs) of a state already received (the runner's first), held as
    valid from the start, so the controller built on it starts from the measured posture."""

    def __init__(self, placeholder: np.ndarray, *, period: float, max_age: float,
                 measured: tuple | None = None, channel: str = "TALOS_STATE"):
        super().__init__()
        self._channel, self._max_age = channel, float(max_age)
        n = len(STATE_NAMES)
        self.DeclareAbstractInputPort("lcmt_robot_state", AbstractValue.Make(lcmt_robot_state()))
        x0 = np.zeros(n + len(_F))
        x0[:n] = placeholder
        x0[n + _F["last_utime"]] = -1.0
        if measured is not None:
            state, utime = measured
            x0[:n] = state
            x0[n + _F["last_utime"]] = utime
            x0[n + _F["state_time"]] = utime * 1e-6
            x0[n + _F["have"]] = x0[n + _F["valid"]] = 1.0
            x0[n + _F["states_received"]] = 1.0
        self._x = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        tickets = {self.xd_ticket()}
        self.DeclareVectorOutputPort("robot.state_estimated", n,
                                     lambda c, o: o.SetFromVector(self._xd(c)[:n]), prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("robot.state_valid", 1,
                                     lambda c, o: o.SetAtIndex(0, self._xd(c)[n + _F["valid"]]),
                                     prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("watchdog.status", len(WATCHDOG_FIELDS),
                                     lambda c, o: o.SetFromVector(self._xd(c)[n:n + len(WATCHDOG_FIELDS)]),
                                     prerequisites_of_calc=tickets)

    def set_measured(self, context, state: np.ndarray, utime: int) -> None:
        """Holds `state` (stamped `utime` µs) as the latest valid state in `context` (the
        runner's latest before the controller starts: the robot ran on while it was built)."""
        n = len(STATE_NAMES)
        x = np.array(self._xd(context))
        x[:n] = state
        x[n + _F["last_utime"]], x[n + _F["state_time"]] = utime, utime * 1e-6
        x[n + _F["have"]], x[n + _F["valid"]], x[n + _F["bad"]] = 1.0, 1.0, 0.0
        context.SetDiscreteState(x)

    def _xd(self, context) -> np.ndarray:
        return context.get_discrete_state(self._x).value()

    def _update(self, context, discrete_state):
        n = len(STATE_NAMES)
        x = np.array(self._xd(context))
        f = x[n:]  # a view: writes go to x
        was_valid = f[_F["valid"]] > 0.5
        msg = self.get_input_port().Eval(context)
        why = ""
        if (msg.num_joints or msg.utime) and msg.utime != f[_F["last_utime"]]:  # a new message
            f[_F["last_utime"]] = msg.utime
            state, why = check_state(msg, self._channel)
            if state is None:
                f[_F["states_rejected"]] += 1
                f[_F["bad"]] = 1.0
            else:
                x[:n], f[_F["state_time"]], f[_F["have"]], f[_F["bad"]] = state, msg.utime * 1e-6, 1.0, 0.0
                f[_F["states_received"]] += 1
        have = f[_F["have"]] > 0.5
        age = context.get_time() - f[_F["state_time"]] if have else np.inf
        fresh = have and age <= self._max_age + 1e-9
        if have:
            f[_F["age_ms"]] = age * 1e3
            f[_F["max_age_ms"]] = max(f[_F["max_age_ms"]], age * 1e3)
        valid = fresh and f[_F["bad"]] < 0.5
        f[_F["valid"]] = float(valid)
        if was_valid and not valid:
            f[_F["tripped"]] = 1.0
            log.warning("watchdog: %s at t=%.3f s; holding the last safe command",
                        why or f"{self._channel} is {age * 1e3:.0f} ms old (limit {self._max_age * 1e3:.0f} ms)",
                        context.get_time())
        elif why and (f[_F["states_rejected"]] <= 5 or f[_F["states_rejected"]] % 500 == 0):
            log.warning("watchdog: rejected %s (%d rejected)", why, int(f[_F["states_rejected"]]))
        elif valid and not was_valid and f[_F["tripped"]] > 0.5:
            log.warning("watchdog: %s valid again at t=%.3f s", self._channel, context.get_time())
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)
