"""The simulated robot driver's state and force-torque publisher (diagrams/robot_driver.py):
the robot's side of the protocol in systems/lcm_robot_interface.py, stamped with the
robot's clock and its boot id."""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from common import signals
from systems.lcm_robot_interface import STATE_NAMES, encode_state, encode_wrenches, utime_of
from systems.robot_model import EFFECTORS


class StatePublisher(LeafSystem):
    """Inputs robot.state (57) and <effector>.wrench_measured (6 each). Publishes them every
    `period` on the state and wrench channels of `lcm`, stamped with the robot's clock and the
    state with the boot id `boot`, until `silent_after` s (None: never silent; a dropped link
    for the watchdog's tests)."""

    def __init__(self, *, lcm, period: float, state_channel: str, wrench_channel: str, boot: int,
                 silent_after: float | None = None):
        super().__init__()
        self._lcm, self._channels, self._boot = lcm, (state_channel, wrench_channel), int(boot)
        self._silent_after = np.inf if silent_after is None else float(silent_after)
        self._state = self.DeclareVectorInputPort("robot.state", len(STATE_NAMES))
        self._wrench = {e: self.DeclareVectorInputPort(signals.wrench_measured(e), 6) for e in EFFECTORS}
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)

    def _publish(self, context):
        if context.get_time() >= self._silent_after - 1e-9:
            return
        utime = utime_of(context)
        wrenches = {e: port.Eval(context) for e, port in self._wrench.items()}
        self._lcm.Publish(self._channels[0], encode_state(self._state.Eval(context), utime, boot=self._boot).encode())
        self._lcm.Publish(self._channels[1], encode_wrenches(wrenches, utime).encode())
