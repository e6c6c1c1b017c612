"""`run.py experiment reach|tbox|ubox`: one of the paper's simulated studies (apps/studies.py),
run end to end and resumable.

Stages, each resumable where it stopped (docs/evaluation.md):
1. collect the paper's number of scripted demonstrations (86 reach, 68 T-box) into
   DIR/dataset (a rerun records only the missing episodes);
2. train flow, DDPM (which serves DDPM-100 and DDIM-20) and supervised with the same network
   and the same budget into DIR/checkpoints/<method> (a rerun resumes the checkpoint), side
   by side in single-thread processes with --workers > 1;
3. evaluate each sampler, reach in and out of distribution, into DIR/evals/<name>/ (a rerun
   skips the trials recorded);
4. write DIR/summary.json, DIR/trials.jsonl (every trial, labelled), the plots and
   DIR/REPORT.md beside the paper's figures.
DIR/dataset and DIR/checkpoints are large and rebuilt by a rerun; the trial records, the
summaries and the report are what a study commits (under results/<task>/).
"""
from __future__ import annotations

import dataclasses as dc
import json
import os
import sys
from pathlib import Path

from apps.stages import Stages
from apps.studies import DEMO_SEED, EVAL_SEED_BASE, NOTES_FILE, STUDIES, Arm, Budget, Study, eval_name
from apps.study_report import plots, report
from common.errors import UserError
from common.io import check_output_dir
from common import trials as T


def experiment(*, study: str, out: str, workers: int = 1, ray: str | None = None,
               epochs: int | None = None, trials: int | None = None, device: str = "cpu",
               demonstrations: int | None = None, tau_min: float | None = None,
               ddpm_prediction: str | None = None, batch_size: int | None = None,
               lr: float | None = None, checkpoints: str | None = None) -> dict:
    """Runs (or resumes) the whole study; returns summary.json's content. `epochs`,
    `batch_size` and `lr` override the study's training budget, `trials` and
    `demonstrations` its scale (tests use small ones). `checkpoints`: where a study that
    evaluates another's checkpoints finds them (default: the other study's folder beside
    `out`, e.g. results/tbox/checkpoints for `--out results/ubox`)."""
    from apps.budget import CURVES, budget_experiment

    if study in CURVES:   # a training-budget curve (apps/budget.py)
        return budget_experiment(study=study, out=out, workers=workers, ray=ray, trials=trials,
                                 demonstrations=demonstrations, epochs=None if epochs is None else (epochs,),
                                 device=device)
    if study not in STUDIES:
        raise UserError(f"experiment {study!r}: expected one of {', '.join(tuple(STUDIES) + tuple(CURVES))}")
    spec = STUDIES[study]
    check_output_dir(out, "--out")
    root = Path(out)
    ckroot = _others_checkpoints(spec, root, checkpoints) if spec.checkpoints_of else root / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    stages = Stages(root)
    n_demo = 0 if spec.checkpoints_of else demonstrations or spec.demonstrations
    n_trials = trials or spec.trials
    budget = dc.replace(spec.budget, **{k: v for k, v in
                                        (("epochs", epochs), ("batch_size", batch_size), ("lr", lr)) if v is not None})
    if not spec.checkpoints_of:
        _collect_and_train(spec, root, stages, ckroot, n_demo=n_demo, budget=budget, workers=workers,
                           device=device, ddpm_prediction=ddpm_prediction)
    rounds = eval_rounds(n_trials, spec.eval_round)
    for k in rounds:
        summaries = {}
        for arm in spec.arms:
            for dist in spec.distributions:
                summaries[arm.key(dist)] = stages.run(eval_stage(arm, dist, k, rounds), lambda: _evaluate(
                    spec, root, ckroot, arm, dist, trials=k, workers=workers, ray=ray, tau_min=tau_min))
        _write_results(spec, root, summaries, stages.data, round_trials=k, n_demo=n_demo, n_trials=n_trials,
                       budget=budget,
                       # relative to the report's folder: the report names no machine's paths
                       checkpoints=None if ckroot == root / "checkpoints" else os.path.relpath(ckroot, root))
    return summaries


