"""SEIKO controller (docs/seiko.md): joint-flexibility compensation with contact-force feedback.

The plant's joints are PD position servos, tau = K (theta_cmd - theta) (+ damping), with K the
SEIKO stiffness (robot_model.STIFFNESS). To realise the planned torques the command is offset:

    theta_cmd = theta_ret + clamp(K^-1 tau_cmd, +-0.5 rad) + dtheta_damping
    tau_cmd   = clamp(tau_plan - sum_i J_i^T[joints] dλ_i, effort limits)

dλ_i integrates the wrench error of each enabled foot, d/dt dλ_i = k_i (λ_plan - λ_meas)
(measured from the plant's contact results through EffectorContactWrenches), clamped; after
a release it fades out (time constant release_fade) so the command does not step. Only the
CoP torques and the normal-force split of the feet are regulated (tangential forces are
internal forces). A supporting hand's normal force is regulated in position (admittance):
its error moves the hand along the normal through the arm joints, d/dt dp = k (f_meas -
f_plan); a stiff contact needs only millimetres, where a torque offset would saturate the
joints' effort limits (hand_force_loop = "torque" keeps the dλ integrator for hands too). Free hands get a "damping" admittance:
past a deadband of 10 N of measured force the hand yields at 0.003 m/s per N (mapped to the
arm joints by the damped pseudo-inverse of the hand Jacobian) and returns when the force is
gone. Jacobians are evaluated at the retargeted configuration on the robot-only plant, or
read from the retargeting's `effector_jacobians` port when it holds them at the same q.
"""
from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import LeafSystem

from common import signals, timing
from systems.robot_model import EFFECTORS, HAND_EFFECTORS, JOINTS, STIFFNESS, robot_sizes
from systems.seiko_math import EffectorJacobians

EFFS = list(EFFECTORS)
# Regulated wrench components (world frame; the contact surfaces here are horizontal):
# feet: the CoP torques and the normal force (its common part removed); hands: the normal
# force. Tangential forces and yaw torques are internal forces: not regulated (no windup).
FOOT_MASK = np.array([1.0, 1.0, 0.0, 0.0, 0.0, 1.0])
HAND_MASK = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])


@dc.dataclass
class SeikoControllerParams:
    dt: float = 0.004
    stiffness: np.ndarray = dc.field(default_factory=lambda: STIFFNESS.copy())
    force_gain_foot: float = 2.0  # 1/s, integral gain of the wrench error of a foot
    force_gain_hand: float = 10.0  # 1/s, of the hand's force error (hand_force_loop "torque")
    # "position": a hand's normal-force error moves the hand along the normal (admittance,
    # m/s per N) through its arm joints instead of offsetting the torques: a stiff contact
    # needs only mm, and no torque clamp saturates the loop.
    hand_force_loop: str = "position"
    hand_admittance: float = 1e-4  # m/s per N
    hand_admittance_limit: float = 0.03  # m
    force_offset_limit_foot: float = 60.0  # N (Nm for torques) of dλ
    force_offset_limit_hand: float = 300.0  # N
    offset_limit: float = 0.5  # rad, |K^-1 tau_cmd|
    release_fade: float = 1.0  # s, time constant of the force offset's fade after a release
    torque_limit_scale: float = 0.9  # tau_cmd clamp, fraction of the effort limit
    damping_deadband: float = 10.0  # N
    damping_gain: float = 0.003  # m/s per N past the deadband
    damping_return: float = 0.5  # s, time constant of the return when no force
    damping_limit: float = 0.10  # m


# arm joints (indices into JOINTS) of each hand
ARM_OF = {h: [JOINTS.index(f"arm_{h.split('_')[0]}_{i}_joint") for i in range(1, 5)] for h in HAND_EFFECTORS}


