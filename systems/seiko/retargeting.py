"""SEIKO whole-body retargeting (docs/seiko.md, paper §III-E): one QP per tick.

`SeikoRetargetingQP` is the pure-Python core (no Drake system): it keeps a retargeted robot
configuration q and the planned contact wrenches, and advances them each tick by solving
one quadratic program built with MathematicalProgram's matrix API and solved by OSQP
(a sequential linearisation of the static equilibrium around the current state).
`SeikoRetargeting` wraps it as a LeafSystem.

Variables: x = [dv (28: floating base [w, v] + 22 joints, one tick's displacement),
                dλ (6 per enabled foot, 3 per enabled point contact)].
Joint torques are eliminated: tau = -(g(q) + sum J_i^T w_i)[joints]; the six floating-base
rows of the equilibrium are equality constraints (written as the net wrench about the world
origin, with the current residual so drift is corrected).

Wrench convention everywhere: 6-D [torque, force] applied by the world on the robot, about
the effector frame's origin, expressed in the world frame (as EffectorContactWrenches
measures it); a point contact (ball hand) carries a force only (torque 0).
"""
from __future__ import annotations

import dataclasses as dc
import logging
import math
import time
import typing

import numpy as np
from pydrake.common.value import AbstractValue, Value
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import MathematicalProgram
from pydrake.systems.framework import LeafSystem, ValueProducer

from common import timing
from systems.robot_model import CONTACT_EFFECTORS, EFFECTORS, HALF_SITTING, HAND_EFFECTORS, JOINTS, robot_sizes
from systems.plant_scratch import DeclarePlantScratchCache
from systems.seiko_qp import EMPTY, SeikoQpSolver, make_qp_solver
from systems.seiko_math import (EffectorJacobians, R_to_quat_wxyz, clamp3, clamp_norm, clamped_pose_error, cross, exp9, exp_so3,
                                log9, log_so3, mat9, mul9, mul9t, pose_error, quat9, quat_wxyz_to_R, skew)

log = logging.getLogger("seiko")

GRAVITY = 9.81
FREE, ENABLED, DISABLING = 0, 1, 2  # contact phases of an effector


@dc.dataclass
class SeikoParams:
    """Parameters of the retargeting (the values of docs/seiko.md unless noted)."""

    dt: float = 0.004  # s, one tick (the plant step in simulation; 0.002 on the robot)
    # --- costs (weighted least squares) ---
    w_hand_pos: float = 200.0  # per m^2, free-hand position error (dominates the regularisation)
    # a hand just released tracks stiffly for release_hold s (it must not dip into the surface)
    w_hand_pos_released: float = 200.0
    release_hold: float = 1.0
    w_hand_rot: float = 0.5  # per rad^2, free-hand orientation error (left hand: a tool)
    w_ball_rot: float = 1e-3  # per rad^2, orientation of the ball hand (a point: nearly free)
    w_foot_pos: float = 1000.0  # per m^2 (feet only when not in contact: never in these tasks)
    w_foot_rot: float = 100.0
    pose_clamp_pos: float = 0.04  # m, per-tick clamp of the pose error
    pose_clamp_rot: float = math.radians(10.0)  # rad
    w_posture: float = 0.05  # per rad^2, toward the reset posture (arms)
    w_posture_legs: float = 5.0  # per rad^2, legs (stiff: to reach, the trunk leans and the CoM moves)
    w_posture_torso: float = 0.01  # per rad^2, torso joints (free to lean and turn)
    posture_clamp: float = math.radians(10.0)
    w_base_rot: float = 1.0  # per rad^2, pelvis orientation toward the reset (upright) one
    # per rad^2 of one tick's displacement: ~250 x the posture weights, so a posture error is
    # corrected in about a second, not at the velocity limit (a fast null-space drift of
    # the arm makes the real contact forces jump)
    w_velocity: float = 10.0
    w_acceleration: float = 20.0  # per rad^2 of its change from the last tick (smooth transitions)
    w_torque: float = 1e-6  # per (Nm)^2, next-step joint torques
    w_wrench: float = 1e-4  # per N^2, next-step wrench toward its target
    w_wrench_hand: float = 1e-4  # per N^2, an enabled hand's force toward its target (weak: the QP may trade it)
    w_wrench_disable: float = 1.0  # per N^2, the wrench of a contact being released
    w_momentum: float = 1e-4  # per m^2 of one tick's CoM displacement
    # --- inequalities ---
    joint_limit_margin: float = math.radians(3.0)
    velocity_scale: float = 0.2  # |v| <= 0.2 x URDF limit
    base_velocity_limit: float = 0.5  # rad/s, m/s of the floating base (loose)
    torque_scale: float = 0.65  # |tau| <= 0.65 x effort limit
    friction: float = 0.6
    cop_x: float = 0.04  # |tau_y| <= cop_x fz (sole length)
    cop_y: float = 0.03  # |tau_x| <= cop_y fz (sole width)
    foot_force: tuple = (100.0, 1000.0)  # N, normal force range of an enabled foot
    hand_force: tuple = (10.0, 150.0)  # N, normal force range of an enabled hand
    foot_wrench_rate: float = 60.0  # N/s (Nm/s for torques)
    hand_wrench_rate: float = 10.0  # N/s
    # Normal force the wrench cost pulls an enabled hand contact toward (N), gated by the
    # measured force when the measured wrench input is connected: while the measured normal
    # force is below half the planned one minus hand_force_gate (hand in the air), the
    # target is held at the planned force, so an enable in the air plans only the minimum.
    hand_force_target: float = 140.0
    hand_force_gate: float = 5.0
    # A disabling hand is released once its planned normal force has reached zero and the
    # measured one is below this (N): the hand then leaves a surface that no longer pushes.
    hand_release_force: float = 3.0
    # --- command filtering (free effectors) ---
    clamp_radius_pos: float = 0.03  # m around the current retargeted pose
    clamp_radius_rot: float = 0.2  # rad
    lowpass_hz: float = 2.0
    max_lin_vel: float = 0.2  # m/s
    max_lin_acc: float = 2.0  # m/s^2
    max_ang_vel: float = 1.0  # rad/s
    max_ang_acc: float = 3.0  # rad/s^2
    # --- solver ---
    fd_columns_per_tick: int = 3  # columns of d tau/dq refreshed per tick (25 in all)
    wrench_scale: float = 40.0  # N: unit of the wrench-rate variables in the solver
    solver: str = "osqp"  # "osqp" or "clarabel": behind the active set, and the initial wrenches
    osqp_eps: float = 1e-4  # with polishing; bounded iterations keep the tick time bounded
    osqp_max_iter: int = 1000
    osqp_accept_primal_res: float = 1e-3  # an iteration-limited iterate below this is used


