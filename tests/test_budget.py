"""The training-budget curve (apps/budget.py): each budget resumes the one before, is
kept as its own checkpoint, evaluated on the same seeds, and the curve resumes."""
import json
import shutil
import subprocess
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from apps import budget as B
from common.errors import UserError


@pytest.mark.slow
def test_a_two_budget_curve_resumes_overlaps_training_with_evaluation_and_reports(tmp_path, monkeypatch):
    # two collections into one dataset, and each budget evaluated under two scenarios (the
    # task's own, and its file passed as a variant), as the dishwasher's curve does
    curve = B.BudgetCurve(task="reach", study="reach_small",
                          collections=(B.Collection(1, B.DEMO_SEED), B.Collection(1, 2)),
                          epochs=(1, 2), trials=1, batch_size=64,
                          evaluations=(B.Evaluation(), B.Evaluation("_variant", "diagrams/scenarios/reach.yaml")))
    monkeypatch.setitem(B.CURVES, "small_budget", curve)
    out = tmp_path / "small_budget"
    # 2 workers: budget 2 trains in its own process while budget 1 is evaluated on the other
    s = B.budget_experiment(study="small_budget", out=str(out), workers=2)
    assert set(s) == {"1 epochs", "2 epochs", "1 epochs variant", "2 epochs variant"}
    assert all(v["trials"] == 1 for v in s.values())
    assert "scenario" in s["2 epochs variant"] and "scenario" not in s["2 epochs"]
    assert (out / "evals" / "flow_e2_variant" / "trials.jsonl").is_file()
    assert (out / ".gitignore").read_text() == B.GITIGNORE.format(method="flow")
    c1 = json.loads((out / "checkpoints" / "flow_e1" / "config.json").read_text())["status"]
    c2 = json.loads((out / "checkpoints" / "flow_e2" / "config.json").read_text())["status"]
    assert (c1["epochs_done"], c2["epochs_done"]) == (1, 2) and c2["steps"] == 2 * c1["steps"]  # resumed
    info = json.loads((tmp_path / "reach_small" / "dataset" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 2   # both collections, in the study's dataset
    text = (out / "REPORT.md").read_text()
    assert text.count("| 1 | ") == 2 and text.count("| 2 | ") == 2 and "diagrams/scenarios/reach.yaml" in text
    stages = json.loads((out / "stages.json").read_text())
    assert stages["train to 2 epochs"]["done"] and stages["train to 2 epochs"]["wall_s"] > 0
    # the budget trained ahead is the one trained after its predecessor, weight for weight
    dataset = tmp_path / "reach_small" / "dataset"
    for e in (1, 2):
        B._train_to(curve, dataset, tmp_path / "sequential", e, "cpu")
    seq, ahead = (load_file(d / "model.safetensors") for d in (tmp_path / "sequential" / "checkpoints" / "flow",
                                                               out / "checkpoints" / "flow_e2"))
    assert seq.keys() == ahead.keys() and all(torch.equal(seq[k], ahead[k]) for k in seq)
    again = B.budget_experiment(study="small_budget", out=str(out), workers=2)   # all done: nothing reruns
    drop = lambda d: {k: {f: v for f, v in x.items() if f != "wall_s"} for k, x in d.items()}  # noqa: E731
    assert drop(again) == drop(s) and json.loads((out / "stages.json").read_text()) == stages
    # a fresh clone has the kept budgets but not the working run (git ignores it): budget 2
    # resumes budget 1's kept optimiser state, and comes out weight for weight as before
    shutil.rmtree(out / "checkpoints" / "flow")
    B._train_to(curve, dataset, out, 2, "cpu")
    again = load_file(out / "checkpoints" / "flow" / "model.safetensors")
    assert all(torch.equal(again[k], ahead[k]) for k in ahead)
    # a budget kept without it cannot be resumed, and the error names it
    shutil.rmtree(out / "checkpoints" / "flow")
    (out / "checkpoints" / "flow_e1" / "train_state.safetensors").unlink()
    with pytest.raises(UserError, match="flow_e1.*train_state.safetensors"):
        B._train_to(curve, dataset, out, 2, "cpu")
    # and the curve says so before it spends its collection
    shutil.rmtree(out / "checkpoints" / "flow_e2")
    shutil.rmtree(dataset)
    with pytest.raises(UserError, match="flow_e1.*train_state.safetensors"):
        B.budget_experiment(study="small_budget", out=str(out), workers=1)
    assert not dataset.exists()


def test_a_push_curve_reports_the_distance_over_time_of_each_budget(tmp_path):
    """The T-box curve's figure (the REPORT links it): one line per budget, from the records
    of each budget's evaluation."""
    curve = B.BudgetCurve(task="tbox", study="tbox_small", collections=(B.Collection(1, B.DEMO_SEED),),
                          epochs=(1, 4), trials=2, batch_size=64)
    for e in curve.epochs:
        log = tmp_path / "evals" / f"flow_e{e}" / "trials.jsonl"
        log.parent.mkdir(parents=True)
        log.write_text("".join(json.dumps({"seed": k, "success": True, "success_time_s": 10.0 * e,
                                           "overlap_best_trace": [0.7, 0.4, 0.2], "overlap_trace": [0.7, 0.4, 0.25]}) + "\n"
                               for k in range(2)))
    assert B._plots(curve, tmp_path, curve.epochs) == ["tbox_budget.png"]
    assert (tmp_path / "tbox_budget.png").stat().st_size > 10_000


def test_a_curve_keeps_its_budgets_optimiser_state_in_git_under_any_out(tmp_path):
    """The repository ignores checkpoints' optimiser state under results/; a curve's own
    .gitignore keeps each budget's and ignores its working run, whatever its folder is named
    (a rerun in a new --out such as results/dishwasher_budget_2 must not lose them)."""
    shutil.copy(Path(__file__).parents[1] / ".gitignore", tmp_path / ".gitignore")
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    curve = B.CURVES["dishwasher_budget"]
    files = {"checkpoints/flow_e6/train_state.safetensors": False, "checkpoints/flow_e6/model.safetensors": False,
             "checkpoints/flow_e12/train_state.safetensors": False, "checkpoints/flow/model.safetensors": True,
             "checkpoints/flow/train_state.safetensors": True, "evals/flow_e6/trials.jsonl": False}
    for out in ("dishwasher_budget", "dishwasher_budget_2", "dw_again"):
        root = tmp_path / "results" / out
        root.mkdir(parents=True)
        B.write_gitignore(curve, root)
        for f in files:
            (root / f).parent.mkdir(parents=True, exist_ok=True)
            (root / f).write_bytes(b"x")
    ignored = subprocess.run(["git", "-C", str(tmp_path), "status", "--porcelain", "--ignored", "-uall"],
                             check=True, capture_output=True, text=True).stdout
    for out in ("dishwasher_budget", "dishwasher_budget_2", "dw_again"):
        for f, want in files.items():
            assert (f"!! results/{out}/{f}" in ignored) == want, (out, f, ignored)
    # a study's own checkpoints keep the repository's rule: their optimiser state is ignored
    study = tmp_path / "results" / "tbox" / "checkpoints" / "flow"
    study.mkdir(parents=True)
    (study / "train_state.safetensors").write_bytes(b"x")
    check = subprocess.run(["git", "-C", str(tmp_path), "check-ignore", "-q",
                            "results/tbox/checkpoints/flow/train_state.safetensors"])
    assert check.returncode == 0
