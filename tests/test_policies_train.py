"""Training end to end through run.py, checkpoints without pickle, resume, inference errors."""
import json
import os
from pathlib import Path
import warnings

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

import run
from common.errors import UserError
from policies import features
from policies.inference import Policy
from policies.synthetic import reach_episode, write_reach_dataset
from policies.train import train

pytestmark = [pytest.mark.filterwarnings("ignore::DeprecationWarning",
                                         "ignore::torch.jit.TracerWarning"),
              pytest.mark.usefixtures("one_thread")]  # tests/conftest.py
SMALL = {"down_dims": (8, 16, 16), "time_embed_dim": 16, "n_groups": 4}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A tiny dataset in the recorder's layout, written by the project's writer."""
    root = tmp_path_factory.mktemp("data") / "reach"
    write_reach_dataset(root, episodes=2, wait_s=0.3, move_s=0.5, hold_s=0.2)
    return root


@pytest.fixture(scope="module")
def flow_ckpt(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("ckpt") / "flow"
    train(str(dataset), "flow", str(out), epochs=2, model_config=SMALL, progress=False)
    return out


def _state(tags=(0,)):
    ep = reach_episode(np.random.default_rng(5), mode=1, tag_ids=tags)
    return features.encode_state({k: v[0] for k, v in ep.items()}, tag_ids=list(tags))


@pytest.mark.slow
def test_run_py_train_end_to_end_then_predict(dataset, tmp_path, capsys):
    out = tmp_path / "ckpt"
    rc = run.main(["train", "--dataset", str(dataset), "--method", "ddpm", "--out", str(out),
                   "--epochs", "2", "--batch-size", "64", "--json"])
    cap = capsys.readouterr()
    assert rc == 0
    fig = json.loads(cap.out.strip().splitlines()[-1])
    assert fig["epochs"] == 2 and fig["method"] == "ddpm" and np.isfinite(fig["final_loss"])
    assert fig["params"] == 666_373 and fig["steps"] == 2 * int(np.ceil(fig["frames"] / 64))
    assert "train ddpm" not in cap.err      # no progress bar where stderr is not a terminal
    # checkpoint: safetensors + JSON only, nothing pickled
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "model.safetensors",
                                                      "train_state.safetensors"]
    for name in ("model.safetensors", "train_state.safetensors"):
        assert not (out / name).read_bytes().startswith(b"\x80")      # pickle protocol
        load_file(out / name)
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["method"] == "ddpm" and cfg["tag_ids"] == [0] and cfg["status"]["epochs_done"] == 2
    weights = load_file(out / "model.safetensors")
    assert {"normalizer.state_offset", "normalizer.action_scale"} <= set(weights)
    policy = Policy.load(out, sampler="ddim:20", seed=0)
    a = policy.predict(_state())
    assert a.shape == (32, 13) and np.all(np.isfinite(a))
    policy.sampler = "ddpm:100"
    assert np.all(np.isfinite(policy.predict(_state())))


def test_resume_continues_exactly_where_it_stopped(dataset, tmp_path):
    kw = {"model_config": SMALL, "progress": False, "batch_size": 128}
    train(str(dataset), "flow", str(tmp_path / "straight"), epochs=4, **kw)
    first = train(str(dataset), "flow", str(tmp_path / "split"), epochs=4, stop_after_epochs=2, **kw)
    assert first["epochs"] == 2
    cfg = json.loads((tmp_path / "split" / "config.json").read_text())
    assert cfg["status"]["epochs_done"] == 2
    second = train(str(dataset), "flow", str(tmp_path / "split"), resume=True, progress=False)
    assert second["epochs"] == 4 and second["steps"] == 4 * int(np.ceil(second["frames"] / 128))
    a = load_file(tmp_path / "straight" / "model.safetensors")
    b = load_file(tmp_path / "split" / "model.safetensors")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    # a finished run resumed again trains nothing and changes nothing
    again = train(str(dataset), "flow", str(tmp_path / "split"), resume=True, progress=False)
    assert again["epochs"] == 4 and again["seconds"] == 0.0
    assert torch.equal(load_file(tmp_path / "split" / "model.safetensors")["film.weight"],
                       b["film.weight"])


def test_a_second_trainer_on_a_run_in_progress_is_refused_and_the_run_is_untouched(flow_ckpt, dataset):
    """Two processes resuming one run would interleave their saves; the second is refused
    while the first holds the run (here: this process holds its lock), and not after."""
    from common.io import sole_writer

    before = (Path(flow_ckpt) / "model.safetensors").read_bytes()
    with sole_writer(flow_ckpt, "the study's run"):
        with pytest.raises(UserError, match=rf"--out '{flow_ckpt}': another process \(pid {os.getpid()}\) is writing"):
            train(str(dataset), "flow", str(flow_ckpt), epochs=3, resume=True, progress=False)
    assert (Path(flow_ckpt) / "model.safetensors").read_bytes() == before
    with sole_writer(flow_ckpt, "the study's run"):   # released by the refused call and the holder
        pass


def test_a_run_stopped_mid_epoch_resumes_from_that_batch_exactly(dataset, tmp_path):
    """A session's end stops a long epoch: the mid-epoch checkpoint holds the epoch's batch
    order and position, and the resumed run ends with the straight run's weights."""
    kw = {"model_config": SMALL, "progress": False, "batch_size": 32}
    straight = train(str(dataset), "flow", str(tmp_path / "straight"), epochs=2, **kw)
    per_epoch = straight["steps"] // 2
    assert per_epoch > 3
    first = train(str(dataset), "flow", str(tmp_path / "split"), epochs=2, stop_after_steps=per_epoch + 2, **kw)
    assert first["epochs"] == 1 and first["steps"] == per_epoch + 2
    status = json.loads((tmp_path / "split" / "config.json").read_text())["status"]
    assert status["epochs_done"] == 1 and status["batches_into_epoch"] == 2
    second = train(str(dataset), "flow", str(tmp_path / "split"), resume=True, progress=False)
    assert second["epochs"] == 2 and second["steps"] == straight["steps"]
    assert second["final_loss"] == pytest.approx(straight["final_loss"], rel=1e-6)
    a = load_file(tmp_path / "straight" / "model.safetensors")
    b = load_file(tmp_path / "split" / "model.safetensors")
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert "batches_into_epoch" not in json.loads((tmp_path / "split" / "config.json").read_text())["status"]


