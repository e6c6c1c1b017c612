"""`run.py collect` and `run.py replay` end to end: one scripted reach demonstration
through the whole closed loop (camera, detector, SEIKO, recorder), written and read back."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from policies import features
from policies.dataset import DatasetReader

pytestmark = pytest.mark.slow  # a whole collected episode

ROOT = os.path.join(os.path.dirname(__file__), "..")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("collect") / "reach1"
    r = subprocess.run([sys.executable, "run.py", "collect", "--task", "reach", "--episodes", "1",
                        "--seed", "3", "--out", str(out), "--json"], cwd=ROOT,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    return out, json.loads(r.stdout.strip().splitlines()[-1])


def test_one_collected_reach_episode_is_a_consistent_dataset(dataset):
    out, figures = dataset
    assert figures["episodes"] == 1 and figures["fell_count"] == 0
    ds = DatasetReader(out)
    assert ds.num_episodes == 1 and ds.task_name == "reach"
    ep = ds.episode(0)
    T = ds.episode_meta(0)["length"]
    assert T > 100
    policy = [*[features.pose_column(e) for e in features.EFFECTORS], *[features.contact_column(e) for e in features.CONTACT_EFFECTORS],
              *[features.tau_column(e) for e in features.CONTACT_EFFECTORS],
              *[c for t in ds.tag_ids for c in (features.tag_pose_column(t), features.tag_tau_column(t))],
              "observation.state", "action"]
    for name in policy:
        assert np.all(np.isfinite(ep[name])), name
    for eff in features.CONTACT_EFFECTORS:
        assert set(np.unique(ep[features.contact_column(eff)])) <= {0.0, 1.0}
        assert set(np.unique(ep[f"{eff}.contact_state"])) <= {0.0, 1.0}
    # the policy's input of every row is the encoding of that row's signals
    assert np.allclose(ep["observation.state"], features.encode_state(ep, tag_ids=ds.tag_ids), atol=1e-5)
    # the camera saw the platform tag during the episode
    assert np.min(ep[features.tag_tau_column(ds.tag_ids[0])]) < 0.05


def test_replay_of_the_episode_without_meshcat_exits_0(dataset):
    """It replays the whole episode (every recorded frame, its duration) and starts no server."""
    out, _ = dataset
    r = subprocess.run([sys.executable, "run.py", "replay", str(out), "--episode", "0", "--no-meshcat", "--json"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    fig = json.loads(r.stdout.splitlines()[-1])
    t = DatasetReader(out).episode(0, columns=["timestamp"])["timestamp"]
    assert fig["episode"] == 0 and fig["frames"] == len(t)
    assert fig["duration_s"] == pytest.approx(float(t[-1] - t[0]), abs=0.01)
    assert "Meshcat" not in r.stderr


def test_collect_on_a_scenario_variant_records_the_variant(tmp_path):
    """`collect --scenario`: the episodes run, and store, the variant (here: another SEIKO
    weight), so a dataset that mixes variants tells them apart."""
    from apps.collect import collect

    base = open(os.path.join(ROOT, "diagrams", "scenarios", "reach.yaml")).read()
    variant = tmp_path / "reach_variant.yaml"
    variant.write_text(base + "\nsoftware_render_threads: 1\n")
    out = tmp_path / "ds"
    figures = collect(task="reach", episodes=1, out=str(out), seed=3, duration=0.3,
                      scenario_file=str(variant))
    assert figures["episodes"] == 1
    recorded = DatasetReader(out).episode_meta(0)["scenario_yaml"]
    assert "software_render_threads: 1" in recorded