def _collect_and_train(spec: Study, root: Path, stages: Stages, ckroot: Path, *, n_demo: int, budget: Budget,
                       workers: int, device: str, ddpm_prediction: str | None) -> None:
    """Stages 1 and 2: the demonstrations (unless every method is trained) and each method."""
    from apps.collect import collect
    from policies.checkpoint import TRAIN_STATE

    dataset = str(root / "dataset")
    methods = list(dict.fromkeys(a.method for a in spec.arms))  # ARMS order: flow (the paper's) first
    if not all(_trained(ckroot / m, budget) for m in methods):
        stages.run("collect", lambda: collect(task=spec.task, episodes=n_demo, out=dataset,
                                              seed=DEMO_SEED, workers=workers))
    jobs = []
    for method in methods:
        ckpt = ckroot / method
        if _trained(ckpt, budget):  # a committed checkpoint has no optimiser state to resume
            continue
        if _drop_unresumable(ckpt):
            print(f"experiment: {ckpt} held a partly trained checkpoint without its optimiser "
                  "state; training it again from the start", file=sys.stderr)
        resume = (ckpt / TRAIN_STATE).is_file()
        diffusion = {"prediction": ddpm_prediction} if ddpm_prediction and not resume else None
        jobs.append(dict(dataset=dataset, method=method, out=str(ckpt), epochs=budget.stages(_epochs_done(ckpt)),
                         batch_size=budget.batch_size, train_config={"lr": budget.lr}, device=device,
                         resume=resume, diffusion_config=diffusion))
    if workers > 1 and len(jobs) > 1 and device == "cpu":
        stages.run("train " + ", ".join(j["method"] for j in jobs) + " (side by side)",
                   lambda: _train_side_by_side(jobs))
    else:
        for job in jobs:
            stages.run(f"train {job['method']}", lambda: _train_job(job))


def _epochs_done(ckpt: Path) -> int:
    """Whole epochs a (working) checkpoint has trained, 0 where there is none."""
    from common.io import read_json_object
    from policies.checkpoint import CONFIG

    cfg = ckpt / CONFIG
    return int(read_json_object(cfg, "checkpoint config").get("status", {}).get("epochs_done", 0)) if cfg.is_file() else 0


def _train_job(job: dict) -> dict:
    """Trains one method to each of `job["epochs"]` in turn (the budget's restarts, then its
    epochs), each total resuming the run before it."""
    from policies.train import train

    out = {}
    for k, total in enumerate(job["epochs"]):
        first = k == 0
        resume = job["resume"] or not first
        out = train(**job | {"epochs": total, "resume": resume,
                             "diffusion_config": None if resume else job["diffusion_config"]})
    return out


def _train_side_by_side(jobs: list[dict]) -> list[dict]:
    """Every method at once, one single-thread process each (more processes than cores
    included): on the 2-core machine one thread trains faster than two, so side by side they
    finish sooner than one after the other (docs/performance.md §Training). Each saves
    its checkpoint as it goes, so a stopped study resumes every one of them."""
    import multiprocessing as mp

    jobs = [j | {"threads": 1, "progress_position": i} for i, j in enumerate(jobs)]
    with mp.get_context("spawn").Pool(len(jobs)) as pool:
        return pool.map(_train_job, jobs)


def _drop_unresumable(ckpt: Path) -> bool:
    """Removes weights saved part-way through training whose optimiser state is not there
    (committed mid-epoch, then cloned afresh: they cannot be resumed exactly); True if so."""
    from policies.checkpoint import CONFIG, MODEL, TRAIN_STATE

    if (ckpt / TRAIN_STATE).is_file() or not (ckpt / MODEL).is_file() or _finished(ckpt):
        return False  # resumable, absent, or finished (a larger budget needs its state: train says so)
    for name in (MODEL, CONFIG):
        (ckpt / name).unlink(missing_ok=True)
    return True


def _others_checkpoints(spec: Study, root: Path, checkpoints: str | None) -> Path:
    """The trained checkpoints of study `spec.checkpoints_of` that `spec` evaluates."""
    from policies.checkpoint import MODEL

    ckroot = Path(checkpoints) if checkpoints else root.parent / spec.checkpoints_of / "checkpoints"
    missing = [m for m in dict.fromkeys(a.method for a in spec.arms) if not _finished(ckroot / m)]
    if missing:
        raise UserError(f"experiment {spec.task} evaluates the {spec.checkpoints_of} study's checkpoints: "
                        f"expected {', '.join(f'{m}/{MODEL}' for m in missing)} under {ckroot}, trained to "
                        f"their epochs (run `experiment {spec.checkpoints_of}` first, or pass --checkpoints DIR)")
    return ckroot