class SeikoControllerCore:
    """One tick of the controller, pure Python (state passed in and returned)."""

    def __init__(self, plant: MultibodyPlant, params: SeikoControllerParams | None = None):
        self.plant = plant
        self.p = params or SeikoControllerParams()
        self.sizes = robot_sizes(plant)
        # scratch (set to the retargeted q at every step before use): the state is in xc
        self.ctx = plant.CreateDefaultContext()
        robot = plant.GetModelInstanceByName("talos")
        self.frames = {e: plant.GetFrameByName(EFFECTORS[e][0], robot) for e in EFFS}
        joints = [plant.GetJointByName(j, robot) for j in JOINTS]
        self.jv = np.array([j.velocity_start() for j in joints])
        self.jq = np.array([j.position_start() for j in joints])
        by_joint = {plant.get_joint_actuator(i).joint().name(): plant.get_joint_actuator(i)
                    for i in plant.GetJointActuatorIndices(robot)}
        self.effort = np.array([by_joint[j].effort_limit() for j in JOINTS])
        self.nstate = 6 * len(EFFS) + 3 * len(HAND_EFFECTORS)
        self._W = plant.world_frame()
        self._zero3 = np.zeros(3)
        self._damp3 = 1e-2 * np.eye(3)
        self._point = [EFFECTORS[e][1] == "point" for e in EFFS]
        self._arm_v = {h: self.jv[arm] for h, arm in ARM_OF.items()}
        self._tau_lim = self.p.torque_limit_scale * self.effort

    def zero_state(self) -> np.ndarray:
        return np.zeros(self.nstate)

    def _jacobian(self, e, jac):
        """Effector e's Jacobian at this step's q: from `jac` (the retargeting's, same q) or
        evaluated on the scratch context (set to q by step)."""
        if jac is not None:
            return jac[e]
        return self.plant.CalcJacobianSpatialVelocity(self.ctx, JacobianWrtVariable.kV, self.frames[e],
                                                      self._zero3, self._W, self._W)

    def _arm_offset(self, e, dp, dtheta, jac, J=None) -> None:
        """Adds to dtheta the arm joint offsets that move hand e by dp (damped pseudo-inverse)."""
        if J is None:
            J = self._jacobian(e, jac)
        arm = ARM_OF[e]
        Ja = J[3:, self._arm_v[e]]
        dtheta[arm] += Ja.T @ np.linalg.solve(Ja @ Ja.T + self._damp3, dp)

    def step(self, xc: np.ndarray, q_ret, tau_plan, contact, w_plan: dict, w_meas: dict,
             jacobians: EffectorJacobians | None = None):
        """Returns (new controller state, joint position command). `jacobians`: the
        effectors' Jacobians if the caller has them; used only if taken at q_ret exactly.

        A non-finite measured wrench is no measurement: that effector's wrench error is taken
        as zero this tick (its integrators hold), so one NaN on the wire never enters the
        state and the loop goes on as soon as valid wrenches resume (docs/hardware.md)."""
        p = self.p
        w_meas = {e: (w if np.isfinite(w).all() else np.asarray(w_plan.get(e, np.zeros(6)), float))
                  for e, w in ((e, np.asarray(w, float)) for e, w in w_meas.items())}
        xc = np.array(xc, float)  # a copy
        dl = xc[:6 * len(EFFS)].reshape(len(EFFS), 6)
        dp = xc[6 * len(EFFS):].reshape(len(HAND_EFFECTORS), 3)
        jac = jacobians.J if jacobians is not None and np.array_equal(jacobians.q, q_ret) else None
        if jac is None:
            self.plant.SetPositions(self.ctx, q_ret)
        tau = np.array(tau_plan, float)
        dtheta = np.zeros(len(JOINTS))
        on = [c > 0.5 for c in np.asarray(contact, float).tolist()]
        feet = [k for k, e in enumerate(EFFS) if not self._point[k] and on[k]]
        fz_mean = sum(float(w_plan[EFFS[k]][5] - w_meas[EFFS[k]][5]) for k in feet) / len(feet) if feet else 0.0
        for k, e in enumerate(EFFS):
            self._effector(k, e, on[k], dl, dp, tau, dtheta, fz_mean, w_plan, w_meas, jac)
        tau = np.minimum(np.maximum(tau, -self._tau_lim), self._tau_lim)
        offset = np.minimum(np.maximum(tau / p.stiffness, -p.offset_limit), p.offset_limit)
        cmd = np.asarray(q_ret)[self.jq] + offset + dtheta
        return xc, cmd

    def _effector(self, k, e, in_contact, dl, dp, tau, dtheta, fz_mean, w_plan, w_meas, jac) -> None:
        """Effector e's force feedback (in place on its rows of dl, dp and on tau, dtheta)."""
        p, dt = self.p, self.p.dt
        point = self._point[k]
        J = None
        if in_contact and point and p.hand_force_loop == "position":
            h = HAND_EFFECTORS.index(e)
            err = float(w_meas[e][5] - w_plan[e][5])  # the surfaces are horizontal here
            dp[h, 2] = min(max(float(dp[h, 2]) + p.hand_admittance * err * dt, -p.hand_admittance_limit),
                           p.hand_admittance_limit)
            dp[h, :2] = 0.0
            dl[k] = 0.0
            self._arm_offset(e, dp[h], dtheta, jac)
            return
        if in_contact:
            err = (np.asarray(w_plan[e]) - np.asarray(w_meas[e])) * (HAND_MASK if point else FOOT_MASK)
            if not point:
                err[5] -= fz_mean  # the feet's common normal force is set by gravity
            gain = p.force_gain_hand if point else p.force_gain_foot
            lim = p.force_offset_limit_hand if point else p.force_offset_limit_foot
            dl[k] = np.minimum(np.maximum(dl[k] + gain * dt * err, -lim), lim)
            J = self._jacobian(e, jac)
            tau -= J.T[self.jv] @ dl[k]
        else:
            # released: the offset fades out (no step in the command at the release)
            dl[k] *= max(0.0, 1.0 - dt / p.release_fade)
            if dl[k].any():
                J = self._jacobian(e, jac)
                tau -= J.T[self.jv] @ dl[k]
        if e in HAND_EFFECTORS:
            h = HAND_EFFECTORS.index(e)
            if in_contact:
                dp[h] = 0.0
                return
            fx, fy, fz = w_meas[e][3:].tolist()
            fn = math.sqrt(fx * fx + fy * fy + fz * fz)
            if fn > p.damping_deadband:
                dp[h] += p.damping_gain * (fn - p.damping_deadband) * (w_meas[e][3:] / fn) * dt
                n = math.sqrt(float(dp[h] @ dp[h]))
                if n > p.damping_limit:
                    dp[h] *= p.damping_limit / n
            else:
                dp[h] *= max(0.0, 1.0 - dt / p.damping_return)
            if dp[h].any():
                self._arm_offset(e, dp[h], dtheta, jac, J)