@dc.dataclass
class CommandFilter:
    """Per-effector command pipeline: sphere clamp -> 2 Hz low-pass -> bang-bang limits."""

    p_lp: np.ndarray
    R_lp: np.ndarray
    p: np.ndarray
    R: np.ndarray
    v: np.ndarray = dc.field(default_factory=lambda: np.zeros(3))
    w: np.ndarray = dc.field(default_factory=lambda: np.zeros(3))

    @staticmethod
    def at(p, R) -> "CommandFilter":
        return CommandFilter(p.copy(), R.copy(), p.copy(), R.copy())

    def copy(self) -> "CommandFilter":
        return CommandFilter(self.p_lp.copy(), self.R_lp.copy(), self.p.copy(), self.R.copy(),
                             self.v.copy(), self.w.copy())


def _bang_bang(err, vel, vmax: float, amax: float, dt: float):
    """Per-axis time-optimal approach of an error to zero: returns (step, new velocity), as
    lists. (Plain floats: three axes, where numpy's per-call overhead would dominate.)"""
    out = []
    da = amax * dt
    for e, v in zip(err, vel):
        a = abs(e)
        v_des = math.copysign(min(vmax, math.sqrt(2.0 * amax * a)), e) if e != 0.0 else 0.0
        if abs(v_des) * dt > a:  # never overshoot within one tick
            v_des = e / dt
        out.append(v + min(da, max(-da, v_des - v)))
    return [v * dt for v in out], out


@dc.dataclass
class EffectorState:
    phase: int = FREE
    p_contact: np.ndarray = dc.field(default_factory=lambda: np.zeros(3))
    R_contact: np.ndarray = dc.field(default_factory=lambda: np.eye(3))
    wrench: np.ndarray = dc.field(default_factory=lambda: np.zeros(6))  # planned, world
    fmin: float = 0.0  # current normal-force minimum (ramps after an enable)
    switch_time: float = 0.0  # time of the last contact state change

    def copy(self) -> "EffectorState":
        return EffectorState(self.phase, self.p_contact.copy(), self.R_contact.copy(),
                             self.wrench.copy(), self.fmin, self.switch_time)


@dc.dataclass
class SeikoState:
    """Everything the retargeting carries from one tick to the next."""

    q: np.ndarray  # retargeted robot positions (29)
    effectors: typing.Dict[str, EffectorState]
    filters: typing.Dict[str, CommandFilter]
    last_command: typing.Dict[str, np.ndarray]  # last valid pose command (7) per hand
    last_contact_command: typing.Dict[str, float]
    tau: np.ndarray  # planned joint torques (22)
    # d tau / d v (22 x 28), refreshed a few columns per tick by finite differences
    dtau: np.ndarray
    dv_prev: np.ndarray  # last tick's dv (28)
    time: float = 0.0
    ticks: int = 0
    qp_failures: int = 0
    rejected_commands: int = 0
    last_ok: bool = True
    last_rejected: bool = False
    command_clamped: bool = False
    # the last QP's active set and solution, per set of enabled contacts (the solver's warm start)
    qp_warm_start: dict = dc.field(default_factory=dict)
    qp_method: str = ""  # how the last QP was solved: active_set, osqp or failed
    qp_failure: object = None  # why the last failed QP failed
    solve_ms: float = 0.0  # the last tick's compute time (the status port reports it)
    R_base_reset: np.ndarray = dc.field(default_factory=lambda: np.eye(3))  # upright pelvis target

    def __deepcopy__(self, memo):  # Drake clones abstract state with deepcopy: keep it cheap
        return self.copy()

    def copy(self) -> "SeikoState":
        """A copy sharing nothing that a tick changes in place (R_base_reset and the warm
        starts' entries are only ever replaced). Field by field, not dc.replace: Drake
        copies the state twice per tick."""
        new = object.__new__(SeikoState)
        d = new.__dict__
        d.update(self.__dict__)
        d["q"], d["tau"], d["dtau"], d["dv_prev"] = self.q.copy(), self.tau.copy(), self.dtau.copy(), self.dv_prev.copy()
        d["effectors"] = {k: v.copy() for k, v in self.effectors.items()}
        d["filters"] = {k: v.copy() for k, v in self.filters.items()}
        d["last_command"] = {k: v.copy() for k, v in self.last_command.items()}
        d["last_contact_command"] = dict(self.last_contact_command)
        d["qp_warm_start"] = dict(self.qp_warm_start)
        return new


def contact_rows(kind: str, p: SeikoParams):
    """Inequality rows C w <= 0 on the local wrench [tau; f] (plane) or force f (point),
    without the normal-force bounds (those are separate rows n^T f in [fmin, fmax])."""
    mu = p.friction
    if kind == "point":
        return np.array([[1, 0, -mu], [-1, 0, -mu], [0, 1, -mu], [0, -1, -mu]], float)
    X, Y = p.cop_x, p.cop_y
    rows = []
    # friction pyramid on forces (columns 3..5)
    for r in ([0, 0, 0, 1, 0, -mu], [0, 0, 0, -1, 0, -mu], [0, 0, 0, 0, 1, -mu], [0, 0, 0, 0, -1, -mu]):
        rows.append(r)
    # CoP: |tau_x| <= Y fz, |tau_y| <= X fz
    rows += [[1, 0, 0, 0, 0, -Y], [-1, 0, 0, 0, 0, -Y], [0, 1, 0, 0, 0, -X], [0, -1, 0, 0, 0, -X]]
    # yaw rows of the rectangular contact wrench cone (Caron et al. 2015)
    for s1 in (1, -1):
        for s2 in (1, -1):
            # tau_z >= -mu(X+Y) fz + |Y fx - mu tau_x| + |X fy - mu tau_y|
            rows.append([-s1 * mu, -s2 * mu, -1, s1 * Y, s2 * X, -mu * (X + Y)])
            # tau_z <= mu(X+Y) fz - |Y fx + mu tau_x| - |X fy + mu tau_y|
            rows.append([s1 * mu, s2 * mu, 1, s1 * Y, s2 * X, -mu * (X + Y)])
    return np.array(rows, float)


