"""Static equilibrium of the robot on its contacts (no Drake system: a function).

Used to command a posture that is *held* rather than sagged: with joint flexibility
tau = K (theta_cmd - theta), holding theta needs theta_cmd = theta + K^-1 tau, where tau are
the joint torques of the static equilibrium g(q) = S tau + J^T lambda (docs/seiko.md).
"""
from __future__ import annotations

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.multibody.plant import MultibodyPlant


def contact_jacobian(plant: MultibodyPlant, context, frames) -> np.ndarray:
    """Stacked 6-D spatial-velocity Jacobians (world-aligned, at each frame's origin)."""
    W = plant.world_frame()
    return np.vstack([plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, f,
                                                        np.zeros(3), W, W) for f in frames])


def static_joint_torques(plant: MultibodyPlant, context, frames, joint_velocity_indices) -> np.ndarray:
    """Joint torques holding the current posture, contact wrenches of minimum norm.

    Floating-base rows: 0 = tau_g,base + J_base^T lambda (6 equations) fix lambda up to the
    redundancy of several contacts, resolved by least norm (an even split between the feet).
    """
    # Robot-only model: the floating base owns the first six velocities.
    tau_g = plant.CalcGravityGeneralizedForces(context)
    J = contact_jacobian(plant, context, frames)
    lam = np.linalg.lstsq(J[:, :6].T, -tau_g[:6], rcond=None)[0]
    tau = -(tau_g + J.T @ lam)
    return tau[joint_velocity_indices]
