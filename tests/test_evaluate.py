"""`run.py eval`: seeded trials of a real (tiny) trained policy in the closed loop, recorded,
resumed, refused when mixed, and run on a local Ray cluster."""
import json
import os

import numpy as np
import pytest

from apps.evaluate import arm_label, evaluate
from common.errors import UserError
from common.trials import TrialLog
from policies.dataset import DatasetWriter
from policies.synthetic import reach_episode

SMALL = {"down_dims": (8, 16, 16), "time_embed_dim": 16, "n_groups": 4}
pytestmark = [pytest.mark.slow,
              pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::torch.jit.TracerWarning")]


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory, one_thread):
    """A one-epoch flow policy on two synthetic reach episodes: real weights, real sampling."""
    from policies.train import train

    root = tmp_path_factory.mktemp("eval")
    rng = np.random.default_rng(0)
    w = DatasetWriter(root / "data", task_name="reach", tag_ids=[0])
    for i, mode in enumerate((1, -1)):
        w.add_episode(reach_episode(rng, mode=mode, wait_s=0.3, move_s=0.5, hold_s=0.2),
                      scenario_yaml=f"random_seed: {i}\n", seed=i)
    train(str(root / "data"), "flow", str(root / "flow"), epochs=1, model_config=SMALL, progress=False)
    return str(root / "flow")


@pytest.fixture(scope="module")
def first_run(tiny_policy, tmp_path_factory):
    """Trials 7 and 8 of a fresh evaluation: what the rerun test extends and the
    reproducibility test repeats (one run of the closed loop serves both)."""
    out = tmp_path_factory.mktemp("eval_first") / "eval"
    s = evaluate(task="reach", policy=tiny_policy, trials=2, seed_base=7, out=str(out), max_duration=1.0)
    return out, s, TrialLog(out / "trials.jsonl").records()


def test_trials_are_recorded_summarised_and_a_rerun_runs_only_the_missing(tiny_policy, first_run):
    out, s, recs = first_run
    assert s["trials"] == 2 and s["errors"] == 0 and s["sampler"] == "flow:20"
    for key in ("success_rate", "placement_error_cm_median", "placement_error_cm_q1",
                "placement_error_cm_q3", "inference_ms_median", "wall_s"):
        assert key in s
    assert [r["seed"] for r in recs] == [7, 8]
    for r in recs:
        assert r["error"] is None and r["sim_time_s"] == pytest.approx(1.0)
        assert r["inferences"] == 1 and r["ended_by"] == "horizon" and r["fell"] is False
    assert json.loads((out / "summary.json").read_text())["trials"] == 2
    assert (out / "reach.png").read_bytes()[:4] == b"\x89PNG"

    again = evaluate(task="reach", policy=tiny_policy, trials=3, seed_base=7, out=str(out), max_duration=1.0)
    after = TrialLog(out / "trials.jsonl").records()
    assert [r["seed"] for r in after] == [7, 8, 9] and after[:2] == recs  # 7 and 8 were not rerun
    assert again["trials"] == 3
    assert again["wall_s"] >= s["wall_s"] + after[2]["wall_s"] - 0.2   # the commands' times summed
    nothing_left = evaluate(task="reach", policy=tiny_policy, trials=3, seed_base=7, out=str(out), max_duration=1.0)
    assert again["wall_s"] <= nothing_left["wall_s"] <= again["wall_s"] + 5.0   # kept, not reset

    with pytest.raises(UserError, match="another evaluation.*sampler"):
        evaluate(task="reach", policy=tiny_policy, sampler="flow:5", trials=2, seed_base=7,
                 out=str(out), max_duration=1.0)


def test_a_trial_is_reproducible_from_its_seed(tiny_policy, first_run, tmp_path):
    """Seed 7 run again in another evaluation gives the first run's trial 7 exactly (all but
    the wall-clock figures)."""
    _, first, recs = first_run
    again = evaluate(task="reach", policy=tiny_policy, trials=1, seed_base=7, out=str(tmp_path / "b"), max_duration=1.0)
    ra, rb = recs[0], TrialLog(tmp_path / "b" / "trials.jsonl").records()[0]
    assert ra["seed"] == rb["seed"] == 7
    assert ra["placement_error_m"] == rb["placement_error_m"]
    clock = {"wall_s", "inference_ms_median"}
    assert {k: v for k, v in ra.items() if k not in clock} == {k: v for k, v in rb.items() if k not in clock}
    assert again["sampler"] == first["sampler"] and again["errors"] == 0


def test_sim_auto_mode_is_the_eval_trial_of_its_seed(tiny_policy, first_run):
    """`sim --mode auto --seed S` runs trial S as eval ran it: the same scene, the policy's
    noise from the seed's stream and the paper's latency (a sim that drew the noise from
    the checkpoint's own seed and took the measured compute time parted from it at the
    first inference)."""
    from apps.sim import run_sim

    _, _, recs = first_run
    trial = recs[0]
    figures = run_sim(task="reach", mode="auto", policy=tiny_policy, seed=trial["seed"],
                      duration=trial["sim_time_s"], meshcat=None, live=False)
    keys = ("placement_error_m", "along_platforms", "across_platforms_m", "platform", "latency_s")
    assert {k: figures[k] for k in keys} == {k: trial[k] for k in keys}


