"""SEIKO whole-body retargeting (docs/seiko.md, paper §III-E): one QP per tick.

`SeikoRetargetingQP` is the pure-Python core (no Drake system): it keeps a retargeted robot
configuration q and the planned contact wrenches, and advances them each tick by solving
one quadratic program built with MathematicalProgram's matrix API (a sequential
linearisation of the static equilibrium around the current state). A tick: the commands
validated (command_filter, contacts), the contact phases switched (contacts), the free
hands' commands filtered (command_filter), the QP built and solved (qp_assembly, with
d tau / dv from torque_jacobian) and its solution integrated. `SeikoRetargeting`
(systems/seiko/system.py) wraps it as a LeafSystem.

Wrench convention everywhere: 6-D [torque, force] applied by the world on the robot, about
the effector frame's origin, expressed in the world frame (as EffectorContactWrenches
measures it); a point contact (ball hand) carries a force only (torque 0).
"""
from __future__ import annotations

import logging
import math
import time

import numpy as np
from pydrake.multibody.plant import MultibodyPlant

from common import signals
from systems.robot_model import CONTACT_EFFECTORS, EFFECTORS, HAND_EFFECTORS, JOINTS
from systems.seiko.command_filter import CommandFilter, filter_free_hands, take_pose_commands
from systems.seiko.contacts import held_contact, switch_contact, take_contact_commands, wrench_layout
from systems.seiko.kinematics import Kinematics, SeikoRobot
from systems.seiko.params import FREE, EffectorState, SeikoParams, SeikoState
from systems.seiko.qp_assembly import QpAssembly
from systems.seiko.torque_jacobian import TorqueJacobian
from systems.seiko_math import R_to_quat_wxyz, exp9, exp_so3, mul9, quat9, quat_wxyz_to_R

log = logging.getLogger("seiko")


