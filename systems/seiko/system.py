"""SEIKO's retargeting as a Drake LeafSystem (docs/seiko.md §Ports): the core
(systems/seiko/retargeting.py) ticking every `params.dt` seconds on the SeikoState held in
the Context's abstract state; the kinematics at the state's q are a cache entry, shared by
the update, the pose outputs and the controller's Jacobians."""
from __future__ import annotations

import time

import numpy as np
from pydrake.common.value import AbstractValue, Value
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import LeafSystem, ValueProducer

from common import signals, timing
from systems.plant_scratch import DeclarePlantScratchCache
from systems.robot_model import CONTACT_EFFECTORS, EFFECTORS, HAND_EFFECTORS
from systems.seiko.kinematics import Kinematics
from systems.seiko.params import FREE, SeikoParams, SeikoState
from systems.seiko.retargeting import SeikoRetargetingQP
from systems.seiko_math import EffectorJacobians, R_to_quat_wxyz


STATUS_FIELDS = ("ticks", "qp_failures", "rejected_commands", "last_qp_ok", "last_command_rejected",
                 "command_clamped", "solve_ms", "right_hand_phase")


class SeikoRetargeting(LeafSystem):
    """SEIKO retargeting as a Drake system, ticking every `params.dt` seconds.

    Inputs (all optional; an unconnected command holds the current pose / contact state):
      robot_state                 57: the station's robot.state_estimated (used at
                                  initialisation only: the retargeting is open loop)
      left_hand.pose_command      7: x, y, z, qw, qx, qy, qz in the world frame
      right_hand.pose_command     7
      right_hand.contact_command  1: 1 = enable the support contact, 0 = disable
      right_hand.wrench_measured  6: measured wrench (gates the planned support force)
    Outputs, for every effector <eff> in left_foot, right_foot, left_hand, right_hand:
      <eff>.contact_state   1: 1 while the contact is in the QP, 0 when free. It becomes 1
                            on the tick an enable request is accepted (contact pose frozen,
                            the normal-force minimum then ramps up at the wrench-rate limit)
                            and stays 1 during a disable until the planned normal force has
                            reached zero and the contact is released; then 0.
      <eff>.contact_phase   1: 0 free, 1 enabled, 2 disabling (force being driven to zero)
      <eff>.pose_retargeted 7: the effector pose of the retargeted configuration
      <eff>.wrench_planned  6: planned [torque, force] on the robot, world frame, about the
                            effector origin (zero when free)
      robot.positions_retargeted  29: retargeted q (base quaternion wxyz, position, joints)
      joint_positions_retargeted  22: joints of it, order robot_model.JOINTS
      joint_torques_planned       22: joint torques of the planned static equilibrium
      contact_states              4: contact_state of all effectors (EFFECTORS order)
      effector_jacobians          abstract EffectorJacobians: the effectors' Jacobians at
                                  the retargeted q (for the controller: one evaluation)
      status                      8: STATUS_FIELDS (counts of ticks, QP failures and
                                  rejected commands; last QP ok; last command rejected; a
                                  command was clamped this tick; solve time ms; right-hand
                                  phase)
    """

    def __init__(self, plant: MultibodyPlant, q0: np.ndarray, params: SeikoParams | None = None,
                 reset_posture: dict | None = None):
        super().__init__()
        self.core = SeikoRetargetingQP(plant, params, reset_posture)
        self.params = self.core.p
        sizes = self.core.sizes
        self._state_robot = self.DeclareVectorInputPort("robot_state", sizes.nx)
        self._pose_in = {e: self.DeclareVectorInputPort(signals.pose_command(e), 7) for e in HAND_EFFECTORS}
        self._contact_in = {e: self.DeclareVectorInputPort(signals.contact_command(e), 1) for e in CONTACT_EFFECTORS}
        self._wrench_in = {e: self.DeclareVectorInputPort(signals.wrench_measured(e), 6) for e in CONTACT_EFFECTORS}
        # the abstract state's model value (never changed: each context starts from a clone)
        self._default = self.core.initial_state(np.asarray(q0, float))
        self._s = self.DeclareAbstractState(AbstractValue.Make(self._default))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.params.dt, 0.0, self._update)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        st = {self.abstract_state_ticket(self._s)}
        # the kinematics at the state's q, once per state (a cache entry with its own scratch
        # plant context): the next tick's update, the poses and the controller's Jacobians
        self._kin_cache = DeclarePlantScratchCache(self, "kinematics", plant, self._calc_kinematics, st)
        self._poses_cache = self.DeclareCacheEntry(
            "effector poses", ValueProducer(allocate=lambda: Value[object](None),
                                            calc=lambda c, v: v.set_value(self._calc_poses(c))),
            prerequisites_of_calc=st)
        self._declare_outputs(st)

    def _declare_outputs(self, st) -> None:
        """The output ports, each computed from the abstract state (ticket `st`)."""
        sizes = self.core.sizes
        effs = list(EFFECTORS)
        for k, e in enumerate(effs):
            self.DeclareVectorOutputPort(signals.contact_state(e), 1,
                                         lambda c, o, e=e: o.SetAtIndex(0, float(self._state(c).effectors[e].phase != FREE)),
                                         prerequisites_of_calc=st)
            self.DeclareVectorOutputPort(f"{e}.contact_phase", 1,
                                         lambda c, o, e=e: o.SetAtIndex(0, float(self._state(c).effectors[e].phase)),
                                         prerequisites_of_calc=st)
            self.DeclareVectorOutputPort(signals.pose_retargeted(e), 7,
                                         lambda c, o, e=e: o.SetFromVector(self._poses(c)[e]),
                                         prerequisites_of_calc=st)
            self.DeclareVectorOutputPort(f"{e}.wrench_planned", 6,
                                         lambda c, o, e=e: o.SetFromVector(self._state(c).effectors[e].wrench),
                                         prerequisites_of_calc=st)
        self.DeclareVectorOutputPort("robot.positions_retargeted", sizes.nq,
                                     lambda c, o: o.SetFromVector(self._state(c).q), prerequisites_of_calc=st)
        self.DeclareVectorOutputPort("joint_positions_retargeted", sizes.joints,
                                     lambda c, o: o.SetFromVector(self._state(c).q[self.core.jq]),
                                     prerequisites_of_calc=st)
        self.DeclareVectorOutputPort("joint_torques_planned", sizes.joints,
                                     lambda c, o: o.SetFromVector(self._state(c).tau), prerequisites_of_calc=st)
        self.DeclareVectorOutputPort("contact_states", len(effs),
                                     lambda c, o: o.SetFromVector(
                                         [float(self._state(c).effectors[e].phase != FREE) for e in effs]),
                                     prerequisites_of_calc=st)
        self.DeclareVectorOutputPort("status", len(STATUS_FIELDS), self._calc_status, prerequisites_of_calc=st)
        self.DeclareAbstractOutputPort(
            "effector_jacobians", lambda: AbstractValue.Make(EffectorJacobians(np.zeros(sizes.nq), {})),
            lambda c, o: o.set_value(self._effector_jacobians(c)), prerequisites_of_calc=st)

    def default_state(self):
        """The SeikoState a new context starts from (the reset posture; a copy)."""
        return self._default.copy()

    def _state(self, context) -> SeikoState:
        return context.get_abstract_state(int(self._s)).get_value()

    def state(self, context) -> SeikoState:
        """The retargeting state in this system's context (read only)."""
        return self._state(context)

    def _poses(self, context) -> dict:
        return self._poses_cache.Eval(context)

    def _kinematics(self, context) -> Kinematics:
        return self._kin_cache.Eval(context).value

    def _calc_kinematics(self, context, scratch):
        # its duration (kin.calc_s) is SEIKO's compute, whoever asks first: the update adds it (once)
        scratch.value = self.core.kinematics(self._state(context).q, scratch.plant_context)

    def _calc_poses(self, context) -> dict:
        poses = self._kinematics(context).poses
        return {e: np.concatenate([p, R_to_quat_wxyz(R)]) for e, (p, R) in poses.items()}

    def _effector_jacobians(self, context) -> EffectorJacobians:
        kin = self._kinematics(context)
        return EffectorJacobians(kin.q, kin.jacobians)

    def _calc_status(self, context, out):
        s = self._state(context)
        out.SetFromVector([s.ticks, s.qp_failures, s.rejected_commands, float(s.last_ok),
                           float(s.last_rejected), float(s.command_clamped), s.solve_ms,
                           float(s.effectors["right_hand"].phase)])

    def _initialize(self, context, state):
        if not self._state_robot.HasValue(context):
            return
        x = self._state_robot.Eval(context)
        s = self.core.initial_state(np.asarray(x[:self.core.nq], float), time=context.get_time())
        state.get_mutable_abstract_state(int(self._s)).set_value(s)

    def _update(self, context, state):
        poses = {e: (port.Eval(context) if port.HasValue(context) else None) for e, port in self._pose_in.items()}
        contacts = {e: (port.Eval(context) if port.HasValue(context) else None)
                    for e, port in self._contact_in.items()}
        wrenches = {e: port.Eval(context) for e, port in self._wrench_in.items() if port.HasValue(context)}
        # SEIKO's own compute: the inputs' evaluation is their sources' (in simulation the
        # plant's contact results behind wrench_measured; on the robot a sensor read)
        # Drake hands the update a copy of the state: it is advanced in place
        new = state.get_mutable_abstract_state(int(self._s)).get_mutable_value()
        # the kinematics at the state's q (the cache entry: computed once per state, maybe
        # already for this tick's controller or poses); their duration is counted here
        kin = self._kinematics(context)
        t0 = time.perf_counter()
        self.core.advance(new, poses, contacts, wrenches or None, kin)
        timing.add("seiko_retargeting", time.perf_counter() - t0 + kin.calc_s)
