"""The state watchdog of the hardware-interface station (docs/hardware.md §Safety).

It subscribes to the state channel itself (systems/lcm_wire.LcmWire) and checks, at every
tick and in the order received, every message that arrived since the last tick:
- it decodes, and is well formed (check_state: every coordinate once, the right size,
  finite, a unit base quaternion), from the robot side the controller started against
  (`meta:boot`, when the state carries one);
- its `utime` increases, and runs no faster than the receipt clock (the monotonic clock read
  when the message was handled): a stamp ahead of the last one by more than the time between
  their receipts plus `max_age`, or ahead of the receipt clock by more than `max_age`, is
  refused. The receipt clock and the robot's clock are tied by `offset`, the largest
  utime − receipt of an accepted state (the quickest delivery seen), so a stamp can only make
  a state look older, never younger, than its receipt says;
- it is no older than `max_age` at its receipt (utime against the receipt clock);
- it is plausible: the joints within their limits plus JOINT_MARGIN, and every joint, the
  base position and the base orientation moved since the last accepted state no more than
  their speed limits allow in the time between the two stamps (at most `max_age`, so a
  state that jumped stays refused however long it is held).
A refused message is counted by reason and the last valid state held. `robot.state_valid` is
1 only while the held state's age (on the receipt clock, through `offset`) stays within
`max_age` until the next tick, no message of this tick was refused, and the loop keeps its
period: a tick that comes more than OVERRUN_SLACK late is an overrun, OVERRUN_TRIP of them
in a row or one gap longer than `max_age` trip the watchdog until OVERRUN_TRIP ticks come on
time. The command guard (systems/command_guard.py) holds the last safe command meanwhile.
Nothing here raises on a message. The watchdog ticks in an unrestricted update, before the
discrete updates of the same time, so the guard acts on this tick's verdict.
"""
from __future__ import annotations

import logging
import time

import numpy as np
from drake import lcmt_robot_state
from pydrake.systems.framework import LeafSystem

from systems.lcm_robot_interface import STATE_NAMES, check_state, state_boot
from systems.lcm_wire import LcmWire

log = logging.getLogger(__name__)

REJECT_REASONS = ("undecodable", "dropped", "malformed", "foreign", "order", "future", "stale", "implausible")
WATCHDOG_FIELDS = ("valid", "age_ms", "states_received", "states_rejected", "max_age_ms", "tripped",
                   "trips", "overruns", "max_tick_gap_ms", "loop_behind", "max_age_at_receipt_ms") + \
    tuple(f"rejected_{r}" for r in REJECT_REASONS)
# the discrete state after the held state: the fields above, then these
_INTERNAL = ("cursor", "state_utime", "state_receipt", "offset", "have", "bad", "boot", "last_tick",
             "overrun_run", "on_time_run", "last_log", "last_trip_log")
TRIP_LOG_PERIOD = 1.0  # s: after the first TRIP_LOG_FIRST trips, a trip is logged at most this often
TRIP_LOG_FIRST = 3
_F = {name: k for k, name in enumerate(WATCHDOG_FIELDS + _INTERNAL)}

JOINT_MARGIN = 0.05  # rad: a measured joint this far beyond its limit is implausible
JUMP_FACTOR, JUMP_SLACK = 1.5, 2e-3  # a joint moves at most 1.5 × its speed limit, plus 2 mrad (float32, noise)
BASE_SPEED, BASE_RATE, BASE_SLACK = 5.0, 10.0, 2e-3  # m/s and rad/s: a fall from standing stays below both
OVERRUN_SLACK = 0.1  # a tick more than 10 % of a period late is an overrun (the OS's timer jitter is less)
OVERRUN_TRIP = 10  # overruns in a row that trip the watchdog, and on-time ticks that clear it


def quaternion_angle(a: np.ndarray, b: np.ndarray) -> float:
    """The rotation angle (rad) between two unit quaternions [w, x, y, z]."""
    return 2.0 * float(np.arccos(min(1.0, abs(float(np.dot(a, b))))))


