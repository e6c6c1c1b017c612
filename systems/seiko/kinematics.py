"""The robot as SEIKO sees it (the robot-only plant: floating base + 22 joints) and its
kinematics at one configuration: effector poses and Jacobians, gravity forces, centre of
mass. One evaluation per retargeted q serves the tick's QP, the pose outputs and the
controller's Jacobians (the system's cache entry), so `Kinematics` is frozen and its
arrays read-only."""
from __future__ import annotations

import dataclasses as dc
import time

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from systems.robot_model import EFFECTORS, JOINTS, robot_sizes
from systems.seiko.params import FREE, GRAVITY
from systems.seiko_math import R_to_quat_wxyz, exp_so3, mat9, quat_wxyz_to_R


@dc.dataclass(frozen=True)
class Kinematics:
    """The kinematics at the positions q (every array read-only)."""

    q: np.ndarray  # the robot positions (29) these are computed at
    poses: dict  # effector -> (position (3,), rotation (3, 3)) in the world frame
    poses_floats: dict  # the same poses as plain floats (list of 3, row-major 9-tuple): seiko_math's fast forms
    jacobians: dict  # effector -> spatial-velocity Jacobian (6 x 28, [w; v], world-aligned at the effector origin)
    gravity: np.ndarray  # generalized gravity forces g(q) (28)
    com: np.ndarray  # centre of mass in the world frame (3)
    com_jacobian: np.ndarray  # d com / dv (3 x 28)
    calc_s: float  # seconds the evaluation took (counted as SEIKO's compute)


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


class SeikoRobot:
    """Indices, limits and mass of the robot-only plant, and its kinematics.

    Scratch, not state: the plant context `ctx` is fully set by every use before it is read.
    """

    def __init__(self, plant: MultibodyPlant):
        self.plant = plant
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
        self.q_of_v = dict(zip(self.jv.tolist(), self.jq.tolist()))  # joint velocity -> position index
        self.q_lo = np.array([j.position_lower_limits()[0] for j in joints])
        self.q_hi = np.array([j.position_upper_limits()[0] for j in joints])
        self.v_max = np.array([j.velocity_upper_limits()[0] for j in joints])
        by_joint = {plant.get_joint_actuator(i).joint().name(): plant.get_joint_actuator(i)
                    for i in plant.GetJointActuatorIndices(robot)}
        self.effort = np.array([by_joint[j].effort_limit() for j in JOINTS])
        self.mass = plant.CalcTotalMass(self.ctx, [robot])
        self.mg = np.array([0.0, 0.0, -self.mass * GRAVITY])
        self.W = plant.world_frame()
        self.zero3 = np.zeros(3)
        self._gvec = plant.gravity_field().gravity_vector()
        self._mass_all = plant.CalcTotalMass(self.ctx)
        self._check_momentum_rows()

    def kinematics(self, q: np.ndarray, ctx=None) -> Kinematics:
        """Poses, Jacobians, gravity, CoM at q; in `ctx` (a context of the plant; default
        the scratch one)."""
        t0 = time.perf_counter()
        plant, W = self.plant, self.W
        ctx = self.ctx if ctx is None else ctx
        plant.SetPositions(ctx, q)
        poses, floats, jacobians = {}, {}, {}
        for e, f in self.frames.items():
            X = f.CalcPoseInWorld(ctx)
            p, R = X.translation().copy(), X.rotation().matrix().copy()
            poses[e] = (_frozen(p), _frozen(R))
            floats[e] = (p.tolist(), mat9(R))
            jacobians[e] = _frozen(plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, f, self.zero3, W, W))
        # the base's translational rows of the mass matrix are the robot's linear momentum
        # (M v)[3:6] = m v_com: the CoM Jacobian and, as gravity is uniform, the gravity
        # forces g = m Jcomᵀ g_vec; one mass matrix costs about half of what the two calls
        # cost (checked against them in __init__)
        L = plant.CalcMassMatrix(ctx)[3:6]
        return Kinematics(q=_frozen(np.array(q, float)), poses=poses, poses_floats=floats, jacobians=jacobians,
                          gravity=_frozen(L.T @ self._gvec),
                          com=_frozen(plant.CalcCenterOfMassPositionInWorld(ctx)),
                          com_jacobian=_frozen(L / self._mass_all), calc_s=time.perf_counter() - t0)

    def _check_momentum_rows(self) -> None:
        """kinematics' CoM Jacobian and gravity forces equal Drake's (the floating base's
        velocity is [w, v] in the world frame): checked once, at a bent posture."""
        plant, ctx, W = self.plant, self.plant.CreateDefaultContext(), self.W
        q = plant.GetPositions(ctx)
        q[self.jq] += 0.3
        kin = self.kinematics(q, ctx)
        Jcom = plant.CalcJacobianCenterOfMassTranslationalVelocity(ctx, JacobianWrtVariable.kV, W, W)
        g = plant.CalcGravityGeneralizedForces(ctx)
        if not (np.allclose(kin.com_jacobian, Jcom, rtol=0, atol=1e-9) and
                np.allclose(kin.gravity, g, rtol=0, atol=1e-9 * max(1.0, np.abs(g).max()))):
            raise ValueError("SeikoRetargetingQP: the plant's floating base must have velocities "
                             "[w, v] in the world frame first (its mass matrix rows 3:6 are the momentum)")

    @staticmethod
    def generalized_forces(kin: Kinematics, effectors: dict) -> np.ndarray:
        """g(q) + sum J_i^T w_i over the contacts (the static equilibrium's left side)."""
        gen = kin.gravity.copy()
        for e, st in effectors.items():
            if st.phase != FREE:
                gen += kin.jacobians[e].T @ st.wrench
        return gen

    def joint_torques(self, kin: Kinematics, effectors: dict) -> np.ndarray:
        """tau = -(g + sum J_i^T w_i) on the joint rows (static equilibrium, torques eliminated)."""
        return -self.generalized_forces(kin, effectors)[self.jv]

    def equilibrium_residual(self, kin: Kinematics, effectors: dict) -> np.ndarray:
        """Floating-base rows of g(q) + J^T λ (6: torque about the base origin, force)."""
        return self.generalized_forces(kin, effectors)[:6]

    def displaced(self, q: np.ndarray, dv: np.ndarray) -> np.ndarray:
        """q moved by the velocity-space displacement dv (base [w, v] in the world frame)."""
        q = q.copy()
        R = exp_so3(dv[:3]) @ quat_wxyz_to_R(q[:4])
        q[:4] = R_to_quat_wxyz(R)
        q[4:7] += dv[3:6]
        q[self.jq] += dv[self.jv]
        return q