def test_training_bad_input_is_one_clear_line(dataset, flow_ckpt, tmp_path, capsys):
    cases = [
        (["--dataset", str(tmp_path / "nope"), "--method", "flow", "--out", str(tmp_path / "o")],
         "no such directory"),
        (["--dataset", str(dataset), "--method", "flow", "--out", str(flow_ckpt)], "--resume"),
        (["--dataset", str(dataset), "--method", "flow", "--out", str(tmp_path / "fresh"),
          "--resume"], "nothing|no train_state"),
        (["--dataset", str(dataset), "--method", "ddpm", "--out", str(flow_ckpt), "--resume"],
         "--method flow"),
        (["--dataset", str(dataset), "--method", "flow", "--out", str(tmp_path / "o"),
          "--epochs", "0"], "--epochs: expected an integer ≥ 1, got 0"),
    ]
    if not torch.cuda.is_available():
        cases.append((["--dataset", str(dataset), "--method", "flow", "--out",
                       str(tmp_path / "o"), "--device", "cuda"], "CUDA"))
    for args, match in cases:
        assert run.main(["train", *args]) == 2, args
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith("error: ")
        assert any(m in err[-1] for m in match.split("|")), err[-1]
    assert not (tmp_path / "o").exists() and not (tmp_path / "fresh").exists()


def test_resume_on_a_dataset_of_another_scenario_is_refused(flow_ckpt, tmp_path):
    other = tmp_path / "three_tags"
    write_reach_dataset(other, episodes=1, tag_ids=[0, 1, 2], wait_s=0.2, move_s=0.2, hold_s=0.1)
    with pytest.raises(UserError, match=r"tags \[0\]"):
        train(str(other), "flow", str(flow_ckpt), resume=True, progress=False)


def test_inference_refuses_bad_states_and_mismatched_scenarios(flow_ckpt):
    p = Policy.load(flow_ckpt, seed=0)
    assert (p.method, p.sampler, p.tag_ids, p.state_dim) == ("flow", "flow:20", [0], 30)
    s = _state()
    for bad_value, where in ((np.nan, 4), (np.inf, 29)):
        bad = s.copy()
        bad[where] = bad_value
        with pytest.raises(UserError, match="NaN or inf"):
            p.predict(bad)
    with pytest.raises(UserError, match="dimension 40"):
        p.predict(_state(tags=(0, 1)))
    with pytest.raises(UserError, match="3 tag"):
        p.check_compatible([0, 1, 2])
    with pytest.raises(UserError, match="order"):
        p.check_compatible([4])
    p.check_compatible([0], task_name="reach")
    with pytest.raises(UserError, match="task"):
        p.check_compatible([0], task_name="tbox")
    for spec, match in (("ddim:20", "flow checkpoint"), ("flow:0", "1..1000"), ("flow:x", "flow:N"),
                        ("supervised", "flow checkpoint"), ("euler:5", "expected")):
        with pytest.raises(UserError, match=match):
            p.sampler = spec
    with pytest.raises(UserError, match="cuda|cpu"):
        Policy.load(flow_ckpt, device="tpu")


