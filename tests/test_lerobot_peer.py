"""LeRobot's policies as peers (policies/lerobot_peer.py, docs/lerobot.md).

The view and the chunk conversion are numpy and are tested everywhere: a chunk of the view's
actions, turned into our relative trajectory, is exactly the action our methods learn from
the same frame. The LeRobot round trip (write the view, train a tiny DiffusionPolicy, run it
behind our interface) needs lerobot 0.4.x, which needs torch < 2.11: it runs in the venv of
docs/lerobot.md (tools/lerobot_suite.sh) and is skipped where lerobot is absent.
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from policies import features, lerobot_peer as lp

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def _episode(T: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)

    def poses():
        p = np.cumsum(rng.normal(0, 0.001, (T, 3)), 0) + [0.4, 0.2, 0.9]
        q = rng.normal(0, 1, 4)
        R = features.matrix_from_rotvec(np.cumsum(rng.normal(0, 0.002, (T, 3)), 0)) @ \
            features.quat_to_matrix(q / np.linalg.norm(q))
        return np.c_[p, features.matrix_to_quat(R)]
    return {"left_hand.pose_command": poses(), "right_hand.pose_command": poses(),
            "right_hand.contact_command": (np.arange(T) > T // 3).astype(float),
            "right_hand.tau": np.linspace(0, 3, T), "tag_0.pose": poses(), "tag_0.tau": np.zeros(T)}


@pytest.mark.parametrize("k", [0, 7, 133, 290, 700, 880, 899])
def test_a_view_chunk_is_the_action_our_methods_learn(k):
    """Frame k's chunk of the view (32 frames of its phase from k, padded with the
    sub-episode's last, as LeRobot pads) is features.encode_actions' action at k, near the
    end of the episode too (k = 880, 899: padded)."""
    ep = _episode(900)
    actions, states = features.encode_actions(ep), features.encode_state(ep, tag_ids=[0])
    rows = lp.view_frames(ep, [0], k % features.STRIDE)
    j = k // features.STRIDE
    chunk = np.stack([rows[min(j + i, len(rows) - 1)][lp.ACTION_KEY] for i in range(features.HORIZON)])
    assert np.abs(lp.relative_chunk(chunk, states[k]) - actions[k]).max() < 1e-6
    # the observation is s_k split as LeRobot's diffusion wants it
    assert np.allclose(np.r_[rows[j][lp.STATE_KEY], rows[j][lp.ENV_KEY]], states[k], atol=1e-6)


def test_every_frame_is_in_one_phase_and_each_phase_ends_on_the_last_frame():
    ep = _episode(95)
    s = features.encode_state(ep, tag_ids=[0]).astype(np.float32)
    seen = []
    for phase in range(features.STRIDE):
        rows = lp.view_frames(ep, [0], phase)
        assert np.array_equal(rows[-1][lp.STATE_KEY], s[-1, :lp.ROBOT_DIM])
        seen += [r[lp.STATE_KEY].tobytes() for r in rows[:-1]] + ([] if (94 - phase) % 20 else [rows[-1][lp.STATE_KEY].tobytes()])
    assert sorted(seen) == sorted(row[:lp.ROBOT_DIM].tobytes() for row in s)


def test_the_views_stats_keep_a_still_hand_and_fixed_rotations_in_range():
    """LeRobot's min–max normalisation, (x − min) / (max − min) · 2 − 1, of a state from the
    loop: with the data's own min and max, a number that never moved in the demonstrations
    (here the left hand and every rotation) turns a float's rounding into inputs far outside
    [-1, 1]; with the view's widened stats it stays near the middle of the range."""
    n_tags = 1
    ep = _episode(50)
    s = features.encode_state(ep, tag_ids=[0]).astype(np.float32)
    s[:, :9] = s[0, :9]     # a still left hand
    stats = {lp.STATE_KEY: {"min": s[:, :20].min(0).tolist(), "max": s[:, :20].max(0).tolist()},
             lp.ENV_KEY: {"min": s[:, 20:].min(0).tolist(), "max": s[:, 20:].max(0).tolist()},
             lp.ACTION_KEY: {"min": s[:, :19].min(0).tolist(), "max": s[:, :19].max(0).tolist()},
             "index": {"min": [0], "max": [49]}}
    live = s[10, :20].astype(np.float64) + 3e-8      # the loop's float64, not the view's float32

    def lerobot_norm(x, st):
        lo, hi = np.array(st["min"]), np.array(st["max"])
        return 2 * (x - lo) / np.where(hi - lo == 0, 1e-8, hi - lo) - 1

    assert np.abs(lerobot_norm(live, stats[lp.STATE_KEY])).max() > 2   # blown up
    wide = lp.widened_stats(stats, n_tags)
    assert np.abs(lerobot_norm(live, wide[lp.STATE_KEY])).max() <= 1.0
    assert wide["index"] == stats["index"] and len(wide[lp.ENV_KEY]["min"]) == 10
    lay = features.state_layout(n_tags)
    assert np.allclose(np.array(wide[lp.STATE_KEY]["max"])[lay["effector_rot6d"]], 1.0)
    assert np.all(np.subtract(wide[lp.ACTION_KEY]["max"], wide[lp.ACTION_KEY]["min"])[:3] >= 0.1 - 1e-9)
    assert wide[lp.ACTION_KEY]["min"] == wide[lp.STATE_KEY]["min"][:19]   # the actions are commands


