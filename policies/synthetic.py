"""Synthetic demonstrations in the dataset's column layout (numpy only).

A stand-in for recorded reach demonstrations, for tests and for trying the training
pipeline without the simulator: the right hand waits, then reaches one of two targets
(left or right of its start, chosen per episode, like the paper's bimodal reach task),
enables its contact and holds. The left hand and the tags stay still.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from policies import features

LEFT_START = np.array([0.35, 0.25, 1.0])
RIGHT_START = np.array([0.35, -0.25, 1.0])
MODE_OFFSET_Y = 0.3      # the two targets are ±0.3 m from the start, along y
MODE_YAW = 0.4           # and the hand turns ±0.4 rad about z on the way


def _quat_z(yaw: np.ndarray) -> np.ndarray:
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], -1)


def reach_episode(rng: np.random.Generator, *, mode: int, tag_ids: Sequence[int] = (0,),
                  wait_s: float = 1.0, move_s: float = 2.0, hold_s: float = 1.5,
                  start_noise: float = 0.01, tau0: float = 20.0, tag_noise: float = 0.002
                  ) -> dict[str, np.ndarray]:
    """One episode's columns (T, ...) at 100 Hz; mode +1 reaches +y, −1 reaches −y.

    tau0 is the right hand's τ at the start (20: no switch seen yet; a smaller value, as
    after a recent contact release, lets τ tell the time during the wait).
    """
    fps = features.FPS
    n_wait, n_move, n_hold = (int(round(s * fps)) for s in (wait_s, move_s, hold_s))
    T = n_wait + n_move + n_hold
    t = np.arange(T) / fps
    # smooth 0→1 progress (minimum-jerk profile) during the move
    u = np.clip((np.arange(T) - n_wait) / max(n_move, 1), 0, 1)
    s = u ** 3 * (10 - 15 * u + 6 * u ** 2)
    start = RIGHT_START + rng.uniform(-start_noise, start_noise, 3)
    target = start + np.array([0.05, mode * MODE_OFFSET_Y, -0.15])
    right_pos = start + s[:, None] * (target - start)
    right = np.concatenate([right_pos, _quat_z(mode * MODE_YAW * s)], 1)
    left = np.tile(np.concatenate([LEFT_START, [1, 0, 0, 0]]), (T, 1))
    # contact enabled 0.3 s after arrival; τ counts from tau0 until then (clamped at 20)
    switch = n_wait + n_move + int(0.3 * fps)
    contact = (np.arange(T) >= switch).astype(np.float32)
    tau = np.where(contact > 0, (np.arange(T) - switch) / fps, np.minimum(20.0, tau0 + t))
    cols = {features.pose_column("left_hand"): left, features.pose_column("right_hand"): right,
            features.contact_column("right_hand"): contact, features.tau_column("right_hand"): tau}
    for k, tid in enumerate(tag_ids):
        pos = np.array([0.6, -0.25 + 0.3 * k, 0.8]) + rng.normal(0, tag_noise, (T, 3))
        cols[features.tag_pose_column(tid)] = np.concatenate([pos, _quat_z(np.full(T, 0.1 * k))], 1)
        cols[features.tag_tau_column(tid)] = (t % (1 / 30)).astype(np.float64)   # 30 Hz detections
    return {k: v.astype(np.float32) for k, v in cols.items()}


def write_reach_dataset(root, *, episodes: int, tag_ids: Sequence[int] = (0,), seed: int = 0,
                        **episode_kw) -> None:
    """Write `episodes` bimodal reach episodes (modes alternate) with DatasetWriter."""
    from policies.dataset import DatasetWriter

    rng = np.random.default_rng(seed)
    writer = DatasetWriter(root, task_name="reach", tag_ids=list(tag_ids))
    for i in range(episodes):
        mode = 1 if i % 2 == 0 else -1
        writer.add_episode(reach_episode(rng, mode=mode, tag_ids=tag_ids, **episode_kw),
                           scenario_yaml=f"synthetic: {{mode: {mode}}}\n", seed=seed * 1000 + i)
