"""Training samples (state, action chunk) from a dataset, built batch by batch (numpy).

Chunks are not stored: 32 × 13 floats per frame would be ~1.6 kB × every 100 Hz frame.
Instead the current commands of every frame are kept once (positions, rotation matrices,
contact) with, per frame, the indices of its 32 future frames; a batch gathers them and
encodes with policies.features.relative_actions, the same function as everywhere else.
"""
from __future__ import annotations

import numpy as np

from common.errors import UserError
from policies import features
from policies.dataset import DatasetReader


def check_episodes(ds: DatasetReader, episodes: list[int] | None) -> list[int]:
    """The episode indices to train on: all, or a non-empty list of distinct indices of `ds`."""
    if episodes is None:
        return list(range(ds.num_episodes))
    bad = [e for e in episodes if not isinstance(e, int) or not 0 <= e < ds.num_episodes]
    if not episodes or bad or len(set(episodes)) != len(episodes):
        raise UserError(f"episodes {list(episodes)}: expected distinct episode indices of dataset "
                        f"'{ds.root}' (0..{ds.num_episodes - 1}), at least one")
    return list(episodes)


class TrainingSet:
    def __init__(self, ds: DatasetReader, *, horizon: int = features.HORIZON,
                 stride: int = features.STRIDE, episodes: list[int] | None = None):
        """`episodes`: the dataset's episode indices to train on (None: all)."""
        if ds.num_episodes == 0:
            raise UserError(f"dataset '{ds.root}' holds no episode: record some first")
        episodes = check_episodes(ds, episodes)
        if ds.fps != features.FPS:
            raise UserError(f"dataset '{ds.root}' recorded at {ds.fps} Hz: the policy "
                            f"encoding expects {features.FPS} Hz")
        self.tag_ids = ds.tag_ids
        cols = ["observation.state"] + [features.pose_column(e) for e in features.EFFECTORS] \
            + [features.contact_column(e) for e in features.CONTACT_EFFECTORS]
        states, poses, contact, future = [], [], [], []
        start, bounds = 0, [0]
        for i in episodes:
            ep = ds.episode(i, columns=cols)
            T = len(ep["observation.state"])
            states.append(ep["observation.state"])
            poses.append(np.stack([ep[features.pose_column(e)] for e in features.EFFECTORS], 1))
            contact.append(np.stack([ep[features.contact_column(e)]
                                     for e in features.CONTACT_EFFECTORS], 1))
            future.append(start + features.chunk_indices(T, horizon=horizon, stride=stride))
            start += T
            bounds.append(start)
        self.states = np.concatenate(states).astype(np.float32)
        if self.states.shape[1] != features.state_dim(len(self.tag_ids)):
            raise UserError(f"dataset '{ds.root}': observation.state has {self.states.shape[1]}"
                            f" numbers, expected {features.state_dim(len(self.tag_ids))} for tags "
                            f"{self.tag_ids}")
        if not np.all(np.isfinite(self.states)):
            raise UserError(f"dataset '{ds.root}': observation.state holds NaN or inf")
        poses = np.concatenate(poses).astype(np.float64)
        self.pos = poses[..., :3]
        self.rot = features.quat_to_matrix(poses[..., 3:])
        self.contact = np.concatenate(contact).astype(np.float64)
        self.future = np.concatenate(future)
        # frames episode_bounds[i]:episode_bounds[i + 1] are the i-th episode trained on
        self.episode_bounds = np.asarray(bounds)
        self.tag_tau = features.state_layout(len(self.tag_ids))["tag_tau"]

    def __len__(self) -> int:
        return len(self.states)

    def actions(self, idx: np.ndarray) -> np.ndarray:
        """(len(idx), horizon, 13) float64 action chunks of frames idx."""
        fut = self.future[idx]
        return features.relative_actions(self.pos[idx], self.rot[idx], self.pos[fut], self.rot[fut],
                                  self.contact[fut])

    def action_range(self, chunk: int = 4096) -> tuple[np.ndarray, np.ndarray]:
        lo = np.full(features.ACTION_DIM, np.inf)
        hi = -lo
        for s in range(0, len(self), chunk):
            a = self.actions(np.arange(s, min(s + chunk, len(self))))
            lo = np.minimum(lo, a.min((0, 1)))
            hi = np.maximum(hi, a.max((0, 1)))
        return lo, hi

    def batch(self, idx: np.ndarray, rng: np.random.Generator, *, tau_tag_aug_prob: float
              ) -> tuple[np.ndarray, np.ndarray]:
        """States (with τ_tag augmentation) and action chunks of frames idx."""
        s = self.states[idx].copy()
        if tau_tag_aug_prob > 0 and len(self.tag_tau):
            # occlusion robustness (paper §III-B): the pose stays, its age becomes random
            hit = rng.random((len(idx), len(self.tag_tau))) < tau_tag_aug_prob
            rnd = rng.uniform(0.0, features.TAU_MAX, hit.shape).astype(np.float32)
            s[:, self.tag_tau] = np.where(hit, rnd, s[:, self.tag_tau])
        return s, self.actions(idx)