class StateWatchdog(LeafSystem):
    """Subscribes to `channel` on `lcm`. Outputs robot.state_estimated (57: the last valid
    state; `placeholder` before the first), robot.state_valid (1, see the module docstring)
    and watchdog.status (WATCHDOG_FIELDS). Ticks every `period`; ages are on `clock`.

    lower, upper, speed: the 22 joints' position limits (rad) and speed limits (rad/s), in the
    state vector's joint order (lcm_robot_interface.STATE_JOINTS). boot: the robot side's boot
    id to accept (None: the first accepted state's). measured: (state, utime µs[, receipt s])
    of a state already received (the runner's), held as valid from the start, so the
    controller built on it starts from the measured posture."""

    def __init__(self, placeholder: np.ndarray, *, lcm, period: float, max_age: float, lower, upper, speed,
                 clock=time.monotonic, boot: int | None = None, measured: tuple | None = None,
                 channel: str = "TALOS_STATE"):
        super().__init__()
        self._channel, self._period, self._max_age = channel, float(period), float(max_age)
        self._lo, self._hi = np.asarray(lower, float) - JOINT_MARGIN, np.asarray(upper, float) + JOINT_MARGIN
        self._speed = np.asarray(speed, float)
        self._wire = LcmWire(lcm, channel, lcmt_robot_state, clock=clock, capacity=1024)
        n = len(STATE_NAMES)
        x0 = np.zeros(n + len(_F))
        x0[:n] = placeholder
        f = x0[n:]
        f[_F["boot"]] = -1.0 if boot is None else boot
        f[_F["last_tick"]], f[_F["last_log"]], f[_F["last_trip_log"]] = np.nan, -np.inf, -np.inf
        if measured is not None:
            state, utime, *receipt = measured
            self._hold(x0, state, utime * 1e-6, receipt[0] if receipt else clock())
            f[_F["valid"]], f[_F["states_received"]] = 1.0, 1.0
        self._x = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)  # a tick on demand (tests, tools)
        tickets = {self.xd_ticket()}
        self.DeclareVectorOutputPort("robot.state_estimated", n,
                                     lambda c, o: o.SetFromVector(self._xd(c)[:n]), prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("robot.state_valid", 1,
                                     lambda c, o: o.SetAtIndex(0, self._xd(c)[n + _F["valid"]]),
                                     prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("watchdog.status", len(WATCHDOG_FIELDS),
                                     lambda c, o: o.SetFromVector(self._xd(c)[n:n + len(WATCHDOG_FIELDS)]),
                                     prerequisites_of_calc=tickets)

    @staticmethod
    def _hold(x: np.ndarray, state: np.ndarray, utime_s: float, receipt: float) -> None:
        """Holds `state` (stamped `utime_s`, received at `receipt`) as the latest valid one."""
        n = len(STATE_NAMES)
        f = x[n:]
        f[_F["offset"]] = utime_s - receipt if f[_F["have"]] < 0.5 else max(f[_F["offset"]], utime_s - receipt)
        x[:n] = state
        f[_F["state_utime"]], f[_F["state_receipt"]], f[_F["have"]], f[_F["bad"]] = utime_s, receipt, 1.0, 0.0

    def set_measured(self, context, state: np.ndarray, utime: int, receipt: float, boot: int | None = None) -> None:
        """Holds `state` (stamped `utime` µs, received at `receipt` on the clock) as the latest
        valid state in `context`, and skips what arrived before it (the runner's latest
        before the controller starts: the robot ran on while the controller was built)."""
        n = len(STATE_NAMES)
        x = np.array(self._xd(context))
        f = x[n:]
        f[_F["have"]] = 0.0  # a fresh tie between the clocks
        self._hold(x, state, utime * 1e-6, receipt)
        f[_F["valid"]], f[_F["cursor"]], f[_F["last_tick"]] = 1.0, self._wire.skip(), np.nan
        if boot is not None:
            f[_F["boot"]] = boot
        context.SetDiscreteState(self._x, x)

    def _xd(self, context) -> np.ndarray:
        return context.get_discrete_state(self._x).value()

    def _plausible(self, x: np.ndarray | None, state: np.ndarray, dt: float) -> str:
        """Why `state` cannot follow the held state `x` `dt` s later ("" when it can; x None:
        no state yet, the limits alone)."""
        q = state[7:29]
        out = np.flatnonzero((q < self._lo) | (q > self._hi))
        if out.size:
            return f"{STATE_NAMES[7 + out[0]]} at {q[out[0]]:.3f} rad, beyond its limit"
        if x is None:
            return ""
        jump = np.abs(q - x[7:29]) - (JUMP_FACTOR * self._speed * dt + JUMP_SLACK)
        if np.max(jump) > 0:
            k = int(np.argmax(jump))
            return f"{STATE_NAMES[7 + k]} jumped {abs(q[k] - x[7 + k]):.3f} rad in {dt * 1e3:.0f} ms"
        moved = np.linalg.norm(state[4:7] - x[4:7])
        if moved > BASE_SPEED * dt + BASE_SLACK:
            return f"the base moved {moved:.3f} m in {dt * 1e3:.0f} ms"
        turned = quaternion_angle(state[:4], x[:4])
        if turned > BASE_RATE * dt + BASE_SLACK:
            return f"the base turned {turned:.3f} rad in {dt * 1e3:.0f} ms"
        return ""

    def _check(self, x: np.ndarray, receipt: float, msg) -> tuple:
        """(reason, why) a message is refused, ("", "") when it is accepted (then held in x)."""
        n = len(STATE_NAMES)
        f = x[n:]
        if msg is None:
            return "undecodable", f"{self._channel}: does not decode"
        state, why = check_state(msg, self._channel)
        if state is None:
            return "malformed", why
        boot = state_boot(msg)
        if f[_F["boot"]] >= 0 and boot != f[_F["boot"]]:
            return "foreign", f"{self._channel}: boot id {boot}, the controller started against {int(f[_F['boot']])}"
        u = msg.utime * 1e-6
        if f[_F["have"]] > 0.5:
            age = receipt - (u - f[_F["offset"]])
            f[_F["max_age_at_receipt_ms"]] = max(f[_F["max_age_at_receipt_ms"]], age * 1e3)
            since = u - f[_F["state_utime"]]
            if since <= 0:
                return "order", f"{self._channel}: utime {msg.utime} does not increase"
            if since > max(receipt - f[_F["state_receipt"]], 0.0) + self._max_age or -age > self._max_age:
                return "future", f"{self._channel}: utime {msg.utime} runs ahead of the receipt clock"
            if age > self._max_age:
                return "stale", f"{self._channel}: {age * 1e3:.0f} ms old when received"
            why = self._plausible(x, state, min(since, self._max_age))
        else:
            why = self._plausible(None, state, np.inf)
        if why:
            return "implausible", f"{self._channel}: implausible: {why}"
        self._hold(x, state, u, receipt)
        if f[_F["boot"]] < 0:
            f[_F["boot"]] = boot
        f[_F["states_received"]] += 1
        return "", ""

    def _timing(self, f: np.ndarray, now: float) -> None:
        """Counts an overrun when this tick comes more than OVERRUN_SLACK late; sets or clears
        loop_behind."""
        if np.isfinite(f[_F["last_tick"]]):
            gap = now - f[_F["last_tick"]]
            f[_F["max_tick_gap_ms"]] = max(f[_F["max_tick_gap_ms"]], gap * 1e3)
            late = gap > self._period * (1.0 + OVERRUN_SLACK)
            f[_F["overruns"]] += late
            f[_F["overrun_run"]] = f[_F["overrun_run"]] + 1 if late else 0.0
            f[_F["on_time_run"]] = 0.0 if late else f[_F["on_time_run"]] + 1
            if f[_F["overrun_run"]] >= OVERRUN_TRIP or gap > self._max_age:
                f[_F["loop_behind"]] = 1.0
            elif f[_F["on_time_run"]] >= OVERRUN_TRIP:
                f[_F["loop_behind"]] = 0.0
        f[_F["last_tick"]] = now

    def _update(self, context, state):
        n = len(STATE_NAMES)
        x = np.array(self._xd(context))
        f = x[n:]  # a view: writes go to x
        was_valid = f[_F["valid"]] > 0.5
        now = self._wire.clock()
        self._timing(f, now)
        taken = self._wire.take(f[_F["cursor"]])
        f[_F["cursor"]] = taken.cursor
        refused = ""
        if taken.dropped:
            f[_F["rejected_dropped"]] += taken.dropped
            f[_F["states_rejected"]] += taken.dropped
            refused = f"{self._channel}: {taken.dropped} messages lost between two ticks"
        for receipt, msg, _ in taken.messages:
            reason, why = self._check(x, receipt, msg)
            if reason:
                f[_F[f"rejected_{reason}"]] += 1
                f[_F["states_rejected"]] += 1
                f[_F["bad"]], refused = 1.0, why
                self._log_refused(f, reason, why, context.get_time())
        have = f[_F["have"]] > 0.5
        age = now - (f[_F["state_utime"]] - f[_F["offset"]]) if have else np.inf
        if have:
            f[_F["age_ms"]] = age * 1e3
            f[_F["max_age_ms"]] = max(f[_F["max_age_ms"]], age * 1e3)
        fresh = have and age + self._period <= self._max_age + 1e-9  # still fresh at the next tick
        valid = fresh and f[_F["bad"]] < 0.5 and not refused and f[_F["loop_behind"]] < 0.5
        f[_F["valid"]] = float(valid)
        if was_valid != valid:
            self._log_transition(f, valid, refused, age, context.get_time())
        state.get_mutable_discrete_state(self._x).SetFromVector(x)

    def _log_transition(self, f: np.ndarray, valid: bool, refused: str, age: float, t: float) -> None:
        """Counts a trip; logs it and the recovery (at most once a TRIP_LOG_PERIOD after the
        first TRIP_LOG_FIRST trips: a hostile sender could make one a tick)."""
        if not valid:
            f[_F["tripped"]], f[_F["trips"]] = 1.0, f[_F["trips"]] + 1
        if f[_F["trips"]] > TRIP_LOG_FIRST and t - f[_F["last_trip_log"]] < TRIP_LOG_PERIOD:
            return
        if valid:
            log.warning("watchdog: %s valid again at t=%.3f s", self._channel, t)
            return
        f[_F["last_trip_log"]] = t
        what = refused or (f"the loop is behind ({int(f[_F['overrun_run']])} overruns in a row, "
                           f"largest gap {f[_F['max_tick_gap_ms']]:.0f} ms)" if f[_F["loop_behind"]] > 0.5
                           else f"{self._channel} is {age * 1e3:.0f} ms old (limit {self._max_age * 1e3:.0f} ms)")
        log.warning("watchdog: %s at t=%.3f s; holding the last safe command (trip %d)", what, t, int(f[_F["trips"]]))

    def _log_refused(self, f: np.ndarray, reason: str, why: str, now: float) -> None:
        if reason == "undecodable":
            f[_F["last_log"]] = self._wire.log_undecodable("watchdog", f[_F["rejected_undecodable"]],
                                                           f[_F["last_log"]], now)
        elif f[_F["states_rejected"]] <= 5 or f[_F["states_rejected"]] % 500 == 0:
            log.warning("watchdog: rejected %s (%d rejected)", why, int(f[_F["states_rejected"]]))
