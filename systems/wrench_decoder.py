"""The hardware station's force-torque input (diagrams/hardware_station.py): TALOS_WRENCHES
messages (systems/lcm_robot_interface.py) checked and held, so that a bad message never
reaches the controller (docs/hardware.md §Safety)."""
from __future__ import annotations

import logging

import numpy as np
from drake import lcmt_robot_state
from pydrake.systems.framework import LeafSystem

from common import signals
from systems.lcm_robot_interface import WRENCH_NAMES, check_named_message
from systems.lcm_wire import LcmWire
from systems.robot_model import EFFECTORS

log = logging.getLogger(__name__)

WRENCH_STATUS_FIELDS = ("valid", "rejected", "undecodable")


class WrenchDecoder(LeafSystem):
    """Subscribes to the wrench channel of `lcm` (LcmWire). Outputs <effector>.wrench_measured
    (6 each) and wrenches.status (WRENCH_STATUS_FIELDS: the last message valid, messages
    rejected, messages that did not decode).

    Every message that arrived since the last tick is checked, in order (check_named_message:
    every entry, finite); a bad one is rejected and logged, the last valid wrenches held (zero
    until the first), so a NaN on the wire never reaches the controller (docs/hardware.md
    §Safety). Ticks every `period`."""

    def __init__(self, period: float, channel: str = "TALOS_WRENCHES", *, lcm):
        super().__init__()
        self._channel = channel
        self._wire = LcmWire(lcm, channel, lcmt_robot_state, capacity=1024)
        n = len(WRENCH_NAMES)
        # [wrenches (24), the status fields, the wire's cursor, the last undecodable log's time]
        self._x = self.DeclareDiscreteState(np.concatenate([np.zeros(n), [1.0, 0.0, 0.0, 0.0, -np.inf]]))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        for k, e in enumerate(EFFECTORS):
            self.DeclareVectorOutputPort(
                signals.wrench_measured(e), 6,
                lambda c, o, k=k: o.SetFromVector(c.get_discrete_state(self._x).value()[6 * k:6 * k + 6]),
                prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("wrenches.status", len(WRENCH_STATUS_FIELDS),
                                     lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).value()[n:n + 3]),
                                     prerequisites_of_calc={self.xd_ticket()})

    def _update(self, context, discrete_state):
        x = np.array(context.get_discrete_state(self._x).value())
        n = len(WRENCH_NAMES)
        valid, rejected, undecodable, cursor, last_log = n, n + 1, n + 2, n + 3, n + 4
        taken = self._wire.take(x[cursor])
        x[cursor] = taken.cursor
        for _, msg, _ in taken.messages:
            w, why = (None, "does not decode") if msg is None else check_named_message(msg, WRENCH_NAMES, self._channel)
            if w is None:
                x[valid], x[rejected] = 0.0, x[rejected] + 1
                if msg is None:
                    x[undecodable] += 1
                    x[last_log] = self._wire.log_undecodable("wrench decoder", x[undecodable], x[last_log],
                                                             context.get_time())
                elif x[rejected] <= 5 or x[rejected] % 500 == 0:
                    log.warning("%s rejected (%s); holding the last valid wrenches (%d rejected)",
                                self._channel, why, int(x[rejected]))
            else:
                x[:n], x[valid] = w, 1.0
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)
