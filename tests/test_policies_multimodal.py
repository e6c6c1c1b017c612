"""Multimodality is real: generative policies keep both modes, supervised cloning averages.

Each method is trained through policies.train on a small synthetic bimodal reach data set
written by the dataset writer: from one and the same start state, half of the episodes move
the right hand 0.3 m to +y, the other half 0.3 m to −y. Samples drawn at that start state
must land in both modes (each ≥ 30 %) and almost never between them (< 5 %); the supervised
network must land between them. Smaller U-Nets than the paper's, batches of 64 (the cost
follows the samples seen, and fewer, larger steps learn as well as many small ones) and 100
to 200 samples per sampler keep the module to about a minute of CPU (same code path: writer,
training loop, checkpoint, Policy). Checked over training seeds 0, 1 and 2: the flow keeps
≤ 1 % of 200 samples between the modes, DDPM none (medians within 1 cm of ±0.3 m).
"""
import time
import warnings

import numpy as np
import pytest

from policies import features
from policies.inference import Policy
from policies.synthetic import MODE_OFFSET_Y, reach_episode, write_reach_dataset
from policies.train import train

EPISODE = {"start_noise": 0.0, "tag_noise": 0.0, "wait_s": 0.6, "move_s": 0.2, "hold_s": 0.0,
           "tau0": 5.0}
FULL = {"down_dims": (32, 32, 32), "time_embed_dim": 32}
# DDPM's "sample" prediction keeps the modes clean with one level less (a quarter cheaper);
# the flow keeps its wider margin with the third (seed 0: 2 % vs 3 % of 100 between)
MODEL = {"flow": FULL, "ddpm": {"down_dims": (32, 32), "time_embed_dim": 32},
         "supervised": FULL}
TRAIN = {"lr": 5e-3, "warmup_steps": 50}
# 8 episodes × 80 frames = 640 frames: 10 steps per epoch at 64, 5 at 128
BATCH = {"flow": 64, "ddpm": 64, "supervised": 128}
# the flow needs the most steps to empty the gap (300); DDPM's "sample" prediction and the
# supervised mean settle sooner
EPOCHS = {"flow": 30, "ddpm": 15, "supervised": 5}
# samples per sampler: each mode ≥ 30 % is ≥ 4 standard deviations below 50 %; the flow,
# whose gap held up to 2 % of 100 samples (DDPM's none), gets 200 so that < 5 % keeps a margin
SAMPLES = {"flow": 200, "ddpm": 100, "supervised": 100}
pytestmark = [pytest.mark.slow,  # trainings of tens of seconds
              pytest.mark.usefixtures("one_thread")]  # tests/conftest.py


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("bimodal") / "reach"
    write_reach_dataset(root, episodes=8, **EPISODE)
    return root


def _landing(policy: Policy) -> np.ndarray:
    """Where each sampled trajectory takes the right hand: its mean y offset over the last
    2 s of the 6.4 s horizon (the data hold still there at ±0.3 m)."""
    ep = reach_episode(np.random.default_rng(7), mode=1, **EPISODE)
    state = features.encode_state({k: v[0] for k, v in ep.items()}, tag_ids=[0])
    a = policy.predict_batch(np.tile(state, (SAMPLES[policy.method], 1)))
    assert np.all(np.isfinite(a))
    dy = a[:, -10:, 6 + 1]                 # right hand (effector 1) position y, last 10 steps
    return dy.mean(axis=1)


def _fractions(land: np.ndarray) -> tuple[float, float, float]:
    """Fractions nearer the +mode, nearer the −mode (than the midpoint), and in the middle
    third of the gap between the modes."""
    h = MODE_OFFSET_Y
    return (float(np.mean(land > h / 2)), float(np.mean(land < -h / 2)),
            float(np.mean(np.abs(land) < h / 3)))


def _train(dataset, tmp_path, method):
    """Train; returns the CPU seconds it took (wall time would count other jobs' load)."""
    t0 = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        train(str(dataset), method, str(tmp_path / method), epochs=EPOCHS[method],
              batch_size=BATCH[method],
              model_config=MODEL[method], train_config=TRAIN, progress=False)
    return time.process_time() - t0


@pytest.mark.parametrize("method, samplers", [("flow", ["flow:20"]),
                                              ("ddpm", ["ddpm:100", "ddim:20"])])
def test_generative_policies_keep_both_modes(dataset, tmp_path, method, samplers):
    seconds = _train(dataset, tmp_path, method)
    for spec in samplers:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            policy = Policy.load(tmp_path / method, sampler=spec, seed=0)
            land = _landing(policy)
        up, down, between = _fractions(land)
        info = (f"{spec}: +mode {up:.2f}, −mode {down:.2f}, between {between:.2f}, "
                f"trained in {seconds:.0f} CPU s; landing quartiles "
                f"{np.percentile(land, [25, 50, 75]).round(3)}")
        assert up >= 0.30 and down >= 0.30, info
        assert between < 0.05, info
        # the modes are where the demonstrations go, not just on either side of zero
        assert abs(np.median(land[land > 0]) - MODE_OFFSET_Y) < 0.1, info
        assert abs(np.median(land[land < 0]) + MODE_OFFSET_Y) < 0.1, info
        print(info)


def test_supervised_policy_lands_between_the_modes(dataset, tmp_path):
    seconds = _train(dataset, tmp_path, "supervised")
    policy = Policy.load(tmp_path / "supervised", seed=0)
    land = _landing(policy)
    up, down, between = _fractions(land)
    assert np.ptp(land) < 1e-6                            # deterministic
    assert between == 1.0 and up == 0 and down == 0, land[:3]
    print(f"supervised: lands at {land[0]:+.3f} m, trained in {seconds:.0f} CPU s")
