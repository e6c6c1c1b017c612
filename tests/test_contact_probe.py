"""tools/contact_probe.py: the probe finds the input a support decision reads, and names a bad file."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from policies import features  # noqa: E402
from policies.normalizer import Normalizer  # noqa: E402
from tools import contact_probe  # noqa: E402

TAGS = [1]


def _frames(n: int = 40) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(3)
    t = np.arange(n) * 0.01
    left = np.tile([0.45, 0.25, 0.9, 1.0, 0.0, 0.0, 0.0], (n, 1))
    left[:, 0] = rng.uniform(0.30, 0.70, n)
    right = np.tile([0.40, -0.30, 0.9, 1.0, 0.0, 0.0, 0.0], (n, 1))
    right[:, :2] += rng.normal(0, 0.03, (n, 2))
    box = np.tile([0.55, 0.0, 0.75, 1.0, 0.0, 0.0, 0.0], (n, 1))
    return {"timestamp": t, "left_hand.pose_command": left, "right_hand.pose_command": right,
            "right_hand.contact_command": (np.arange(n) % 2).reshape(n, 1).astype(float),
            "right_hand.tau": rng.uniform(0, 20, (n, 1)), "tag_1.pose": box, "tag_1.tau": np.zeros((n, 1))}


class _ReachReader:
    """A policy whose γ is 1 exactly when the left hand's commanded x is beyond 0.58 m."""
    tag_ids = TAGS

    def __init__(self):
        self.normalizer = Normalizer.identity(features.state_dim(len(TAGS)))

    def reseed(self, seed):
        pass

    def predict_batch(self, states):
        a = np.zeros((len(states), features.HORIZON, features.ACTION_DIM))
        a[:, :, contact_probe.GAMMA] = (states[:, 0] > 0.58)[:, None]
        return a


def test_the_blocks_cover_the_state_once_each():
    cols = sorted(c for block in contact_probe.state_blocks(TAGS).values() for c in block)
    assert cols == list(range(features.state_dim(len(TAGS))))
    assert contact_probe.state_blocks(TAGS)["left_hand.position"] == [0, 1, 2]


def test_the_probe_finds_what_the_decision_reads_and_nothing_else():
    frames = _frames()
    states = features.encode_state(frames, tag_ids=TAGS)
    out = contact_probe.probe(_ReachReader(), states, horizon_steps=20, to=[0.50, 0.64], repeats=3, seed=0)
    reads = out["reads"]
    assert reads["left_hand.position"]["decisions_flipped"] > 0.2
    assert all(r["mean_abs_dgamma"] == 0 for name, r in reads.items() if name != "left_hand.position")
    # a block that never varies is marked, so its zero is not read as "ignored"
    assert not reads["tag_1.position"]["varies"] and reads["right_hand.tau"]["varies"]
    assert out["support_off_states"] == 20
    assert out["moved"] == "left_hand.x" and out["support_off_enables_at"] == {"0.50": 0.0, "0.64": 1.0}


def test_the_cli_probes_a_checkpoint_and_names_a_file_without_a_signal(tmp_path):
    good, bad = tmp_path / "trial.npz", tmp_path / "partial.npz"
    frames = _frames()
    np.savez(good, **frames)
    np.savez(bad, **{k: v for k, v in frames.items() if k != "right_hand.tau"})
    cmd = [sys.executable, "tools/contact_probe.py", "--policy", "models/policies/tbox_flow", "--every", "0.05"]
    p = subprocess.run(cmd + [str(good)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.splitlines()[-1])
    assert out["states"] == 8 and set(out["reads"]) == set(contact_probe.state_blocks(TAGS))
    p = subprocess.run(cmd + [str(good), str(bad)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "partial.npz" in p.stderr and "right_hand.tau" in p.stderr
    p = subprocess.run(cmd + ["--move", "left_hand.w", str(good)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "--move 'left_hand.w'" in p.stderr and "left_hand.x" in p.stderr
