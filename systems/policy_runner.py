"""The learned policy in the loop: an inference every `period` seconds (paper: 4 s).

Each inference reads the latest effector commands, contact commands, τ_eff and tag poses,
encodes the state exactly as the training data were encoded, samples a trajectory and turns
it into absolute commands. The previous trajectory keeps being executed until the new one
takes effect: in simulation after `latency` simulated seconds (eval and sim: the paper's
inference time of the method, apps/modes.prepare_trial_policy; None: the measured compute
time); in real-time mode (the robot) the inference runs in a background thread and its
trajectory takes effect when it is ready.
"""
from __future__ import annotations

import threading
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from policies import features
from systems.replace_only import ReplaceOnlyDict


INFERENCE_PERIOD_S = 4.0   # seconds between inferences (the paper's)


class PolicyRunner(LeafSystem):
    """Inputs  <hand>.pose_command (7) per hand, <eff>.contact_command (1) and <eff>.tau (1)
               per contact effector, tag_<id>.pose (7) and tag_<id>.tau (1) per tag.
    Outputs trajectory (abstract: dict of absolute-time knots, see policies/stitching.py,
            plus 'id', 'inference_start' and 'active_from'), inference_ms (1: the last one)."""

    def __init__(self, policy, *, tag_ids, period: float = INFERENCE_PERIOD_S, first_inference: float = 0.5,
                 realtime: bool = False, tick: float = 0.01, latency: float | None = None):
        super().__init__()
        policy.check_compatible(tag_ids)
        self._policy = policy
        self._tags = list(tag_ids)
        self._realtime = realtime
        # Simulated time from an inference's start to its trajectory taking effect: None, the
        # measured compute time (wall-clock dependent); a number makes a rerun exact.
        self._latency = latency
        self._inputs = {}
        for hand in features.EFFECTORS:
            self._inputs[features.pose_column(hand)] = self.DeclareVectorInputPort(features.pose_column(hand), 7)
        for eff in features.CONTACT_EFFECTORS:
            self._inputs[features.contact_column(eff)] = self.DeclareVectorInputPort(features.contact_column(eff), 1)
            self._inputs[features.tau_column(eff)] = self.DeclareVectorInputPort(features.tau_column(eff), 1)
        for tid in self._tags:
            self._inputs[features.tag_pose_column(tid)] = self.DeclareVectorInputPort(features.tag_pose_column(tid), 7)
            self._inputs[features.tag_tau_column(tid)] = self.DeclareVectorInputPort(features.tag_tau_column(tid), 1)
        # Abstract state: {'active': traj | None, 'pending': traj | None, 'ms': [..], 'next_id': n},
        # entries replaced, never changed in place (systems/replace_only.py)
        self._state = self.DeclareAbstractState(AbstractValue.Make(ReplaceOnlyDict(
            active=None, pending=None, ms=[], next_id=0)))
        self._job = None  # the background thread of real-time mode (not simulation state)
        self._warm_up()
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, first_inference, self._infer)
        self.DeclarePeriodicUnrestrictedUpdateEvent(tick, 0.0, self._activate)
        self.DeclareAbstractOutputPort(
            "trajectory", lambda: AbstractValue.Make(None),
            lambda c, out: out.set_value(c.get_abstract_state(self._state).get_value()["active"]),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.DeclareVectorOutputPort(
            "inference_ms", 1,
            lambda c, out: out.SetFromVector([(c.get_abstract_state(self._state).get_value()["ms"] or [0.0])[-1]]),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    def _warm_up(self, runs: int = 2) -> None:
        """Runs the network before the simulation starts, so the first inference of a trial
        is timed like the others (the first calls trace and allocate)."""
        pose = np.array([0.3, 0.0, 0.9, 1.0, 0.0, 0.0, 0.0])
        signals = {name: (pose.copy() if port.size() == 7 else np.array([features.TAU_MAX if "tau" in name else 0.0]))
                   for name, port in self._inputs.items()}
        for _ in range(runs):
            self._predict(signals, 0.0)

    @property
    def sampler(self) -> str:
        """The policy's sampler spec (flow:20, ddim:20, …)."""
        return self._policy.sampler

    @property
    def latency_s(self) -> float | None:
        """The fixed simulated inference latency (s), or None: the measured compute time."""
        return self._latency

    def inference_ms(self, context) -> list:
        return list(context.get_abstract_state(self._state).get_value()["ms"])

    def _signals(self, context) -> dict:
        return {name: port.Eval(context).copy() for name, port in self._inputs.items()}

    def _predict(self, signals: dict, t0: float) -> tuple[dict, float]:
        state = features.encode_state({k: v if len(v) > 1 else v[0] for k, v in signals.items()}, tag_ids=self._tags)
        wall = time.perf_counter()
        action = self._policy.predict(state)
        ms = (time.perf_counter() - wall) * 1e3
        traj = features.decode_action(action, state)
        traj["time"] = t0 + traj["time"]
        return traj, ms

    def _infer(self, context, state):
        s = ReplaceOnlyDict(context.get_abstract_state(self._state).get_value())
        t = context.get_time()
        signals = self._signals(context)
        if self._realtime:
            if self._job is None or not self._job.is_alive():
                box = {}
                self._job = threading.Thread(target=lambda: box.update(out=self._predict(signals, t)), daemon=True)
                self._job.box = box
                self._job.start()
        else:
            traj, ms = self._predict(signals, t)
            delay = ms / 1e3 if self._latency is None else self._latency
            traj.update(id=s["next_id"], inference_start=t, active_from=t + delay)
            s.update(pending=traj, ms=s["ms"] + [ms], next_id=s["next_id"] + 1)
        state.get_mutable_abstract_state(self._state).set_value(s)
        return EventStatus.Succeeded()

    def _activate(self, context, state):
        s = context.get_abstract_state(self._state).get_value()
        t = context.get_time()
        new = None
        if self._realtime and self._job is not None and not self._job.is_alive() and "out" in self._job.box:
            traj, ms = self._job.box.pop("out")
            traj.update(id=s["next_id"], inference_start=float(traj["time"][0]), active_from=t)
            new = ReplaceOnlyDict(s, active=traj, ms=s["ms"] + [ms], next_id=s["next_id"] + 1)
        elif s["pending"] is not None and t >= s["pending"]["active_from"]:
            new = ReplaceOnlyDict(s, active=s["pending"], pending=None)
        if new is None:
            return EventStatus.DidNothing()
        state.get_mutable_abstract_state(self._state).set_value(new)
        return EventStatus.Succeeded()