def test_a_latency_ablation_is_its_own_evaluation(tiny_policy, first_run, tmp_path):
    """eval --latency-ms: recorded in every trial and in the directory's identity (never
    mixed with the paper's latency), refused beyond the inference period before any trial."""
    out, _, recs = first_run
    with pytest.raises(UserError, match="another evaluation.*latency_s"):
        evaluate(task="reach", policy=tiny_policy, trials=2, seed_base=7, out=str(out),
                 max_duration=1.0, latency_s=0.2)
    with pytest.raises(UserError, match="--latency-ms.*inference period.*4000"):
        evaluate(task="reach", policy=tiny_policy, trials=1, out=str(tmp_path / "late"), latency_s=4.0)
    assert not (tmp_path / "late").exists()
    s = evaluate(task="reach", policy=tiny_policy, trials=1, seed_base=7, out=str(tmp_path / "lat"),
                 max_duration=1.0, latency_s=0.2)
    rec = TrialLog(tmp_path / "lat" / "trials.jsonl").records()[0]
    assert rec["latency_s"] == 0.2 and recs[0]["latency_s"] == 0.035 and s["latency_s"] == 0.2
    assert rec["placement_error_m"] != recs[0]["placement_error_m"]   # the trajectory came later
    assert arm_label(s) == f"{s['sampler']}/in at 200 ms"    # its plot names the latency
    assert arm_label(json.loads((out / "summary.json").read_text())) == f"{s['sampler']}/in"


def test_the_ray_path_on_a_local_cluster(tiny_policy, tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        s = evaluate(task="reach", policy=tiny_policy, trials=2, seed_base=3, out=str(tmp_path),
                     ray="auto", max_duration=0.6)
    finally:
        ray.shutdown()
    assert s["trials"] == 2 and s["errors"] == 0
    assert sorted(r["seed"] for r in TrialLog(tmp_path / "trials.jsonl").records()) == [3, 4]


def test_the_shipped_reach_policy_loads_and_is_the_default_of_auto_mode():
    from apps.modes import shipped_policy
    from apps.sim import run_sim
    from policies.inference import Policy

    path = shipped_policy("reach", "auto")
    policy = Policy.load(path)
    assert policy.method == "flow" and policy.tag_ids == [0] and policy.sampler == "flow:20"
    figures = run_sim(task="reach", mode="auto", duration=0.6, seed=500, meshcat=None)
    assert figures["policy"] == path and figures["sampler"] == "flow:20"   # no --policy: the shipped one
    assert figures["inferences"] == 1 and figures["fell"] is False  # the first inference at 0.5 s


def test_the_ubox_runs_the_tbox_policy_by_default():
    """The U-box is the T-box policy's out-of-distribution test (paper §IV-C): its default
    policy is the T-box's shipped one, and a task without one is told so."""
    from apps.modes import SHIPPED_POLICIES, shipped_policy
    from diagrams.tasks import get_task

    assert get_task("ubox").policy_of == "tbox" and get_task("tbox").policy_of is None
    expected = os.path.join(SHIPPED_POLICIES, "tbox_flow")
    if os.path.isfile(os.path.join(expected, "config.json")):
        assert shipped_policy("ubox", "auto") == expected
    else:
        with pytest.raises(UserError, match="tbox_flow"):
            shipped_policy("ubox", "auto")


def test_a_scenario_variant_is_its_own_evaluation(tiny_policy, first_run, tmp_path):
    """eval --scenario: a variant of the task's file runs the same seeded trial (this one
    differs only by a comment), is recorded with its digest, and never shares a directory
    with the task's own evaluation; another task's scenario is refused before anything runs."""
    import pathlib

    out, _, recs = first_run
    scenarios = pathlib.Path(__file__).resolve().parents[1] / "diagrams" / "scenarios"
    variant = tmp_path / "reach_variant.yaml"
    variant.write_text((scenarios / "reach.yaml").read_text() + "\n# a variant\n")
    with pytest.raises(UserError, match="another evaluation.*scenario_sha256"):
        evaluate(task="reach", policy=tiny_policy, trials=2, seed_base=7, out=str(out),
                 max_duration=1.0, scenario=str(variant))
    with pytest.raises(UserError, match="is a 'dishwasher' scenario"):
        evaluate(task="reach", policy=tiny_policy, trials=1, out=str(tmp_path / "dw"),
                 scenario=str(scenarios / "dishwasher.yaml"))
    assert not (tmp_path / "dw").exists()
    s = evaluate(task="reach", policy=tiny_policy, trials=1, seed_base=7, out=str(tmp_path / "v"),
                 max_duration=1.0, scenario=str(variant))
    meta = json.loads((tmp_path / "v" / "eval.json").read_text())
    assert meta["scenario"] == str(variant) and len(meta["scenario_sha256"]) == 64
    assert s["scenario_sha256"] == meta["scenario_sha256"]
    (rec,) = TrialLog(tmp_path / "v" / "trials.jsonl").records()
    strip = lambda r: {k: v for k, v in r.items() if k not in ("wall_s", "inference_ms_median")}  # noqa: E731
    assert strip(rec) == strip(recs[0])