class SeikoRetargetingQP:
    """The retargeting core on the robot-only plant (see the module docstring)."""

    def __init__(self, plant: MultibodyPlant, params: SeikoParams | None = None,
                 reset_posture: dict | None = None):
        self.plant = plant
        self.p = params or SeikoParams()
        # Scratch, not state: the plant contexts (self.ctx, self.ctx_fd) and the per-shape
        # solvers (self._solvers) are fully set by every use before they are read. Whatever a
        # tick hands to the next is in SeikoState (the system's Context), so two contexts of
        # one system never see each other (tests/test_two_contexts.py).
        self.ctx = plant.CreateDefaultContext()
        robot = plant.GetModelInstanceByName("talos")
        self.robot = robot
        self.sizes = robot_sizes(plant)  # the robot-only plant (floating base + 22 joints)
        self.nq, self.nv = self.sizes.nq, self.sizes.nv
        self.frames = {e: plant.GetFrameByName(EFFECTORS[e][0], robot) for e in EFFECTORS}
        self.kind = {e: EFFECTORS[e][1] for e in EFFECTORS}
        joints = [plant.GetJointByName(j, robot) for j in JOINTS]
        self.jv = np.array([j.velocity_start() for j in joints])
        self.jq = np.array([j.position_start() for j in joints])
        self._q_of_v = dict(zip(self.jv.tolist(), self.jq.tolist()))  # joint velocity -> position index
        self.q_lo = np.array([j.position_lower_limits()[0] for j in joints])
        self.q_hi = np.array([j.position_upper_limits()[0] for j in joints])
        self.v_max = np.array([j.velocity_upper_limits()[0] for j in joints])
        by_joint = {plant.get_joint_actuator(i).joint().name(): plant.get_joint_actuator(i)
                    for i in plant.GetJointActuatorIndices(robot)}
        self.effort = np.array([by_joint[j].effort_limit() for j in JOINTS])
        self.mass = plant.CalcTotalMass(self.ctx, [robot])
        self.mg = np.array([0.0, 0.0, -self.mass * GRAVITY])
        posture = dict(HALF_SITTING if reset_posture is None else reset_posture)
        self.q_reset = np.array([posture.get(j, 0.0) for j in JOINTS])
        self._w_post = np.array([self.p.w_posture_torso if j.startswith("torso") else
                                 self.p.w_posture_legs if j.startswith("leg") else self.p.w_posture
                                 for j in JOINTS])
        self._solvers = {}  # enabled contacts -> SeikoQpSolver (warm-start data is in the state)
        self._frame_memo = {}  # (effector, R_contact bytes) -> _contact_frame's matrices
        self._D = {}  # enabled contacts -> the variables' scale
        # constant parts of the QP
        p = self.p
        self._cone = {kind: contact_rows(kind, p) for kind in ("plane", "point")}
        self._diag_v = (np.arange(self.nv), np.arange(self.nv))
        self._H_diag_v = np.full(self.nv, p.w_velocity + p.w_acceleration)
        self._H_diag_v[self.jv] += self._w_post
        self._H_diag_v[0:3] += p.w_base_rot
        self._foot_target = np.array([0, 0, 0, 0, 0, -self.mg[2] / 2.0])
        self._foot_wrench_weights = p.w_wrench * np.array([1, 1, 1, 1, 1, 0.01])
        self._vel_step = p.velocity_scale * self.v_max * p.dt
        self._q_lo_m = self.q_lo + p.joint_limit_margin
        self._q_hi_m = self.q_hi - p.joint_limit_margin
        self._torque_lim = p.torque_scale * self.effort
        self._skew_mg = skew(self.mg)
        self._eye3 = np.eye(3)
        self._zero3 = np.zeros(3)
        self._w_com_torque = np.concatenate([np.full(3, p.w_momentum), np.full(len(JOINTS), p.w_torque)])
        # the one-off QP of the initial wrenches; each tick's QP has its SeikoQpSolver
        self.solver, self.options = make_qp_solver(p.solver, osqp_eps=p.osqp_eps, osqp_max_iter=p.osqp_max_iter)
        self._W = plant.world_frame()
        self._gvec = plant.gravity_field().gravity_vector()
        self._mass_all = plant.CalcTotalMass(self.ctx)
        self._check_momentum_rows()
        self.ctx_fd = plant.CreateDefaultContext()
        # columns of d tau / dv that matter: base rotation (gravity direction) and joints;
        # a base translation changes no joint torque
        self.fd_columns = [0, 1, 2] + list(range(6, self.nv))
        # joint velocity index -> the effectors its coordinate moves (downstream of it)
        self._moves = {}
        for jname in JOINTS:
            joint = plant.GetJointByName(jname, robot)
            moved = set(plant.GetBodiesKinematicallyAffectedBy([joint.index()]))
            self._moves[joint.velocity_start()] = {e for e, f in self.frames.items() if f.body().index() in moved}
        self._fd_slots = self._fd_schedule(plant, robot, max(self.p.fd_columns_per_tick, 0))

    # ------------------------------------------------------------------ kinematics
    def kinematics(self, q: np.ndarray, ctx=None) -> dict:
        """Poses, Jacobians (6 x 28, world-aligned at each effector origin), gravity, CoM;
        in `ctx` (a context of the plant; default the core's scratch)."""
        plant, W = self.plant, self._W
        ctx = self.ctx if ctx is None else ctx
        plant.SetPositions(ctx, q)
        kin = {"X": {}, "J": {}, "x": {}}
        for e, f in self.frames.items():
            X = f.CalcPoseInWorld(ctx)
            p, R = X.translation().copy(), X.rotation().matrix().copy()
            kin["X"][e] = (p, R)
            kin["x"][e] = (p.tolist(), mat9(R))  # plain floats (seiko_math's 9-tuple forms)
            J = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, f, self._zero3, W, W)
            J.flags.writeable = False  # shared with the controller (effector_jacobians)
            kin["J"][e] = J
        # the base's translational rows of the mass matrix are the robot's linear momentum
        # (M v)[3:6] = m v_com: the CoM Jacobian and, as gravity is uniform, the gravity
        # forces g = m Jcomᵀ g_vec; one mass matrix costs about half of what the two calls
        # cost (checked against them in __init__)
        L = plant.CalcMassMatrix(ctx)[3:6]
        kin["g"] = L.T @ self._gvec
        kin["com"] = plant.CalcCenterOfMassPositionInWorld(ctx)
        kin["Jcom"] = L / self._mass_all
        return kin

    def _check_momentum_rows(self) -> None:
        """kinematics' CoM Jacobian and gravity forces equal Drake's (the floating base's
        velocity is [w, v] in the world frame): checked once, at a bent posture."""
        plant, ctx, W = self.plant, self.plant.CreateDefaultContext(), self._W
        q = plant.GetPositions(ctx)
        q[self.jq] += 0.3
        kin = self.kinematics(q, ctx)
        Jcom = plant.CalcJacobianCenterOfMassTranslationalVelocity(ctx, JacobianWrtVariable.kV, W, W)
        g = plant.CalcGravityGeneralizedForces(ctx)
        if not (np.allclose(kin["Jcom"], Jcom, rtol=0, atol=1e-9) and
                np.allclose(kin["g"], g, rtol=0, atol=1e-9 * max(1.0, np.abs(g).max()))):
            raise ValueError("SeikoRetargetingQP: the plant's floating base must have velocities "
                             "[w, v] in the world frame first (its mass matrix rows 3:6 are the momentum)")

    @staticmethod
    def _generalized_forces(kin: dict, effectors: dict) -> np.ndarray:
        """g(q) + sum J_i^T w_i over the contacts (the static equilibrium's left side)."""
        gen = kin["g"].copy()
        for e, st in effectors.items():
            if st.phase != FREE:
                gen += kin["J"][e].T @ st.wrench
        return gen

    def joint_torques(self, kin: dict, effectors: dict) -> np.ndarray:
        """tau = -(g + sum J_i^T w_i) on the joint rows (static equilibrium, torques eliminated)."""
        return -self._generalized_forces(kin, effectors)[self.jv]

    def equilibrium_residual(self, kin: dict, effectors: dict) -> np.ndarray:
        """Floating-base rows of g(q) + J^T λ (6: torque about the base origin, force)."""
        return self._generalized_forces(kin, effectors)[:6]

    # ------------------------------------------------------------------ state
    def initial_state(self, q: np.ndarray, contacts=("left_foot", "right_foot"), time: float = 0.0) -> SeikoState:
        """State at the robot positions q, the given effectors in contact (frozen where they
        are), wrenches from a one-off QP (equilibrium + contact constraints, least norm)."""
        kin = self.kinematics(q)
        R0 = quat_wxyz_to_R(np.asarray(q[:4], float))
        yaw = math.atan2(R0[1, 0], R0[0, 0])
        R_base_reset = exp_so3(np.array([0.0, 0.0, yaw]))  # upright, initial heading
        effs, filters, last = {}, {}, {}
        for e in EFFECTORS:
            p, R = kin["X"][e]
            st = EffectorState(switch_time=time)
            if e in contacts:
                st.phase = ENABLED
                st.p_contact, st.R_contact = p.copy(), (R.copy() if self.kind[e] == "plane" else np.eye(3))
                st.fmin = self._force_range(e)[0]
            effs[e] = st
            if e in HAND_EFFECTORS:
                filters[e] = CommandFilter.at(p, R)
                last[e] = np.concatenate([p, R_to_quat_wxyz(R)])
        lam = self._initial_wrenches(kin, effs)
        for e, w in lam.items():
            effs[e].wrench = w
        state = SeikoState(q=np.array(q, float), effectors=effs, filters=filters, last_command=last,
                           last_contact_command={e: float(effs[e].phase != FREE) for e in CONTACT_EFFECTORS},
                           tau=self.joint_torques(kin, effs), dtau=np.zeros((len(JOINTS), self.nv)),
                           dv_prev=np.zeros(self.nv), time=time, R_base_reset=R_base_reset)
        self.refresh_dtau(state, state.tau, self.fd_columns, kin)
        return state

    def _displaced(self, q, dv):
        q = q.copy()
        R = exp_so3(dv[:3]) @ quat_wxyz_to_R(q[:4])
        q[:4] = R_to_quat_wxyz(R)
        q[4:7] += dv[3:6]
        q[self.jq] += dv[self.jv]
        return q

    def _fd_schedule(self, plant, robot, per_tick: int) -> list:
        """The ticks' finite-difference evaluations: [[group of columns, ...] per tick].
        A joint's coordinate changes only the torques of the joints upstream and downstream
        of it (its branch: a leg joint its leg's, an arm joint its arm's and the torso's), so
        columns with disjoint such rows share one evaluation, each taking its own rows
        (Curtis-Powell-Reid grouping of a sparse Jacobian): a left-leg, a right-leg and an
        upper-body column per evaluation. A base rotation column moves every row (alone).
        Each tick refreshes `per_tick` columns or more, as before."""
        joints = [plant.GetJointByName(j, robot) for j in JOINTS]
        moved = {j.velocity_start(): set(plant.GetBodiesKinematicallyAffectedBy([j.index()])) for j in joints}
        self._rows_of = {}  # joint column -> its rows of d tau / dv (bool over JOINTS)
        for j in joints:
            c = j.velocity_start()
            self._rows_of[c] = np.array([k.child_body().index() in moved[c] or j.child_body().index() in
                                         moved[k.velocity_start()] for k in joints])
        groups = []
        for c in (self.fd_columns if per_tick > 0 else []):
            for grp in groups:
                if c >= 6 and len(grp) < per_tick and all(
                        o >= 6 and not np.any(self._rows_of[o] & self._rows_of[c]) for o in grp):
                    grp.append(c)
                    break
            else:
                groups.append([c])
        slots, cur = [], []
        for grp in groups:
            cur.append(grp)
            if sum(len(g) for g in cur) >= per_tick:
                slots.append(cur)
                cur = []
        return slots + ([cur] if cur else [])

    def refresh_dtau(self, s: SeikoState, tau: np.ndarray, columns, kin: dict | None = None) -> None:
        """Finite-difference columns of d tau / dv at s.q with the current wrenches, one
        evaluation per column (refresh_dtau_groups shares evaluations)."""
        self.refresh_dtau_groups(s, tau, [[c] for c in columns], kin)

    def refresh_dtau_groups(self, s: SeikoState, tau: np.ndarray, groups, kin: dict | None = None) -> None:
        """refresh_dtau with the columns in groups, one evaluation per group. With
        `kin` (the kinematics at s.q), a contact whose frame a joint's coordinate does not
        move (not downstream of it) keeps kin's Jacobian: the same numbers, one Jacobian
        call fewer (a leg's joint moves one foot, an arm's joint its hand)."""
        plant, ctx, W = self.plant, self.ctx_fd, self._W
        eps = 1e-4
        active = [(e, self.frames[e], st.wrench) for e, st in s.effectors.items() if st.phase != FREE]
        base = {} if kin is None else {e: kin["J"][e].T @ w for e, _, w in active}
        for group in groups:
            if group[0] < 6:  # a base rotation (alone in its group)
                dv = np.zeros(self.nv)
                dv[group[0]] = eps
                q = self._displaced(s.q, dv)
                moved = None
            else:  # joints: only their coordinates move
                q = s.q.copy()
                moved = set()
                for c in group:
                    q[self._q_of_v[c]] += eps
                    moved |= self._moves[c]
            plant.SetPositions(ctx, q)
            gen = plant.CalcGravityGeneralizedForces(ctx)
            for e, frame, w in active:
                if e in base and moved is not None and e not in moved:
                    gen = gen + base[e]
                else:
                    gen = gen + plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, frame,
                                                                  self._zero3, W, W).T @ w
            d = (-gen[self.jv] - tau) / eps
            if len(group) == 1:
                s.dtau[:, group[0]] = d
            else:
                for c in group:
                    s.dtau[:, c] = np.where(self._rows_of[c], d, 0.0)

    def _force_range(self, e):
        return self.p.foot_force if self.kind[e] == "plane" else self.p.hand_force

    def _rate(self, e):
        return self.p.foot_wrench_rate if self.kind[e] == "plane" else self.p.hand_wrench_rate

    def _wrench_layout(self, effectors):
        """[(effector, first variable index, size)] of the enabled contacts, after dv."""
        out, k = [], self.nv
        for e in EFFECTORS:
            if effectors[e].phase != FREE:
                n = 6 if self.kind[e] == "plane" else 3
                out.append((e, k, n))
                k += n
        return out, k

    def _contact_frame(self, e, st) -> dict:
        """Matrices of a contact that depend only on its frozen orientation R_contact: L
        (_to_local), its cone rows C L, and for a foot the wrench cost's Lᵀ W, Lᵀ W L and
        target. A memo of a pure function of (e, R_contact), not state: the same inputs
        give the same numbers (a contact's orientation is fixed from its enable on)."""
        key = (e, st.R_contact.tobytes())
        out = self._frame_memo.get(key)
        if out is None:
            if len(self._frame_memo) > 64:
                self._frame_memo.clear()
            L = self._to_local(e, st)
            out = {"L": L, "C": self._cone[self.kind[e]] @ L}
            if self.kind[e] == "plane":
                LW = L.T * self._foot_wrench_weights
                out.update(LW=LW, LWL=LW @ L, target=L.T @ self._foot_target)
            self._frame_memo[key] = out
        return out

    def _to_local(self, e, st):
        """Matrix mapping the contact's world wrench variables to its local [tau; f] or f."""
        RT = st.R_contact.T
        if self.kind[e] == "plane":
            M = np.zeros((6, 6))
            M[:3, :3] = RT
            M[3:, 3:] = RT
            return M
        return RT

    def _initial_wrenches(self, kin, effs) -> dict:
        layout, n = self._wrench_layout(effs)
        nl = n - self.nv
        Aeq = np.zeros((6, n))
        beq = self._equilibrium_rows(kin, effs, layout, Aeq)
        Aeq = Aeq[:, self.nv:]
        A_in, lb_in, ub_in = [], [], []
        for e, k, m in layout:
            st = effs[e]
            L = self._to_local(e, st)
            C = contact_rows(self.kind[e], self.p) @ L
            row = np.zeros((C.shape[0], nl))
            row[:, k - self.nv:k - self.nv + m] = C
            A_in.append(row); lb_in.append(np.full(C.shape[0], -np.inf)); ub_in.append(np.zeros(C.shape[0]))
            nrow = np.zeros((1, nl))
            nrow[0, k - self.nv:k - self.nv + m] = L[-1]
            fmin, fmax = self._force_range(e)
            A_in.append(nrow); lb_in.append([fmin if st.fmin > 0 else 0.0]); ub_in.append([fmax])
        prog = MathematicalProgram()
        x = prog.NewContinuousVariables(nl, "lambda")
        prog.AddLinearEqualityConstraint(Aeq, beq, x)
        prog.AddLinearConstraint(np.vstack(A_in), np.concatenate(lb_in), np.concatenate(ub_in), x)
        prog.AddQuadraticCost(2e-4 * np.eye(nl), np.zeros(nl), x, is_convex=True)
        res = self.solver.Solve(prog, None, self.options)
        if not res.is_success():
            raise RuntimeError("SEIKO: no feasible contact wrenches in the initial posture")
        lam = res.GetSolution(x)
        out = {}
        for e, k, m in layout:
            w = np.zeros(6)
            if m == 6:
                w[:] = lam[k - self.nv:k - self.nv + 6]
            else:
                w[3:] = lam[k - self.nv:k - self.nv + 3]
            out[e] = w
        return out

    def _equilibrium_rows(self, kin, effs, layout, A):
        """Net wrench about the world origin = 0, linearised in (dv, dλ): A x = b, written
        into the 6 rows A (zero on entry); returns b."""
        nv = self.nv
        com = kin["com"].tolist()
        mg = self.mg.tolist()
        M0 = list(cross(com, mg).tolist())
        F0 = list(mg)
        # CoM displacement: d(p_com x mg) = -[mg]x Jcom dv; lever-arm change of each contact
        # point: d(p_i x f_i) = -[f_i]x J_i,v dv (one product over the stacked Jacobians)
        levers, jacs = [self._skew_mg], [kin["Jcom"]]
        for e, k, m in layout:
            w = effs[e].wrench
            wl = w.tolist()
            p_i = kin["x"][e][0]
            t = cross(p_i, wl[3:])
            for a in range(3):
                M0[a] += wl[a] + t[a]
                F0[a] += wl[3 + a]
            levers.append(skew(wl[3:]))
            jacs.append(kin["J"][e][3:])
            S = skew(p_i)
            if m == 6:
                A[:3, k:k + 3] = self._eye3
                A[:3, k + 3:k + 6] = S
                A[3:, k + 3:k + 6] = self._eye3
            else:
                A[:3, k:k + 3] = S
                A[3:, k:k + 3] = self._eye3
        A[:3, :nv] = -(np.concatenate(levers, axis=1) @ np.concatenate(jacs))
        return -np.array(M0 + F0)

    # ------------------------------------------------------------------ commands
    def filter_command(self, state: SeikoState, e: str, cmd: np.ndarray, X_ret) -> None:
        """Runs effector e's command pipeline in place (the command is valid). Plain floats
        (seiko_math's 9-tuple forms): some twenty 3-vector and 3x3 operations per hand."""
        p, dt = self.p, self.p.dt
        f = state.filters[e]
        p_ret, R_ret = X_ret[0].tolist(), mat9(X_ret[1])
        c = cmd.tolist()
        dc_, clamped_p = clamp3((c[0] - p_ret[0], c[1] - p_ret[1], c[2] - p_ret[2]), p.clamp_radius_pos)
        rc, clamped_r = clamp3(log9(mul9t(quat9(c[3:7]), R_ret)), p.clamp_radius_rot)
        state.command_clamped = state.command_clamped or clamped_p or clamped_r
        R_c = mul9(exp9(rc), R_ret)
        a = 1.0 - math.exp(-2.0 * math.pi * p.lowpass_hz * dt)
        p_lp = [lp + a * (pr + d - lp) for lp, pr, d in zip(f.p_lp.tolist(), p_ret, dc_)]
        R_lp0 = mat9(f.R_lp)
        R_lp = mul9(exp9([a * x for x in log9(mul9t(R_c, R_lp0))]), R_lp0)
        p_f = f.p.tolist()
        step, v = _bang_bang([x - y for x, y in zip(p_lp, p_f)], f.v.tolist(), p.max_lin_vel, p.max_lin_acc, dt)
        R_f = mat9(f.R)
        rstep, w = _bang_bang(log9(mul9t(R_lp, R_f)), f.w.tolist(), p.max_ang_vel, p.max_ang_acc, dt)
        f.p_lp, f.R_lp = np.array(p_lp), np.array(R_lp).reshape(3, 3)
        f.p, f.v = np.array([x + s for x, s in zip(p_f, step)]), np.array(v)
        f.R, f.w = np.array(mul9(exp9(rstep), R_f)).reshape(3, 3), np.array(w)

    @staticmethod
    def valid_pose_command(cmd) -> bool:
        cmd = np.asarray(cmd, float)
        if cmd.shape != (7,) or not np.isfinite(cmd).all():
            return False
        w, x, y, z = cmd[3:7].tolist()
        return math.sqrt(w * w + x * x + y * y + z * z) > 1e-6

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
                wrench_measured: dict | None = None, kin: dict | None = None) -> None:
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
        self._take_pose_commands(s, pose_commands)
        self._take_contact_commands(s, contact_commands)
        for e in CONTACT_EFFECTORS:
            self._switch_contact(s, e, kin, wrench_measured)
        self._filter_free_hands(s, kin)
        self._solve_tick(s, kin, wrench_measured)
        s.solve_ms = (time.perf_counter() - t0) * 1e3

    def _take_pose_commands(self, s: SeikoState, pose_commands: dict) -> None:
        """Input validation: a NaN/inf/degenerate command is rejected, the last valid held."""
        for e in HAND_EFFECTORS:
            cmd = pose_commands.get(e)
            if cmd is None:
                continue
            if self.valid_pose_command(cmd):
                s.last_command[e] = np.array(cmd, float)
            else:
                s.rejected_commands += 1
                s.last_rejected = True
                if s.rejected_commands <= 5 or s.rejected_commands % 500 == 0:
                    log.warning("SEIKO: rejected %s.pose_command %s (not finite or zero quaternion); "
                                "holding the last valid command (%d rejected so far)",
                                e, np.asarray(cmd).tolist(), s.rejected_commands)

    def _take_contact_commands(self, s: SeikoState, contact_commands: dict) -> None:
        """A non-finite contact command is rejected and the last one held; else >= 0.5 is on."""
        for e in CONTACT_EFFECTORS:
            c = contact_commands.get(e)
            if c is None:
                continue
            c = float(np.asarray(c).reshape(-1)[0]) if np.size(c) else math.nan
            if not math.isfinite(c):
                s.rejected_commands += 1
                s.last_rejected = True
                log.warning("SEIKO: rejected %s.contact_command %r; holding %s", e, c,
                            s.last_contact_command[e])
            else:
                s.last_contact_command[e] = 1.0 if c >= 0.5 else 0.0

    def _switch_contact(self, s: SeikoState, e: str, kin: dict, wrench_measured) -> None:
        """Effector e's contact phase after its command (FREE -> ENABLED -> DISABLING -> FREE)."""
        p, dt = self.p, self.p.dt
        st = s.effectors[e]
        want = s.last_contact_command[e] >= 0.5
        if want and st.phase == FREE:
            pe, Re = kin["X"][e]
            st.phase, st.p_contact, st.R_contact = ENABLED, pe.copy(), np.eye(3)
            st.wrench, st.fmin, st.switch_time = np.zeros(6), 0.0, s.time
            log.info("SEIKO: %s contact enabled at %s", e, np.round(pe, 3).tolist())
        elif want and st.phase == DISABLING:
            st.phase = ENABLED  # disable withdrawn: ramp the minimum up again
        elif not want and st.phase == ENABLED:
            st.phase, st.fmin = DISABLING, 0.0
            log.info("SEIKO: %s contact disabling (normal force %.1f N)", e,
                     float(st.R_contact[:, 2] @ st.wrench[3:]))
        elif st.phase == DISABLING:
            fn = float(st.R_contact[:, 2] @ st.wrench[3:])
            meas = None if wrench_measured is None else wrench_measured.get(e)
            unloaded = meas is None or self.kind[e] == "plane" or \
                float(st.R_contact[:, 2] @ np.asarray(meas)[3:]) <= p.hand_release_force
            if fn <= dt * self._rate(e) + 1e-9 and unloaded:
                st.phase, st.wrench, st.switch_time = FREE, np.zeros(6), s.time
                pe, Re = kin["X"][e]
                s.filters[e] = CommandFilter.at(pe, Re)
                s.last_command[e] = np.concatenate([pe, R_to_quat_wxyz(Re)])
                log.info("SEIKO: %s contact released", e)
        if st.phase == ENABLED:
            nominal = self._force_range(e)[0]
            st.fmin = min(nominal, st.fmin + dt * self._rate(e))

    def _filter_free_hands(self, s: SeikoState, kin: dict) -> None:
        """A free hand's command through its filter; a hand in contact resets its filter."""
        for e in HAND_EFFECTORS:
            if s.effectors[e].phase == FREE:
                self.filter_command(s, e, s.last_command[e], kin["X"][e])
            else:
                pe, Re = kin["X"][e]
                s.filters[e] = CommandFilter.at(pe, Re)

    def _solve_tick(self, s: SeikoState, kin: dict, wrench_measured) -> None:
        """The tick's QP; its solution integrated, or on failure the last solution held."""
        x, tau_pred = self._solve(s, kin, wrench_measured)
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
        dv = x[:self.nv]
        s.dv_prev = dv.copy()
        q = s.q
        R = mul9(exp9(dv[:3].tolist()), quat9(q[:4].tolist()))
        q[:4] = R_to_quat_wxyz(np.array(R).reshape(3, 3))
        q[4:7] += dv[3:6]
        q[self.jq] += dv[self.jv]
        layout, _ = self._wrench_layout(s.effectors)
        for e, k, m in layout:
            if m == 6:
                s.effectors[e].wrench = s.effectors[e].wrench + x[k:k + 6]
            else:
                s.effectors[e].wrench[3:] = s.effectors[e].wrench[3:] + x[k:k + 3]

    # ------------------------------------------------------------------ the tick's QP
    def _solve(self, s: SeikoState, kin: dict, wrench_measured):
        """(the tick's x = [dv, dλ] or None on failure, the predicted joint torques)."""
        layout, n = self._wrench_layout(s.effectors)
        tau = self.joint_torques(kin, s.effectors)
        T = self._torque_rows(s, kin, layout, n, tau)
        local = {e: self._contact_frame(e, s.effectors[e]) for e, _, _ in layout}
        H, g = self._costs(s, kin, layout, n, T, tau, local, wrench_measured)
        A, lb, ub = self._constraints(s, kin, layout, n, T, tau, local)
        lo, hi = self._bounds(s, layout, n)
        y, key = self._solve_scaled(s, layout, H, g, A, lb, ub, lo, hi)
        if y is None:
            return None, tau
        x = self._D[key] * y
        return x, tau + T @ x

    def _torque_rows(self, s, kin, layout, n, tau) -> np.ndarray:
        """T with tau' = tau + T x: d tau / dv (finite differences, a few columns refreshed
        per tick) on dv and -(J_i^T)[joints] on each dλ_i."""
        T = np.zeros((len(JOINTS), n))
        if self._fd_slots:
            self.refresh_dtau_groups(s, tau, self._fd_slots[s.ticks % len(self._fd_slots)], kin)
            T[:, :self.nv] = s.dtau
        for e, k, m in layout:
            Jt = kin["J"][e].T[self.jv]
            T[:, k:k + m] = -Jt if m == 6 else -Jt[:, 3:]
        return T

    def _costs(self, s, kin, layout, n, T, tau, local, wrench_measured):
        """H, g of sum_i w_i ||A_i x - r_i||^2 (times 2, OSQP's ½ xᵀHx + gᵀx). The
        least-squares terms on dv (free effectors, CoM) and on x (next-step torques) are
        stacked into one weighted system: H = Aᵀ W A, g = -Aᵀ W r in one product each."""
        p, nv = self.p, self.nv
        blocks, weights, targets = [], [], []
        # free effectors track their filtered commands (a free foot its frozen pose)
        for e in EFFECTORS:
            st = s.effectors[e]
            if st.phase != FREE:
                continue
            pe, Re = kin["x"][e]
            if e in HAND_EFFECTORS:
                f = s.filters[e]
                err = clamped_pose_error(f.p.tolist(), mat9(f.R), pe, Re, p.pose_clamp_rot, p.pose_clamp_pos)
                wr, wp = (p.w_ball_rot if self.kind[e] == "point" else p.w_hand_rot), p.w_hand_pos
                if e in CONTACT_EFFECTORS and st.switch_time > 0.0 and s.time - st.switch_time < p.release_hold:
                    wp = p.w_hand_pos_released
            else:
                err = clamped_pose_error(st.p_contact.tolist(), mat9(st.R_contact), pe, Re,
                                         p.pose_clamp_rot, p.pose_clamp_pos)
                wr, wp = p.w_foot_rot, p.w_foot_pos
            blocks.append(kin["J"][e]); weights.append(np.array((wr, wr, wr, wp, wp, wp))); targets.append(err)
        nf = 6 * len(blocks)
        # CoM displacement ("momentum") and the next-step joint torques (small)
        A = np.zeros((nf + 3 + T.shape[0], n))
        if blocks:
            A[:nf, :nv] = np.concatenate(blocks)
        A[nf:nf + 3, :nv] = kin["Jcom"]
        A[nf + 3:] = T
        w = np.concatenate(weights + [self._w_com_torque])
        r = np.concatenate(targets + [np.zeros(3), -tau])
        WA = w[:, None] * A
        H = A.T @ WA
        g = -(WA.T @ r)
        # posture (joints toward the reset posture, pelvis upright), velocity, acceleration
        post = np.minimum(np.maximum(self.q_reset - s.q[self.jq], -p.posture_clamp), p.posture_clamp)
        e_base, _ = clamp3(log9(mul9t(mat9(s.R_base_reset), quat9(s.q[:4].tolist()))), p.posture_clamp)
        H[self._diag_v] += self._H_diag_v
        g[self.jv] -= self._w_post * post
        g[0:3] -= p.w_base_rot * np.array(e_base)
        g[:nv] -= p.w_acceleration * s.dv_prev
        # wrenches toward their targets
        for e, k, m in layout:
            self._wrench_cost(s, e, k, m, H, g, local[e], wrench_measured)
        H *= 2.0
        g *= 2.0
        return H, g

    def _wrench_cost(self, s, e, k, m, H, g, frame, wrench_measured) -> None:
        p, dt = self.p, self.p.dt
        st = s.effectors[e]
        w_cur = st.wrench if m == 6 else st.wrench[3:]
        sl = slice(k, k + m)
        if self.kind[e] == "plane" and st.phase != DISABLING:
            # feet: tangential forces and torques toward zero (centred CoP); the normal
            # force is left to the equilibrium (a tiny pull toward an even split)
            H[sl, sl] += frame["LWL"]
            g[sl] -= frame["LW"] @ (frame["L"] @ (frame["target"] - w_cur))
            return
        if st.phase == DISABLING:
            # one rate-limited step toward zero per tick (no sudden urge to unload)
            weight = p.w_wrench_disable
            nrm = float(np.linalg.norm(w_cur))
            target = w_cur * max(0.0, 1.0 - dt * self._rate(e) / nrm) if nrm > 0 else np.zeros(m)
        else:  # an enabled hand: its normal force toward the target
            weight = p.w_wrench_hand
            fn_target = p.hand_force_target
            if wrench_measured is not None and e in wrench_measured:
                fn_meas = float(st.R_contact[:, 2] @ np.asarray(wrench_measured[e])[3:])
                fn_plan = float(st.R_contact[:, 2] @ st.wrench[3:])
                if fn_meas < 0.5 * fn_plan - p.hand_force_gate:
                    # the measured force does not follow (hand in the air?): no more load
                    fn_target = min(fn_target, fn_plan)
            target = st.R_contact[:, 2] * fn_target
        H[sl, sl] += weight * np.eye(m)
        g[sl] -= weight * (target - w_cur)

    def _constraints(self, s, kin, layout, n, T, tau, local):
        """lb <= A x <= ub: the equilibrium, the contacts held where they are, the contact
        wrench cones on λ + dλ, the joint torque limits (one preallocated matrix, in that
        row order)."""
        p, dt, nv = self.p, self.p.dt, self.nv
        cones = [self._cone[self.kind[e]] for e, _, _ in layout]
        nrows = 6 + sum(m + C.shape[0] + 1 for (_, _, m), C in zip(layout, cones)) + T.shape[0]
        A = np.zeros((nrows, n))
        lb, ub = np.empty(nrows), np.empty(nrows)
        lb[:6] = ub[:6] = self._equilibrium_rows(kin, s.effectors, layout, A[:6])
        r = 6
        for (e, k, m), cone in zip(layout, cones):
            st = s.effectors[e]
            pe, Re = kin["x"][e]
            err = clamped_pose_error(st.p_contact.tolist(), mat9(st.R_contact), pe, Re,
                                     p.pose_clamp_rot, p.pose_clamp_pos)
            A[r:r + m, :nv] = kin["J"][e][6 - m:]
            lb[r:r + m] = ub[r:r + m] = err[6 - m:]
            r += m
            # contact wrench cone on λ + dλ, and the normal force range
            frame = local[e]
            c = cone.shape[0]
            blk = A[r:r + c + 1, k:k + m]  # a view
            blk[:c] = frame["C"]
            blk[c] = frame["L"][-1]
            cur = blk @ (st.wrench[6 - m:])
            fn = float(cur[-1])
            rate = dt * self._rate(e)
            lo_n = 0.0 if st.phase == DISABLING else min(st.fmin, fn + rate)
            hi_n = max(self._force_range(e)[1], fn - rate)
            # C (w + dw) <= 0; a row already violated (solver tolerance) may not get worse
            lb[r:r + c] = -np.inf
            lb[r + c] = lo_n - fn
            np.maximum(-cur[:c], 0.0, out=ub[r:r + c])
            ub[r + c] = hi_n - fn
            r += c + 1
        lim = self._torque_lim
        A[r:] = T
        lb[r:] = np.minimum(-lim, tau) - tau
        ub[r:] = np.maximum(lim, tau) - tau
        return A, lb, ub

    def _bounds(self, s, layout, n):
        """lo <= x <= hi: base and joint velocities, joint limits, wrench rates."""
        p, dt = self.p, self.p.dt
        lo = np.empty(n)
        hi = np.empty(n)
        bv = p.base_velocity_limit * dt
        lo[:6], hi[:6] = -bv, bv
        qj = s.q[self.jq]
        lo[self.jv] = np.minimum(np.maximum(self._q_lo_m - qj, -self._vel_step), 0.0)
        hi[self.jv] = np.maximum(np.minimum(self._q_hi_m - qj, self._vel_step), 0.0)
        for e, k, m in layout:
            r = self._rate(e) * dt
            lo[k:k + m], hi[k:k + m] = -r, r
        return lo, hi

    def _solve_scaled(self, s, layout, H, g, A, lb, ub, lo, hi):
        """Solves the QP in the variables y = x / D (wrench rates in units of wrench_scale N
        per tick: both blocks of similar magnitude, which the solvers converge on faster),
        warm-started from this state's last active set; returns (y or None, the key)."""
        key = tuple(e for e, _, _ in layout)
        n = H.shape[0]
        D = self._D.get(key)
        if D is None:
            D = self._D[key] = np.ones(n)
            D[self.nv:] = self.p.wrench_scale
        solver = self._solvers.get(key)
        if solver is None:
            p = self.p
            solver = self._solvers[key] = SeikoQpSolver(
                n, fallback=p.solver, osqp_eps=p.osqp_eps, osqp_max_iter=p.osqp_max_iter,
                osqp_accept_primal_res=p.osqp_accept_primal_res)
        warm = s.qp_warm_start.get(key)
        sol = solver.solve(H * np.outer(D, D), g * D, A * D, lb, ub, lo / D, hi / D,
                           active_set=warm[0] if warm else EMPTY, guess=warm[1] if warm else None)
        s.qp_method = sol.method
        if sol.y is None:
            s.qp_failure = sol.failure
            s.qp_warm_start.pop(key, None)
            return None, key
        s.qp_warm_start = {key: (sol.active_set, sol.y)}
        return sol.y, key


