"""Shared autonomy (paper §III-A): the operator's commands replace the policy's for the
effectors the operator holds; the policy keeps the others, contact switches included."""
from __future__ import annotations

from pydrake.systems.framework import LeafSystem

from common import signals
from policies import features


class SharedAutonomyMixer(LeafSystem):
    """Inputs  policy.<port> and operator.<port> for every command port (<hand>.pose_command,
               <eff>.contact_command). Outputs <port>: the operator's for the operator's
               effectors, the policy's otherwise."""

    def __init__(self, *, operator_effectors=signals.OPERATOR_HANDS):
        super().__init__()
        unknown = set(operator_effectors) - set(features.EFFECTORS)
        if unknown:
            raise ValueError(f"operator effectors {sorted(unknown)}: expected some of {features.EFFECTORS}")
        self._operator = set(operator_effectors)
        ports = [(features.pose_column(h), h, 7) for h in features.EFFECTORS] + \
                [(features.contact_column(e), e, 1) for e in features.CONTACT_EFFECTORS]
        for name, eff, size in ports:
            src = self.DeclareVectorInputPort(
                f"{'operator' if eff in self._operator else 'policy'}.{name}", size)
            # The other source's port exists too, so both sources wire the same way.
            self.DeclareVectorInputPort(f"{'policy' if eff in self._operator else 'operator'}.{name}", size)
            self.DeclareVectorOutputPort(name, size, lambda c, out, src=src: out.SetFromVector(src.Eval(c)))

    @property
    def operator_effectors(self):
        return sorted(self._operator)