def _finished(ckpt: Path) -> bool:
    """Whether `ckpt` holds weights trained to the epochs it was started with."""
    from common.io import read_json_object
    from policies.checkpoint import CONFIG, MODEL

    if not ((ckpt / CONFIG).is_file() and (ckpt / MODEL).is_file()):
        return False
    status = read_json_object(ckpt / CONFIG, "checkpoint config").get("status", {})
    return status.get("epochs_done", 0) >= status.get("epochs_target", 1) and "batches_into_epoch" not in status


def _evaluate(spec: Study, root: Path, ckroot: Path, arm: Arm, dist: str, **kw) -> dict:
    from apps.evaluate import evaluate

    return evaluate(task=spec.task, policy=str(ckroot / arm.method), sampler=arm.sampler, mode=arm.mode,
                    distribution=dist, seed_base=EVAL_SEED_BASE[dist], out=str(root / "evals" / eval_name(arm, dist)),
                    **kw)


def eval_stage(arm: Arm, distribution: str, k: int, rounds: list[int]) -> str:
    """The stage of one arm's round: `eval <name>` for the first round (or the only one), then
    `eval <name> to <k>`, so that each round's time is a stage of its own (a stage done keeps
    its time: one name for every round would count the first round's alone)."""
    name = f"eval {eval_name(arm, distribution)}"
    return name if k == rounds[0] else f"{name} to {k}"


def eval_rounds(n_trials: int, per_round: int | None) -> list[int]:
    """The trial counts each round evaluates every arm to: all at once, or `per_round` more
    per arm each round, so that a study stopped part-way has every arm at about the same
    count (and a report of them)."""
    if not per_round or per_round >= n_trials:
        return [n_trials]
    return list(range(per_round, n_trials, per_round)) + [n_trials]


def round_records(spec: Study, root: Path, round_trials: int) -> list[dict]:
    """Every arm's records of the round's seeds (the first `round_trials` of its distribution,
    the seeds its summary counts), each seed's latest record (a retried trial's, not its
    error), labelled with the arm: every arm compared on the same seeds, even while a later
    round has recorded some trials beyond them."""
    labelled = []
    for arm in spec.arms:
        for dist in spec.distributions:
            log = T.TrialLog(root / "evals" / eval_name(arm, dist) / T.TRIALS_FILE)
            base = EVAL_SEED_BASE[dist]
            labelled += [r | {"arm": arm.name, "sampler": arm.sampler, "mode": arm.mode, "distribution": dist}
                         for r in log.of_seeds(range(base, base + round_trials))]
    return labelled


def _write_results(spec: Study, root: Path, summaries: dict, stages: dict, *, round_trials: int,
                   **report_args) -> None:
    """summary.json, trials.jsonl (the round's trials, labelled), the plots and REPORT.md."""
    labelled = round_records(spec, root, round_trials)
    (root / T.SUMMARY_FILE).write_text(json.dumps(summaries, indent=1) + "\n")
    with open(root / T.TRIALS_FILE, "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in labelled)
    plots(spec, root, labelled)
    (root / "REPORT.md").write_text(report(spec, summaries, stages, notes=(root / NOTES_FILE).is_file(),
                                           records=labelled, **report_args))


def _trained(ckpt: Path, budget: Budget) -> bool:
    """Whether `ckpt` holds weights trained to the budget's epochs (its config's status), so
    that a study resumed from its committed weights (results/<task>/checkpoints, without the
    optimiser state) evaluates them instead of training again."""
    from common.io import read_json_object
    from policies.checkpoint import CONFIG, MODEL

    if not ((ckpt / CONFIG).is_file() and (ckpt / MODEL).is_file()):
        return False
    status = read_json_object(ckpt / CONFIG, "checkpoint config").get("status", {})
    return status.get("epochs_done", 0) >= budget.epochs
