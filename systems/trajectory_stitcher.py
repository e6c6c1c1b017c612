"""Stitches the policy's trajectories into 100 Hz effector commands (paper §III-B, §III-D).

Each new trajectory is checked (finite, inside the workspace), resampled 5 Hz → 100 Hz,
low-passed without phase lag, and blended in linearly over 0.5 s from the commands being
executed: the held initial command before the first trajectory, the blend itself while one is
in progress, so no trajectory, the first included, makes the command jump. The contact
hysteresis turns γ into contact switch commands. A rejected trajectory is reported and
ignored: the last good commands are held and SEIKO keeps the robot safe.
"""
from __future__ import annotations

import logging

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from policies import features
from policies import stitching as S
from systems.replace_only import ReplaceOnlyDict

log = logging.getLogger(__name__)

# Where a hand command may go, world frame (m): generous around the robot standing at the
# origin; SEIKO clamps further to what is reachable.
WORKSPACE_MIN = np.array([-0.5, -1.2, 0.0])
WORKSPACE_MAX = np.array([1.5, 1.2, 2.0])


class TrajectoryStitcher(LeafSystem):
    """Inputs  trajectory (abstract, PolicyRunner's), <eff>.tau (1) per contact effector.
    Outputs <hand>.pose_command (7) per hand, <eff>.contact_command (1) and <eff>.gamma (1)
            per contact effector, rejected_trajectories (1: how many were refused)."""

    def __init__(self, *, initial_poses: dict, hysteresis: S.ContactHysteresis | None = None,
                 blend_s: float = 0.5, cutoff_hz: float = 2.0, period: float = 0.01,
                 workspace_min=WORKSPACE_MIN, workspace_max=WORKSPACE_MAX):
        super().__init__()
        self._hyst = hysteresis or S.ContactHysteresis()
        self._blend, self._cutoff, self._dt = blend_s, cutoff_hz, period
        self._ws = (np.asarray(workspace_min, float), np.asarray(workspace_max, float))
        command = {features.pose_column(h): np.asarray(initial_poses[h], float) for h in features.EFFECTORS}
        command |= {features.contact_column(e): 0.0 for e in features.CONTACT_EFFECTORS}
        command |= {f"{e}.gamma": 0.0 for e in features.CONTACT_EFFECTORS}
        self._state = self.DeclareAbstractState(AbstractValue.Make(ReplaceOnlyDict(
            old=None, new=None, switch=0.0, id=None, command=command, rejected=0)))
        self._traj = self.DeclareAbstractInputPort("trajectory", AbstractValue.Make(None))
        self._tau = {e: self.DeclareVectorInputPort(features.tau_column(e), 1) for e in features.CONTACT_EFFECTORS}
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        ticket = {self.abstract_state_ticket(self._state)}
        for key, size in [(features.pose_column(h), 7) for h in features.EFFECTORS] + \
                [(features.contact_column(e), 1) for e in features.CONTACT_EFFECTORS] + \
                [(f"{e}.gamma", 1) for e in features.CONTACT_EFFECTORS]:
            self.DeclareVectorOutputPort(
                key, size, lambda c, out, key=key: out.SetFromVector(
                    np.atleast_1d(c.get_abstract_state(self._state).get_value()["command"][key])),
                prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort(
            "rejected_trajectories", 1,
            lambda c, out: out.SetFromVector([c.get_abstract_state(self._state).get_value()["rejected"]]),
            prerequisites_of_calc=ticket)

    def _update(self, context, state):
        s = ReplaceOnlyDict(context.get_abstract_state(self._state).get_value())
        t = context.get_time()
        traj = self._traj.Eval(context)
        if traj is not None and traj.get("id") != s["id"]:
            s["id"] = traj.get("id")
            keys = ["time"] + [k for k in traj if k.endswith((".pose_command", ".gamma"))]
            knots = {k: np.asarray(traj[k], float) for k in keys}
            why = S.valid_trajectory({k: v for k, v in knots.items() if k != "time"},
                                     workspace_min=self._ws[0], workspace_max=self._ws[1])
            if why is None and not np.all(np.isfinite(knots["time"])):
                why = "time holds NaN or inf"
            if why is not None:
                s["rejected"] += 1
                log.warning("policy trajectory %s rejected (%s): holding the last good command", s["id"], why)
            else:
                processed = S.smooth(S.resample(knots, 1.0 / self._dt), cutoff_hz=self._cutoff)
                s["old"], s["new"], s["switch"] = self._executing(s, t), processed, t
        command = dict(s["command"])
        if s["new"] is not None:
            blended = S.blend(s["old"] if t < s["switch"] + self._blend else None, s["new"], t,
                              t_switch=s["switch"], duration=self._blend)
            for key, value in blended.items():
                command[key] = value
            for eff in features.CONTACT_EFFECTORS:
                tau = float(self._tau[eff].Eval(context)[0])
                command[features.contact_column(eff)] = self._hyst(
                    s["command"][features.contact_column(eff)], command[f"{eff}.gamma"], tau)
        s["command"] = command
        state.get_mutable_abstract_state(self._state).set_value(s)
        return EventStatus.Succeeded()

    def _executing(self, s: dict, t: float) -> dict:
        """The commands being executed from t on, as the trajectory a new one blends from."""
        if s["new"] is None:  # nothing from the policy yet: the command held since the start
            return S.hold(s["command"], t)
        if t >= s["switch"] + self._blend:
            return s["new"]
        # Mid-blend: the blend's own course, long enough to cover the next blend.
        times = t + self._dt * np.arange(int(round(self._blend / self._dt)) + 1)
        return S.sample_blend(s["old"], s["new"], times, t_switch=s["switch"], duration=self._blend)
