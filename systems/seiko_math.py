"""Small numpy helpers for SEIKO (rotations, clamps), kept free of Drake for speed.

Rotation vectors are world-frame axis-angle vectors; poses are (p, R) pairs.
"""
from __future__ import annotations

import math

import numpy as np


def cross(a, b) -> np.ndarray:
    """3-D cross product (np.cross is slow on small vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def skew(v) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def exp_so3(w) -> np.ndarray:
    """Rotation matrix of the rotation vector w (Rodrigues, written out: this runs ~10 times
    per SEIKO tick, where numpy's per-call overhead dominates 3×3 algebra)."""
    x, y, z = float(w[0]), float(w[1]), float(w[2])
    th2 = x * x + y * y + z * z
    if th2 < 1e-18:
        return np.array([[1.0, -z, y], [z, 1.0, -x], [-y, x, 1.0]])
    th = math.sqrt(th2)
    s, c = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    xx, yy, zz, xy, xz, yz = c * x * x, c * y * y, c * z * z, c * x * y, c * x * z, c * y * z
    return np.array([[1.0 - yy - zz, xy - s * z, xz + s * y],
                     [xy + s * z, 1.0 - xx - zz, yz - s * x],
                     [xz - s * y, yz + s * x, 1.0 - xx - yy]])


def log_so3(R) -> np.ndarray:
    """Rotation vector of the rotation matrix R (robust near pi)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    cos = max(-1.0, min(1.0, 0.5 * (r00 + r11 + r22 - 1.0)))
    th = math.acos(cos)
    v = np.array([r21 - r12, r02 - r20, r10 - r01])
    if th < 1e-6:
        return 0.5 * v
    if th > math.pi - 1e-4:
        # axis from the symmetric part: R = 2 a a^T - I at pi
        B = 0.5 * (R + np.eye(3))
        k = int(np.argmax(np.diag(B)))
        a = B[:, k] / math.sqrt(max(B[k, k], 1e-12))
        if v @ a < 0:
            a = -a
        return th * a / np.linalg.norm(a)
    return (th / (2.0 * math.sin(th))) * v


def quat_wxyz_to_R(q) -> np.ndarray:
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def R_to_quat_wxyz(R) -> np.ndarray:
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax([R[0, 0], R[1, 1], R[2, 2]]))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1e-12, 1.0 + R[i, i] - R[j, j] - R[k, k]))
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.array(q)
    if q[0] < 0:
        q = -q
    return q / np.linalg.norm(q)


def clamp_norm(v, limit: float) -> np.ndarray:
    n = math.sqrt(float(v @ v))
    return v * (limit / n) if n > limit else v


def pose_error(p_target, R_target, p, R) -> np.ndarray:
    """6-D [rotation vector, translation] from (p, R) to the target, world frame."""
    return np.concatenate([log_so3(R_target @ R.T), p_target - p])


# ---------------------------------------------------------------- plain-float forms
# The per-tick command filters and pose errors work on 3-vectors and 3x3 rotations, where
# numpy's per-call overhead (~1 µs) is far above the arithmetic: these take and return
# plain floats (vectors as 3-tuples, matrices as row-major 9-tuples).

def mat9(R) -> tuple:
    """A 3x3 array as a row-major 9-tuple."""
    return tuple(R.ravel().tolist())


def mul9(A, B) -> tuple:
    """A B of row-major 9-tuples."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = B
    return (a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8)


def t9(B) -> tuple:
    """Bᵀ of a row-major 9-tuple."""
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = B
    return (b0, b3, b6, b1, b4, b7, b2, b5, b8)


def mul9t(A, B) -> tuple:
    """A Bᵀ of row-major 9-tuples (the rotation from B to A): the same products and sums, in
    the same order, as writing them out."""
    return mul9(A, t9(B))


def exp9(w) -> tuple:
    """exp_so3 as a 9-tuple."""
    x, y, z = w
    th2 = x * x + y * y + z * z
    if th2 < 1e-18:
        return (1.0, -z, y, z, 1.0, -x, -y, x, 1.0)
    th = math.sqrt(th2)
    s, c = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    xx, yy, zz, xy, xz, yz = c * x * x, c * y * y, c * z * z, c * x * y, c * x * z, c * y * z
    return (1.0 - yy - zz, xy - s * z, xz + s * y, xy + s * z, 1.0 - xx - zz, yz - s * x,
            xz - s * y, yz + s * x, 1.0 - xx - yy)


def log9(R) -> tuple:
    """log_so3 of a 9-tuple, as a 3-tuple."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    cos = max(-1.0, min(1.0, 0.5 * (r00 + r11 + r22 - 1.0)))
    th = math.acos(cos)
    vx, vy, vz = r21 - r12, r02 - r20, r10 - r01
    if th < 1e-6:
        return (0.5 * vx, 0.5 * vy, 0.5 * vz)
    if th > math.pi - 1e-4:  # the symmetric-part axis (rare): the array form
        return tuple(log_so3(np.array(R).reshape(3, 3)).tolist())
    k = th / (2.0 * math.sin(th))
    return (k * vx, k * vy, k * vz)


def quat9(q) -> tuple:
    """quat_wxyz_to_R as a 9-tuple."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y))


def clamp3(v, limit: float):
    """(v clamped to norm limit, whether it was clamped) of a 3-tuple."""
    x, y, z = v
    n = math.sqrt(x * x + y * y + z * z)
    if n > limit:
        k = limit / n
        return (x * k, y * k, z * k), True
    return (x, y, z), False


def clamped_pose_error(p_target, R_target9, p, R9, rot_limit: float, pos_limit: float) -> np.ndarray:
    """pose_error with its rotation and translation parts clamped (clamp_norm), as one array;
    p_target and p are 3-sequences of floats, the rotations 9-tuples."""
    r, _ = clamp3(log9(mul9t(R_target9, R9)), rot_limit)
    d, _ = clamp3((p_target[0] - p[0], p_target[1] - p[1], p_target[2] - p[2]), pos_limit)
    return np.array(r + d)


class EffectorJacobians:
    """The effectors' Jacobians (6 x nv, world-aligned at each effector origin, kV) at the
    positions q: what the retargeting's `effector_jacobians` port hands the controller, so
    that it does not evaluate again the Jacobians the retargeting has at the same q. The
    arrays are read-only (shared with the retargeting's kinematics)."""

    __slots__ = ("q", "J")

    def __init__(self, q: np.ndarray, J: dict):
        self.q, self.J = q, J