class SeikoController(LeafSystem):
    """SEIKO controller as a Drake system (see the module docstring), ticking every dt.

    Inputs:  robot_state (57, the station's robot.state_estimated), robot.positions_retargeted
             (29), joint_torques_planned (22), contact_states (4, EFFECTORS order),
             <eff>.wrench_planned (6) and <eff>.wrench_measured (6) for each effector;
             optional effector_jacobians (abstract EffectorJacobians, the
             retargeting's port): Jacobians used when taken at positions_retargeted.
    Output:  robot.joint_position_command (22, order robot_model.JOINTS), to the station.
    """

    def __init__(self, plant: MultibodyPlant, params: SeikoControllerParams | None = None,
                 initial_command: np.ndarray | None = None):
        super().__init__()
        self.core = SeikoControllerCore(plant, params)
        self.params = self.core.p
        sizes = self.core.sizes
        n = sizes.joints
        self._robot_state = self.DeclareVectorInputPort("robot_state", sizes.nx)
        self._q_ret = self.DeclareVectorInputPort("robot.positions_retargeted", sizes.nq)
        self._tau = self.DeclareVectorInputPort("joint_torques_planned", n)
        self._contact = self.DeclareVectorInputPort("contact_states", len(EFFS))
        self._w_plan = {e: self.DeclareVectorInputPort(f"{e}.wrench_planned", 6) for e in EFFS}
        self._w_meas = {e: self.DeclareVectorInputPort(signals.wrench_measured(e), 6) for e in EFFS}
        self._jac_in = self.DeclareAbstractInputPort(
            "effector_jacobians", AbstractValue.Make(EffectorJacobians(np.zeros(sizes.nq), {})))
        init = np.zeros(self.core.nstate + n)
        if initial_command is not None:
            init[self.core.nstate:] = initial_command
        self._x = self.DeclareDiscreteState(init)
        self.DeclarePeriodicDiscreteUpdateEvent(self.params.dt, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update_init)
        self.DeclareStateOutputPort("controller_state", self._x)
        self.DeclareVectorOutputPort(
            "robot.joint_position_command", n,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).value()[self.core.nstate:]),
            prerequisites_of_calc={self.discrete_state_ticket(self._x)})

    def _compute(self, context, xc):
        w_plan = {e: port.Eval(context) for e, port in self._w_plan.items()}
        w_meas = {e: port.Eval(context) for e, port in self._w_meas.items()}
        q_ret, tau, contact = self._q_ret.Eval(context), self._tau.Eval(context), self._contact.Eval(context)
        jac = self._jac_in.Eval(context) if self._jac_in.HasValue(context) else None
        with timing.timed("seiko_controller"):  # its own compute (inputs are their sources')
            return self.core.step(xc, q_ret, tau, contact, w_plan, w_meas, jac)

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._x).value()
        xc, cmd = self._compute(context, x[:self.core.nstate])
        discrete_state.get_mutable_vector(self._x).SetFromVector(np.concatenate([xc, cmd]))

    def _update_init(self, context, discrete_state):
        # the first command: flexibility compensation of the (initial) plan, no feedback yet
        zero = self.core.zero_state()
        _, cmd = self.core.step(zero, self._q_ret.Eval(context), self._tau.Eval(context),
                                np.zeros(len(EFFS)), {}, {e: np.zeros(6) for e in EFFS})
        discrete_state.get_mutable_vector(self._x).SetFromVector(np.concatenate([zero, cmd]))