class SeikoRetargetingQP:
    """The retargeting core on the robot-only plant (see the module docstring).

    Its parts hold scratch only (plant contexts, per-shape solvers, memos), each fully set
    before it is read; whatever a tick hands to the next is in SeikoState (the system's
    Context), so two contexts of one system never see each other
    (tests/test_two_contexts.py).
    """

    def __init__(self, plant: MultibodyPlant, params: SeikoParams | None = None,
                 reset_posture: dict | None = None):
        self.p = params or SeikoParams()
        self.robot = SeikoRobot(plant)
        self.torque_jacobian = TorqueJacobian(self.robot, self.p.fd_columns_per_tick)
        self.qp = QpAssembly(self.robot, self.p, self.torque_jacobian, reset_posture)
        # what callers read of the robot (the system's ports, the bench, the tests)
        r = self.robot
        self.plant, self.sizes, self.nq, self.nv = plant, r.sizes, r.nq, r.nv
        self.frames, self.kind, self.jq, self.jv, self.mass = r.frames, r.kind, r.jq, r.jv, r.mass

    # ------------------------------------------------------------------ kinematics
    def kinematics(self, q: np.ndarray, ctx=None) -> Kinematics:
        """The kinematics at q (SeikoRobot.kinematics)."""
        return self.robot.kinematics(q, ctx)

    def joint_torques(self, kin: Kinematics, effectors: dict) -> np.ndarray:
        """tau = -(g + sum J_i^T w_i) on the joint rows (static equilibrium, torques eliminated)."""
        return self.robot.joint_torques(kin, effectors)

    def equilibrium_residual(self, kin: Kinematics, effectors: dict) -> np.ndarray:
        """Floating-base rows of g(q) + J^T λ (6: torque about the base origin, force)."""
        return self.robot.equilibrium_residual(kin, effectors)

    # ------------------------------------------------------------------ state
    def initial_state(self, q: np.ndarray, contacts=signals.FEET, time: float = 0.0) -> SeikoState:
        """State at the robot positions q, the given effectors in contact (frozen where they
        are), wrenches from a one-off QP (equilibrium + contact constraints, least norm)."""
        kin = self.kinematics(q)
        R0 = quat_wxyz_to_R(np.asarray(q[:4], float))
        yaw = math.atan2(R0[1, 0], R0[0, 0])
        R_base_reset = exp_so3(np.array([0.0, 0.0, yaw]))  # upright, initial heading
        effs, filters, last = {}, {}, {}
        for e in EFFECTORS:
            p, R = kin.poses[e]
            effs[e] = (held_contact(self.kind[e], self.p, (p, R), time) if e in contacts
                       else EffectorState(switch_time=time))
            if e in HAND_EFFECTORS:
                filters[e] = CommandFilter.at(p, R)
                last[e] = np.concatenate([p, R_to_quat_wxyz(R)])
        lam = self.qp.initial_wrenches(kin, effs)
        for e, w in lam.items():
            effs[e].wrench = w
        state = SeikoState(q=np.array(q, float), effectors=effs, filters=filters, last_command=last,
                           last_contact_command={e: float(effs[e].phase != FREE) for e in CONTACT_EFFECTORS},
                           tau=self.joint_torques(kin, effs), dtau=np.zeros((len(JOINTS), self.nv)),
                           dv_prev=np.zeros(self.nv), time=time, R_base_reset=R_base_reset)
        self.refresh_dtau(state, state.tau, self.torque_jacobian.columns, kin)
        return state

    def refresh_dtau(self, s: SeikoState, tau: np.ndarray, columns, kin: Kinematics | None = None) -> None:
        """Finite-difference columns of d tau / dv at s.q (TorqueJacobian.refresh)."""
        self.torque_jacobian.refresh(s, tau, columns, kin)

    # ------------------------------------------------------------------ one tick
    def step(self, state: SeikoState, pose_commands: dict, contact_commands: dict,
             wrench_measured: dict | None = None) -> SeikoState:
        """Advances the state by one tick; returns the new state (the argument is not changed).

        pose_commands: {hand: 7-vector}; contact_commands: {contact effector: 0/1};
        wrench_measured: {contact effector: 6-vector} or None (no force gating)."""
        s = state.copy()
        self.advance(s, pose_commands, contact_commands, wrench_measured)
        return s

    def advance(self, s: SeikoState, pose_commands: dict, contact_commands: dict,
                wrench_measured: dict | None = None, kin: Kinematics | None = None) -> None:
        """`step` in place: advances `s` itself by one tick (the system's update does this on
        the copy of the state that Drake hands it). `kin`: the kinematics at s.q, when the
        caller has them (the system's cache entry); else computed here."""
        t0 = time.perf_counter()
        s.ticks += 1
        s.time += self.p.dt
        s.last_rejected = False
        s.command_clamped = False
        if kin is None:
            kin = self.kinematics(s.q)
        take_pose_commands(s, pose_commands)
        take_contact_commands(s, contact_commands)
        for e in CONTACT_EFFECTORS:
            switch_contact(s, e, self.kind[e], kin, wrench_measured, self.p)
        filter_free_hands(self.p, s, kin)
        self._solve_tick(s, kin, wrench_measured)
        s.solve_ms = (time.perf_counter() - t0) * 1e3

    def _solve_tick(self, s: SeikoState, kin: Kinematics, wrench_measured) -> None:
        """The tick's QP; its solution integrated, or on failure the last solution held."""
        x, tau_pred = self.qp.solve(s, kin, wrench_measured)
        if x is None:
            s.dv_prev = np.zeros(self.nv)
            s.qp_failures += 1
            s.last_ok = False
            if s.qp_failures <= 5 or s.qp_failures % 500 == 0:
                log.warning("SEIKO: retargeting QP failed at t=%.3f s (%s); holding the last solution "
                            "(%d failures)", s.time, s.qp_failure, s.qp_failures)
        else:
            s.last_ok = True
            self._integrate(s, x)
            s.tau = tau_pred

    def _integrate(self, s: SeikoState, x: np.ndarray) -> None:
        """q and the planned wrenches moved by the QP's solution x = [dv, dλ]."""
        dv = x[:self.nv]
        s.dv_prev = dv.copy()
        q = s.q
        R = mul9(exp9(dv[:3].tolist()), quat9(q[:4].tolist()))
        q[:4] = R_to_quat_wxyz(np.array(R).reshape(3, 3))
        q[4:7] += dv[3:6]
        q[self.jq] += dv[self.jv]
        layout, _ = wrench_layout(s.effectors, self.kind, self.nv)
        for e, k, m in layout:
            if m == 6:
                s.effectors[e].wrench = s.effectors[e].wrench + x[k:k + 6]
            else:
                s.effectors[e].wrench[3:] = s.effectors[e].wrench[3:] + x[k:k + 3]
