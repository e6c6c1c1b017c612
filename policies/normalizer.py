"""Affine normalisation of states and actions to [-1, 1], stored inside the checkpoint.

x_n = (x − offset) / scale with offset the middle and scale the half-range of each number
over the training data (Diffusion Policy's min–max normaliser), except:
  * numbers with a known range use it: 6-D rotation components [-1, 1], contact c and γ
    [0, 1], τ [0, 20] (so τ_tag augmentation over [0, 20] stays in range);
  * half-ranges have a floor (5 cm for positions, 0.05 rad for rotation vectors) so that a
    signal that hardly moves in the data (a still hand, sensor jitter) is not blown up to
    full scale, which would make the generative models model its noise.
The data stay inside [-1, 1] (the floors only widen the ranges), as DDPM's clipping expects.
numpy only.
"""
from __future__ import annotations

import numpy as np

from policies import features

POSITION_FLOOR = 0.05   # m
ROTVEC_FLOOR = 0.05     # rad
_KEYS = ("state_offset", "state_scale", "action_offset", "action_scale")


def state_ranges(state_min, state_max, n_tags: int) -> tuple[np.ndarray, np.ndarray]:
    """The range each state number is normalised over, from its minimum and maximum in the
    training data (D,): the known ranges where a number has one, positions widened to the
    floor about their middle. The LeRobot view's stats use the same (policies/lerobot_peer.py)."""
    lo, hi = np.array(state_min, np.float64), np.array(state_max, np.float64)
    lay = features.state_layout(n_tags)
    pos = np.concatenate([lay["effector_position"], lay["tag_position"]])
    mid, half = (lo[pos] + hi[pos]) / 2, np.maximum((hi[pos] - lo[pos]) / 2, POSITION_FLOOR)
    lo[pos], hi[pos] = mid - half, mid + half
    for key, (a, b) in (("effector_rot6d", (-1, 1)), ("tag_rot6d", (-1, 1)),
                        ("contact", (0, 1)), ("tau_eff", (0, features.TAU_MAX)),
                        ("tag_tau", (0, features.TAU_MAX))):
        lo[lay[key]], hi[lay[key]] = a, b
    return lo, hi


class Normalizer:
    def __init__(self, state_offset, state_scale, action_offset, action_scale):
        self.state_offset = np.asarray(state_offset, dtype=np.float32)
        self.state_scale = np.asarray(state_scale, dtype=np.float32)
        self.action_offset = np.asarray(action_offset, dtype=np.float32)
        self.action_scale = np.asarray(action_scale, dtype=np.float32)

    @classmethod
    def fit(cls, *, state_min, state_max, action_min, action_max, n_tags: int) -> "Normalizer":
        """From per-number minima and maxima of the training states (D,) and actions (13,)."""
        lo_s, hi_s = state_ranges(state_min, state_max, n_tags)
        lo_a, hi_a = np.array(action_min, np.float64), np.array(action_max, np.float64)
        floor_a = np.zeros_like(lo_a)
        for i in range(len(features.EFFECTORS)):
            floor_a[6 * i:6 * i + 3] = POSITION_FLOOR
            floor_a[6 * i + 3:6 * i + 6] = ROTVEC_FLOOR
        g = slice(6 * len(features.EFFECTORS), features.ACTION_DIM)
        lo_a[g], hi_a[g] = 0.0, 1.0

        def affine(lo, hi, floor):
            off = (lo + hi) / 2
            half = np.maximum((hi - lo) / 2, floor)
            return off, np.where(half < 1e-6, 1.0, half)   # constant number: only shifted
        return cls(*affine(lo_s, hi_s, np.zeros_like(lo_s)), *affine(lo_a, hi_a, floor_a))

    @classmethod
    def identity(cls, state_dim: int, action_dim: int = features.ACTION_DIM) -> "Normalizer":
        return cls(np.zeros(state_dim), np.ones(state_dim), np.zeros(action_dim),
                   np.ones(action_dim))

    def normalize_state(self, s: np.ndarray) -> np.ndarray:
        return ((s - self.state_offset) / self.state_scale).astype(np.float32)

    def normalize_action(self, a: np.ndarray) -> np.ndarray:
        return ((a - self.action_offset) / self.action_scale).astype(np.float32)

    def unnormalize_action(self, a: np.ndarray) -> np.ndarray:
        return a * self.action_scale + self.action_offset

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in _KEYS}

    @classmethod
    def from_arrays(cls, arrays) -> "Normalizer":
        return cls(*(np.asarray(arrays[k]) for k in _KEYS))
