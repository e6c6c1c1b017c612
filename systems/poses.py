"""Poses as the project's 7-vectors [x, y, z, qw, qx, qy, qz] (world frame), both ways.

One quaternion has two vectors, q and -q. Which one `pose_to_vector` writes depends on its
caller: a pose command integrated tick after tick must stay continuous (a flip to the other
hemisphere would be a jump of the signal, though the same rotation), so it keeps Drake's
quaternion as it comes; a detection is measured afresh each frame, so it is written with
qw >= 0, one vector per rotation (comparable frame to frame and in the recorded data).
"""
from __future__ import annotations

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform


def pose_to_vector(X: RigidTransform, *, qw_nonnegative: bool = False) -> np.ndarray:
    """[x, y, z, qw, qx, qy, qz] of a pose; with qw_nonnegative the quaternion with qw >= 0
    (for measurements; see the module docstring), else Drake's own (continuous commands)."""
    q = X.rotation().ToQuaternion().wxyz()
    if qw_nonnegative and q[0] < 0:
        q = -q
    return np.concatenate([X.translation(), q])


def vector_to_pose(x) -> RigidTransform:
    """The pose of a 7-vector; the quaternion is normalised."""
    x = np.asarray(x, float)
    q = x[3:7]
    return RigidTransform(Quaternion(q / np.linalg.norm(q)), x[:3])