@pytest.mark.slow
def test_predictions_are_seeded_and_jit_matches_eager(flow_ckpt):
    s = _state()
    a = Policy.load(flow_ckpt, seed=3).predict(s)
    b = Policy.load(flow_ckpt, seed=3).predict(s)
    c = Policy.load(flow_ckpt, seed=3, jit=False).predict(s)
    assert np.array_equal(a, b)
    assert np.allclose(a, c, atol=1e-4)
    p = Policy.load(flow_ckpt, seed=4)
    batch = p.predict_batch(np.stack([s, s, s]))
    assert batch.shape == (3, 32, 13) and not np.allclose(batch[0], batch[1])   # stochastic
    cmds = p.predict_commands(s)
    assert cmds[features.pose_column("right_hand")].shape == (32, 7)


def test_damaged_or_mismatched_checkpoints_are_refused(flow_ckpt, tmp_path):
    import shutil

    def copy(name):
        d = tmp_path / name
        shutil.copytree(flow_ckpt, d)
        return d

    with pytest.raises(UserError, match="no such directory"):
        Policy.load(tmp_path / "missing")
    d = copy("truncated")
    data = (d / "model.safetensors").read_bytes()
    (d / "model.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(UserError, match="safetensors"):
        Policy.load(d)
    d = copy("nan")
    from safetensors.torch import save_file
    w = load_file(d / "model.safetensors")
    w["film.weight"][0, 0] = float("nan")
    save_file(w, d / "model.safetensors", metadata={"format": "talos-multisupport-policy/1"})
    with pytest.raises(UserError, match="NaN"):
        Policy.load(d)
    d = copy("dims")                       # config says two tags, weights are for one
    cfg = json.loads((d / "config.json").read_text())
    cfg["tag_ids"], cfg["model"]["state_dim"] = [0, 1], 40
    (d / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(UserError, match="do not match"):
        Policy.load(d)
    d = copy("method")
    cfg = json.loads((d / "config.json").read_text())
    cfg["method"] = "diffusion"
    (d / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(UserError, match="method"):
        Policy.load(d)


@pytest.mark.slow
def test_bench_policy_reports_the_issue_keys():
    from policies.bench import bench_policy

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fig = bench_policy(threads=1, runs=3, warmup=1)  # a median of 3 outlasts one stall of a loaded machine
    for k in ("params", "flow20_ms_median", "ddpm100_ms_median", "ddim20_ms_median",
              "supervised_ms_median"):
        assert k in fig
    assert abs(fig["params"] - 666_029) / 666_029 < 0.10
    # ordering that holds on any machine, in CPU time (a loaded machine's stalls add wall
    # time): 100 network evaluations cost more than 20 or 1
    assert fig["ddpm100_cpu_ms_median"] > fig["flow20_cpu_ms_median"] > fig["supervised_cpu_ms_median"], fig


def test_policies_never_import_drake():
    import subprocess
    import sys

    code = ("import sys, pkgutil, importlib, policies\n"
            "for m in pkgutil.walk_packages(policies.__path__, 'policies.'):\n"
            "    importlib.import_module(m.name)\n"
            "print('pydrake' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_training_on_a_subset_of_episodes_records_it_and_resume_keeps_it(tmp_path):
    from policies.dataset import DatasetReader

    data = tmp_path / "three"
    write_reach_dataset(data, episodes=3, wait_s=0.2, move_s=0.3, hold_s=0.2)
    ds = DatasetReader(data)
    lengths = [len(ds.episode(i, columns=["timestamp"])["timestamp"]) for i in range(3)]
    out = tmp_path / "ckpt"
    fig = train(str(data), "flow", str(out), epochs=2, stop_after_epochs=1, model_config=SMALL,
                progress=False, episodes=[0, 2])
    assert fig["frames"] == lengths[0] + lengths[2] and fig["episodes"] == 2
    assert json.loads((out / "config.json").read_text())["episodes"] == [0, 2]
    with pytest.raises(UserError, match="resuming keeps them"):
        train(str(data), "flow", str(out), resume=True, progress=False, episodes=[1])
    again = train(str(data), "flow", str(out), resume=True, progress=False)
    assert again["frames"] == lengths[0] + lengths[2] and again["epochs"] == 2
    for bad in ([], [3], [0, 0], [-1]):
        with pytest.raises(UserError, match=r"expected distinct episode indices .*\(0\.\.2\)"):
            train(str(data), "flow", str(tmp_path / f"bad{len(bad)}"), epochs=1, model_config=SMALL,
                  progress=False, episodes=bad)


def test_fit_figures_measure_the_gap_between_predicted_and_demonstrated_chunks():
    from policies.fit import fit_figures

    rng = np.random.default_rng(0)
    truth = rng.normal(scale=0.05, size=(40, features.HORIZON, features.ACTION_DIM))
    truth[..., 3:6] = truth[..., 9:12] = 0.0      # no turn of the hands
    truth[..., 12] = 1.0                          # contact on throughout
    exact = fit_figures(truth, truth)
    assert all(v == 0.0 for v in exact.values())
    pred = truth.copy()
    pred[..., 0] += 0.01                          # left hand 1 cm off in x, at every step
    pred[..., 9 + 2] = np.radians(10.0)           # right hand turned 10° about z
    pred[..., 12] = 0.75                          # contact command 0.25 short
    fig = fit_figures(pred, truth)
    for t in ("1s", "3s", "6.2s"):
        assert fig[f"left_hand.pos_err_cm_median_{t}"] == pytest.approx(1.0)
        assert fig[f"right_hand.pos_err_cm_median_{t}"] == 0.0
    assert fig["left_hand.rot_err_deg_median_6.2s"] == 0.0
    assert fig["right_hand.rot_err_deg_median_6.2s"] == pytest.approx(10.0, abs=1e-3)
    assert fig["right_hand.contact_abs_err_mean"] == pytest.approx(0.25)


def test_bench_fit_runs_a_checkpoint_over_a_dataset(dataset, flow_ckpt, tmp_path, capsys):
    args = ["bench", "fit", "--policy", str(flow_ckpt), "--dataset", str(dataset), "--every", "0.1", "--json"]
    assert run.main(args) == 0
    fig = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    from policies.dataset import DatasetReader
    ds = DatasetReader(dataset)
    lengths = [ds.episode_meta(i)["length"] for i in range(ds.num_episodes)]
    assert fig["episodes"] == 2 and fig["frames"] == sum(-(-n // 10) for n in lengths)
    assert fig["sampler"] == "flow:20" and fig["every_s"] == 0.1
    assert all(fig[k] >= 0 for k in fig if "_err_" in k)
    assert run.main(args) == 0                    # seeded: the same figures again
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == fig
    assert run.main(["bench", "fit", "--policy", str(flow_ckpt)]) != 0
    assert "--dataset DIR" in capsys.readouterr().err
    other = tmp_path / "tag1"                     # another scenario's tags: refused, named
    write_reach_dataset(other, episodes=1, tag_ids=(1,), wait_s=0.3, move_s=0.5, hold_s=0.2)
    assert run.main(["bench", "fit", "--policy", str(flow_ckpt), "--dataset", str(other)]) != 0
    assert f"dataset '{other}' has [1]" in capsys.readouterr().err


def test_methods_trained_side_by_side_match_one_after_the_other(dataset, tmp_path):
    """The experiment's side-by-side training (one spawned single-thread process per method)
    learns exactly what training the methods one after the other does."""
    from apps.experiment import _train_side_by_side

    kw = {"dataset": str(dataset), "epochs": 1, "model_config": SMALL, "progress": False, "batch_size": 64}
    # a study's job: the totals to train to in turn (here one), a new run
    jobs = [kw | {"method": m, "out": str(tmp_path / "side" / m), "epochs": [1], "resume": False,
                  "diffusion_config": None} for m in ("flow", "supervised")]
    results = _train_side_by_side(jobs)
    assert [r["method"] for r in results] == ["flow", "supervised"]
    for m in ("flow", "supervised"):
        train(**kw, method=m, out=str(tmp_path / "alone" / m), threads=1)
        a = load_file(tmp_path / "side" / m / "model.safetensors")
        b = load_file(tmp_path / "alone" / m / "model.safetensors")
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), m


def test_train_refuses_a_thread_count_below_one(dataset, tmp_path):
    with pytest.raises(UserError, match="--threads 0: expected a positive integer"):
        train(str(dataset), "flow", str(tmp_path / "t"), epochs=1, model_config=SMALL, progress=False, threads=0)