# ====================================================================== the LeafSystem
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
        self._pose_in = {e: self.DeclareVectorInputPort(f"{e}.pose_command", 7) for e in HAND_EFFECTORS}
        self._contact_in = {e: self.DeclareVectorInputPort(f"{e}.contact_command", 1) for e in CONTACT_EFFECTORS}
        self._wrench_in = {e: self.DeclareVectorInputPort(f"{e}.wrench_measured", 6) for e in CONTACT_EFFECTORS}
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
        effs = list(EFFECTORS)
        for k, e in enumerate(effs):
            self.DeclareVectorOutputPort(f"{e}.contact_state", 1,
                                         lambda c, o, e=e: o.SetAtIndex(0, float(self._state(c).effectors[e].phase != FREE)),
                                         prerequisites_of_calc=st)
            self.DeclareVectorOutputPort(f"{e}.contact_phase", 1,
                                         lambda c, o, e=e: o.SetAtIndex(0, float(self._state(c).effectors[e].phase)),
                                         prerequisites_of_calc=st)
            self.DeclareVectorOutputPort(f"{e}.pose_retargeted", 7,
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

    def _kinematics(self, context) -> dict:
        return self._kin_cache.Eval(context).value

    def _calc_kinematics(self, context, scratch):
        # its duration is SEIKO's compute, whoever asks first: the update adds it (once)
        t0 = time.perf_counter()
        q = self._state(context).q
        kin = self.core.kinematics(q, scratch.plant_context)
        kin["q"] = q.copy()
        kin["calc_s"] = time.perf_counter() - t0
        scratch.value = kin

    def _calc_poses(self, context) -> dict:
        X = self._kinematics(context)["X"]
        return {e: np.concatenate([p, R_to_quat_wxyz(R)]) for e, (p, R) in X.items()}

    def _effector_jacobians(self, context) -> EffectorJacobians:
        kin = self._kinematics(context)
        return EffectorJacobians(kin["q"], kin["J"])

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
        timing.add("seiko_retargeting", time.perf_counter() - t0 + kin["calc_s"])
