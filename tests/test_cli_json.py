"""`--json` on every subcommand: the figures as one JSON object on the last stdout line, and
`--workers K` records what one worker records (docs/architecture.md §The command line)."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import run as run_py
from policies.dataset import DatasetReader, DatasetWriter
from policies.synthetic import reach_episode

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"down_dims": (8, 16, 16), "time_embed_dim": 16, "n_groups": 4}
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::torch.jit.TracerWarning")


def run(*args, timeout=600):
    return subprocess.run([sys.executable, "run.py", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


def last_json(p) -> dict:
    assert p.returncode == 0, p.stderr[-3000:]
    obj = json.loads(p.stdout.strip().splitlines()[-1])
    assert isinstance(obj, dict) and obj
    return obj


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, one_thread):
    """A synthetic reach dataset and a small flow checkpoint trained on it."""
    from policies.train import train

    root = tmp_path_factory.mktemp("cli")
    ds = root / "ds"
    w = DatasetWriter(ds, task_name="reach", tag_ids=[0])
    for i, mode in enumerate((1, -1)):
        w.add_episode(reach_episode(np.random.default_rng(i), mode=mode, wait_s=0.3, move_s=0.5, hold_s=0.2),
                      scenario_yaml=f"random_seed: {i}\n", seed=i)
    train(str(ds), "flow", str(root / "flow"), epochs=1, model_config=SMALL, progress=False)
    return root


def test_every_subcommand_takes_json():
    parser = run_py.build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, sp in sub.choices.items():
        assert "--json" in sp._option_string_actions, name


@pytest.mark.slow
@pytest.mark.parametrize("args, key", [
    (["sim", "--task", "reach", "--duration", "0.3", "--no-meshcat"], "fell"),
    (["bench", "demonstrator", "--task", "reach", "--seeds", "20"], "choice_predictability"),
    (["bench", "loop", "--task", "reach", "--duration", "0.5"], "overhead_over_plant"),
    (["hardware", "--lcm-url", "memq://", "--sim-robot", "--task", "reach", "--mode", "stand",
      "--duration", "0.3"], "fell"),
], ids=["sim", "bench-demonstrator", "bench-loop", "hardware"])
def test_json_of_the_quick_commands(args, key):
    assert key in last_json(run(*args, "--json"))


@pytest.mark.slow
def test_json_of_collect_replay_train_and_eval(tiny, tmp_path):
    c = last_json(run("collect", "--task", "reach", "--episodes", "1", "--duration", "0.3",
                      "--out", tmp_path / "d", "--json"))
    assert c["episodes"] == 1 and c["dataset"]["episodes"] == 1
    assert last_json(run("replay", tmp_path / "d", "--episode", "0", "--no-meshcat", "--json"))["frames"] > 0
    t = last_json(run("train", "--dataset", tiny / "ds", "--method", "supervised", "--out", tmp_path / "s",
                      "--epochs", "1", "--json"))
    assert t["epochs"] == 1
    e = last_json(run("eval", "--task", "reach", "--policy", tiny / "flow", "--trials", "1", "--duration", "0.3",
                      "--out", tmp_path / "e", "--json"))
    assert e["trials"] == 1 and e["errors"] == 0


@pytest.mark.slow
def test_json_of_experiment_on_a_finished_study(tmp_path):
    """The first committed U-box study (the one-epoch Flow, 20 trials per arm), every trial
    recorded: the experiment reruns nothing and prints its summaries."""
    out = tmp_path / "ubox"
    shutil.copytree(ROOT / "results" / "ubox_1epoch", out, ignore=shutil.ignore_patterns("superseded"))
    s = last_json(run("experiment", "ubox", "--out", out, "--checkpoints", ROOT / "results" / "tbox_1epoch" / "checkpoints",
                      "--trials", "20", "--json"))
    assert s["flow:20/in"]["trials"] == 20 and s["shared:flow:20/in"]["trials"] == 20


@pytest.mark.slow
def test_two_collect_workers_record_what_one_does(tmp_path):
    for k in (1, 2):
        last_json(run("collect", "--task", "reach", "--episodes", "2", "--duration", "0.4", "--seed", "3",
                      "--workers", k, "--out", tmp_path / f"w{k}", "--json"))
    one, two = DatasetReader(tmp_path / "w1"), DatasetReader(tmp_path / "w2")
    assert [one.episode_meta(i)["seed"] for i in range(2)] == [two.episode_meta(i)["seed"] for i in range(2)]
    for i in range(2):
        a, b = one.episode(i), two.episode(i)
        assert a.keys() == b.keys() and all(np.array_equal(a[c], b[c]) for c in a), i


VOLATILE = ("wall_s", "inference_ms_median")   # the machine's timings, not the trial's outcome


@pytest.mark.slow
def test_two_eval_workers_record_what_one_does(tiny, tmp_path):
    from common.trials import TrialLog

    recs = {}
    for k in (1, 2):
        last_json(run("eval", "--task", "reach", "--policy", tiny / "flow", "--trials", "2", "--duration", "0.6",
                      "--workers", k, "--out", tmp_path / f"w{k}", "--json"))
        recs[k] = {r["seed"]: {f: v for f, v in r.items() if f not in VOLATILE}
                   for r in TrialLog(tmp_path / f"w{k}" / "trials.jsonl").records()}
    assert recs[1] == recs[2]


def test_every_option_has_help_that_states_its_default():
    parser = run_py.build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, sp in sub.choices.items():
        text = sp.format_help()
        for a in sp._actions:
            if a.option_strings and a.dest != "help":
                assert a.help, (name, a.option_strings)
                if a.default is not None and a.default is not False:
                    assert "default" in (a.help or "") or f"(default: {a.default})" in " ".join(text.split()), \
                        (name, a.option_strings)
