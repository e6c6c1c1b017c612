"""`python run.py bench fit`: how closely a checkpoint's trajectories follow recorded
demonstrations, open loop (numpy and torch; no simulator).

At frames `every_s` apart in each episode of a dataset, the policy predicts its action chunk
from the recorded state, and the chunk is compared with the chunk the demonstration itself
went on to command (policies/data.TrainingSet, the training targets). This separates two
reasons why a policy fails in closed loop: a poor fit shows here, on the training episodes
or on held-out ones; a good fit that still fails in the loop points at the states the policy
reaches there, which no demonstration visited. Diffusion Policy's workspace logs the same
comparison during training (its "train action MSE").

A demonstration's future is not a function of its state (the scripted operator draws its
speeds, waits and tremor per episode; a person varies too), so even a perfect policy has
an error here: compare methods and checkpoints on the same episodes, not with zero.
"""
from __future__ import annotations

import numpy as np

from common import random_streams
from common.errors import UserError
from policies import features
from policies.data import TrainingSet
from policies.dataset import DatasetReader
from policies.inference import Policy

# Steps of the 0.2 s grid reported: 1 s, 3 s and the horizon's end (6.2 s).
REPORT_STEPS = (5, 15, features.HORIZON - 1)
BATCH = 64


def open_loop_fit(*, policy: str, dataset: str, sampler: str | None = None,
                  episodes: list[int] | None = None, every_s: float = 0.5, seed: int = 0) -> dict:
    """Figures of the fit of checkpoint `policy` on the episodes of `dataset` (all by default):
    per effector the median position error in cm at the REPORT_STEPS, the median rotation
    error in degrees at the horizon's end, and the contact command's mean absolute error."""
    if not every_s > 0:
        raise UserError(f"--every {every_s}: expected a positive number of seconds")
    ds = DatasetReader(dataset)
    ts = TrainingSet(ds, episodes=episodes)
    pol = Policy.load(policy, sampler=sampler)
    pol.check_compatible(ds.tag_ids, task_name=ds.task_name, against=f"dataset '{dataset}'")
    pol.reseed(random_streams.integer_seed(seed, random_streams.POLICY_SAMPLING))
    step = max(1, int(round(every_s * features.FPS)))
    bounds = ts.episode_bounds
    idx = np.concatenate([np.arange(a, b, step) for a, b in zip(bounds[:-1], bounds[1:])])
    truth = ts.actions(idx)
    pred = np.concatenate([pol.predict_batch(ts.states[idx[i:i + BATCH]]) for i in range(0, len(idx), BATCH)])
    return {"policy": policy, "sampler": pol.sampler, "dataset": dataset,
            "episodes": len(bounds) - 1, "frames": int(len(idx)), "every_s": step / features.FPS,
            **fit_figures(pred, truth)}


def fit_figures(pred: np.ndarray, truth: np.ndarray) -> dict:
    """The errors of predicted chunks `pred` against the demonstrations' `truth`, both
    (N, HORIZON, 13) relative trajectories (policies/features: per effector Δposition and
    axis-angle, then the contact commands)."""
    figures = {}
    end = features.HORIZON - 1
    for e, eff in enumerate(features.EFFECTORS):
        p, r = slice(6 * e, 6 * e + 3), slice(6 * e + 3, 6 * e + 6)
        err_cm = 100.0 * np.linalg.norm(pred[:, :, p] - truth[:, :, p], axis=-1)
        for k in REPORT_STEPS:
            figures[f"{eff}.pos_err_cm_median_{k * features.STEP_DT:g}s"] = round(float(np.median(err_cm[:, k])), 3)
        rel = np.swapaxes(features.matrix_from_rotvec(pred[:, end, r]), -1, -2) @ features.matrix_from_rotvec(truth[:, end, r])
        ang = np.degrees(np.linalg.norm(features.rotvec_from_matrix(rel), axis=-1))
        figures[f"{eff}.rot_err_deg_median_{end * features.STEP_DT:g}s"] = round(float(np.median(ang)), 3)
    c = 6 * len(features.EFFECTORS)
    for j, eff in enumerate(features.CONTACT_EFFECTORS):
        figures[f"{eff}.contact_abs_err_mean"] = round(float(np.mean(np.abs(pred[:, :, c + j] - truth[:, :, c + j]))), 4)
    return figures
