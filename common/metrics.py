"""The metrics every task shares, as pure functions of recorded signals (numpy only: no
Drake, no torch): a fall, the base's drift, how long a contact has been held.

The same functions score a simulated run, a dataset episode or a hardware log. Each task's
own outcome, summary and plot live with the task (diagrams/tasks/<task>.py).
"""
from __future__ import annotations

import numpy as np
from common import signals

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


def quat_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotation matrices of (T, 4) unit quaternions wxyz."""
    w, x, y, z = np.atleast_2d(q_wxyz).T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)


def fell_recorded(frames: dict) -> bool:
    """`fell` on a recording's estimated robot state ([quaternion wxyz, position, …])."""
    state = np.atleast_2d(frames["robot.state"])
    return fell(state[:, 4:7], state[:, 0:4])


def contact_held_s(frames: dict, effector: str = "right_hand") -> float:
    """How long the effector's contact has been on without a break at the end of the
    recording (s); 0 when it is off at the end."""
    on = np.ravel(np.atleast_2d(frames[signals.contact_state(effector)])[:, 0]) >= 0.5
    t = np.ravel(frames["timestamp"])
    if not on.size or not on[-1]:
        return 0.0
    off = np.flatnonzero(~on)
    return float(t[-1] - t[off[-1] + 1 if off.size else 0])


def support_on(frames: dict, effector: str = "right_hand") -> np.ndarray:
    """Per sample, whether the effector's support is on (its contact state ≥ 0.5); the state is
    (T, 1) in a simulation's frames and (T,) in a dataset's columns."""
    t = np.ravel(frames["timestamp"])
    return np.reshape(frames[signals.contact_state(effector)], (len(t), -1))[:, 0] >= 0.5


def support_during(t: np.ndarray, when: np.ndarray, on: np.ndarray) -> tuple[float, float | None, float]:
    """(s that `when` holds, the share of them with the support `on` (None when never), s with
    it on), each sample lasting to the next: how a support served a reach."""
    dt = np.diff(t, append=t[-1])
    when_s = float(dt[when].sum())
    share = round(float(dt[when & on].sum()) / when_s, 3) if when_s > 0 else None
    return round(when_s, 2), share, round(float(dt[on].sum()), 2)


def threshold_accuracy(x_fit, y_fit, x_test, y_test) -> float:
    """Held-out accuracy of the best single threshold on x (either direction) at predicting
    the binary y: fitted on (x_fit, y_fit), scored on (x_test, y_test). 0.5 when x says
    nothing of y, 1 when y is a threshold function of x."""
    x_fit, x_test = np.asarray(x_fit, float), np.asarray(x_test, float)
    y_fit, y_test = np.asarray(y_fit) == 1, np.asarray(y_test) == 1
    best, rule = -1.0, (-np.inf, True)
    for cut in np.concatenate([[-np.inf], np.sort(x_fit)]):
        acc = float(np.mean((x_fit > cut) == y_fit))
        for above, a in ((True, acc), (False, 1.0 - acc)):
            if a > best:
                best, rule = a, (cut, above)
    cut, above = rule
    return float(np.mean((x_test > cut) == y_test)) if above else float(np.mean((x_test <= cut) == y_test))


def planar_pose(pose7: np.ndarray) -> tuple[float, float, float]:
    """(x, y, yaw) of a [x, y, z, qw, qx, qy, qz] pose."""
    x, y, _, w, qx, qy, qz = np.asarray(pose7, float)
    return x, y, float(np.arctan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz)))