def test_a_chunk_of_the_wrong_width_is_refused():
    with pytest.raises(Exception, match=r"\(horizon, 19\)"):
        lp.relative_chunk(np.zeros((32, 13)), np.zeros(30))


@pytest.mark.skipif(__import__("importlib").util.find_spec("lerobot") is not None,
                    reason="lerobot is installed here: the refusal is for a Python without it")
def test_eval_of_a_lerobot_policy_without_lerobot_is_one_error_naming_the_venv(tmp_path):
    p = subprocess.run([sys.executable, "run.py", "eval", "--task", "reach", "--policy",
                        f"lerobot:{tmp_path}", "--trials", "1", "--out", str(tmp_path / "o")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    assert "lerobot 0.4.x" in p.stderr and "docs/lerobot.md" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_a_lerobot_diffusion_trained_on_the_view_runs_behind_our_interface(tmp_path):
    """The round trip with the real tools: write the view of a small dataset with LeRobot's
    writer, train LeRobot's DiffusionPolicy on it for a few steps with `lerobot-train`, load
    it as `lerobot:<dir>` and predict our (32, 13) trajectory, the same one for the same seed."""
    pytest.importorskip("lerobot")
    from policies.inference import load_policy
    from policies.synthetic import write_reach_dataset

    write_reach_dataset(tmp_path / "ds", episodes=2)
    figs = lp.write_view(tmp_path / "ds", tmp_path / "view")
    assert figs["episodes"] == 2 * features.STRIDE and figs["fps"] == 5
    train = [str(__import__("pathlib").Path(sys.executable).with_name("lerobot-train")),
             "--dataset.repo_id=talos/reach_policy_view", f"--dataset.root={tmp_path / 'view'}",
             "--policy.type=diffusion", "--policy.push_to_hub=false", "--policy.device=cpu",
             "--policy.n_obs_steps=1", "--policy.horizon=32", "--policy.n_action_steps=32",
             "--policy.drop_n_last_frames=0", "--policy.down_dims=[8,16,16]", "--policy.kernel_size=5",
             "--policy.num_train_timesteps=10", "--policy.num_inference_steps=10",
             "--batch_size=4", "--steps=2", "--save_freq=2", "--num_workers=0",
             f"--output_dir={tmp_path / 'train'}", "--job_name=t", "--wandb.enable=false"]
    p = subprocess.run(train, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    ckpt = tmp_path / "train" / "checkpoints" / "last" / "pretrained_model"
    pol = load_policy(f"lerobot:{ckpt}", seed=3)
    state = features.encode_state({k: v[40] for k, v in _episode(100).items()}, tag_ids=[0])
    a = pol.predict(state)
    assert a.shape == (features.HORIZON, features.ACTION_DIM) and np.all(np.isfinite(a))
    assert pol.sampler == "lerobot-diffusion:10" and pol.latency_sampler == "ddpm:10"
    pol.reseed(3)
    assert np.array_equal(pol.predict(state), a)


def test_a_sampler_for_a_lerobot_policy_is_refused_before_anything_loads(tmp_path):
    from common.errors import UserError
    from policies.inference import load_policy

    with pytest.raises(UserError, match="--sampler flow:20: a LeRobot policy samples as its own config says"):
        load_policy(f"lerobot:{tmp_path}", sampler="flow:20")
