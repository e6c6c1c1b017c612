"""A scripted person who pulls a closed drawer open again, once: the disturbance trial.

The paper's dishwasher policy "responds to disturbances that may reopen already closed
drawers" (§IV-C). This system is that disturbance in simulation: once a drawer has stayed
closed for `after_closed_s`, a hand pulls it back out to `reopen_to` along its slide (a
spring-damper pull capped at `max_force`, so it never slams into the joint limit) for
`duration_s`, then lets go. It reads the plant's true state (it is part of the world, not of
the robot) and acts through the plant's applied generalized forces.
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

WAIT, PULL, DONE = 0.0, 1.0, 2.0
KP = 400.0  # N/m of the pull toward the reopened position
KD = 40.0  # N s/m


class DrawerDisturbance(LeafSystem):
    """Input plant.state (nq + nv). Output applied_generalized_force (nv);
    disturbance.pull_started (one per pull: its start time, or -1 before it)."""

    def __init__(self, *, num_positions: int, num_velocities: int, pulls: list[dict],
                 period: float = 0.01):
        """`pulls`: one dict per drawer with its slide's position index `q`, velocity index
        `v`, and the scenario's closed_below, after_closed_s, reopen_to, duration_s, max_force."""
        super().__init__()
        self._nq, self._pulls = num_positions, pulls
        # Per pull: [phase, time it was last seen closing (-1: open), time the pull started].
        self._state = self.DeclareDiscreteState(BasicVector(np.tile([WAIT, -1.0, -1.0], len(pulls))))
        self._plant_state = self.DeclareVectorInputPort("plant.state", num_positions + num_velocities)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort("applied_generalized_force", num_velocities, self._calc_force,
                                     prerequisites_of_calc={self.xd_ticket(), self.input_port_ticket(self._plant_state.get_index())})
        self.DeclareVectorOutputPort("disturbance.pull_started", len(pulls), self._calc_started,
                                     prerequisites_of_calc={self.xd_ticket()})

    def _rows(self, context) -> np.ndarray:
        return context.get_discrete_state(self._state).value().reshape(-1, 3)

    def _update(self, context, discrete_state):
        t, x = context.get_time(), self._plant_state.Eval(context)
        rows = self._rows(context).copy()
        for row, p in zip(rows, self._pulls):
            opening = x[p["q"]]
            if row[0] == WAIT:
                if opening > p["closed_below"]:
                    row[1] = -1.0
                elif row[1] < 0:
                    row[1] = t
                elif t - row[1] >= p["after_closed_s"]:
                    row[0], row[2] = PULL, t
            elif row[0] == PULL and t - row[2] >= p["duration_s"]:
                row[0] = DONE
        discrete_state.get_mutable_vector(self._state).SetFromVector(rows.ravel())

    def all_done(self, context) -> bool:
        """Whether every pull has been made and let go (nothing is left to come)."""
        return bool(np.all(self._rows(context)[:, 0] == DONE))

    def _calc_force(self, context, output):
        x = self._plant_state.Eval(context)
        force = np.zeros(output.size())
        for row, p in zip(self._rows(context), self._pulls):
            if row[0] == PULL:
                pull = KP * (p["reopen_to"] - x[p["q"]]) - KD * x[self._nq + p["v"]]
                force[p["v"]] = float(np.clip(pull, -p["max_force"], p["max_force"]))
        output.SetFromVector(force)

    def _calc_started(self, context, output):
        output.SetFromVector(self._rows(context)[:, 2])
