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
