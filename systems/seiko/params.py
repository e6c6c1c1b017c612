"""SEIKO's parameters and the state the retargeting carries from tick to tick
(docs/seiko.md). The state lives in the system's Context (an abstract state), never on the
Python object: `SeikoState.copy` is what Drake's clone of it costs."""
from __future__ import annotations

import dataclasses as dc
import math
import typing

import numpy as np

if typing.TYPE_CHECKING:
    from systems.seiko.command_filter import CommandFilter

GRAVITY = 9.81
FREE, ENABLED, DISABLING = 0, 1, 2  # contact phases of an effector (systems/seiko/contacts.py)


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
class EffectorState:
    """One effector's contact: its phase, where it is held, its planned wrench."""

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
