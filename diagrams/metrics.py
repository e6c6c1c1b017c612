"""Task metrics as pure functions of recorded signals (numpy only: no Drake, no torch).

The same functions score a simulated run, a dataset episode or a hardware log.
"""
from __future__ import annotations

import numpy as np

FALL_HEIGHT_DROP = 0.25  # m: base lower than its start by this much means a fall
FALL_TILT_DEG = 35.0  # base tilt from upright that means a fall


def base_tilt_deg(quat_wxyz: np.ndarray) -> np.ndarray:
    """Angle between the base z axis and the world z axis, for (T, 4) quaternions."""
    q = np.atleast_2d(quat_wxyz)
    w, x, y, z = q.T
    zz = 1.0 - 2.0 * (x * x + y * y)  # R[2, 2]
    return np.degrees(np.arccos(np.clip(zz, -1.0, 1.0)))


def fell(base_position: np.ndarray, base_quat_wxyz: np.ndarray) -> bool:
    """A fall: the base dropped by FALL_HEIGHT_DROP or tilted past FALL_TILT_DEG."""
    p = np.atleast_2d(base_position)
    drop = p[0, 2] - p[:, 2].min()
    return bool(drop > FALL_HEIGHT_DROP or base_tilt_deg(base_quat_wxyz).max() > FALL_TILT_DEG)


def base_drift(base_position: np.ndarray) -> float:
    """Largest distance of the base from its initial position (m)."""
    p = np.atleast_2d(base_position)
    return float(np.linalg.norm(p - p[0], axis=1).max())


def placement_error(contact_position: np.ndarray, targets: np.ndarray) -> tuple[float, int]:
    """Distance from a contact position to the closest target, and that target's index."""
    d = np.linalg.norm(np.atleast_2d(targets) - contact_position, axis=1)
    return float(d.min()), int(d.argmin())
