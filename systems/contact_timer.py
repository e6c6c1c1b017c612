"""τ_eff: seconds since an effector's contact command last switched, clamped (paper §III-B).

The policy reads τ_eff to reproduce the operator's waiting after a switch; the recorder logs
it. Before the first switch τ grows from the start of the episode.
"""
from __future__ import annotations

from pydrake.systems.framework import BasicVector, LeafSystem
from common import signals

TAU_MAX = 20.0  # s, the paper's clamp


class ContactTimer(LeafSystem):
    """Input <eff>.contact_command (1). Output <eff>.tau (1), clamped at `tau_max`."""

    def __init__(self, effector: str = "right_hand", *, period: float = 0.01, tau_max: float = TAU_MAX):
        super().__init__()
        self._tau_max = tau_max
        # State: [last command seen, time of its last switch].
        self._state = self.DeclareDiscreteState(BasicVector([0.0, 0.0]))
        self._cmd = self.DeclareVectorInputPort(signals.contact_command(effector), 1)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort(signals.tau(effector), 1, self._calc,
                                     prerequisites_of_calc={self.xd_ticket(), self.time_ticket()})

    def _update(self, context, discrete_state):
        last, t_switch = context.get_discrete_state(self._state).value()
        c = float(self._cmd.Eval(context)[0] >= 0.5)
        if c != last:
            discrete_state.get_mutable_vector(self._state).SetFromVector([c, context.get_time()])

    def _calc(self, context, output):
        _, t_switch = context.get_discrete_state(self._state).value()
        output.SetFromVector([min(self._tau_max, max(0.0, context.get_time() - t_switch))])
