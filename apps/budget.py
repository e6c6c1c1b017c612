"""`run.py experiment tbox_budget`: the training-budget curve of a study's Flow policy.

Before a study spends its trials, it should know whether its policies are trained enough.
A budget curve trains Flow on the study's own demonstrations for increasing epochs, each
budget resuming the one before (so the curve costs the largest budget's training once), and
evaluates each checkpoint on the same trial seeds. Where success stops improving is the
study's budget (docs/evaluation.md §Training budget).

Stages, each resumable where it stopped (stages.json, as `experiment`'s):
1. collect the study's demonstrations into the study's own dataset folder
   (results/<task>/dataset beside --out: the curve and the study train on the same data);
2. for each budget E: train to E epochs (resuming the previous budget), keep a copy of the
   weights as checkpoints/flow_e<E>, evaluate it into evals/flow_e<E>/ (a rerun skips the
   trials recorded);
3. write summary.json and REPORT.md: per budget, its steps, success in both readings and the
   distance reached.
"""
from __future__ import annotations

import dataclasses as dc
import json
import shutil
import typing
from pathlib import Path

from apps.stages import Stages
from common import trials as T
from common.errors import UserError
from common.io import check_output_dir


@dc.dataclass(frozen=True)
class BudgetCurve:
    """One training-budget curve."""

    task: str  # the task whose study it serves
    study: str  # the study whose demonstrations it trains on (its folder beside --out)
    demonstrations: int  # the study's count
    epochs: tuple  # the budgets, increasing; each resumes the one before
    trials: int  # evaluation trials per budget, the same seeds for each
    method: str = "flow"
    sampler: str = "flow:20"
    batch_size: int = 64
    lr: float = 1e-3
    seed_base: int = 10_000


CURVES = {"tbox_budget": BudgetCurve(task="tbox", study="tbox", demonstrations=68, epochs=(1, 4, 12), trials=20)}
DEMO_SEED = 1  # the studies' demonstrations (apps/experiment.DEMO_SEED)


def budget_experiment(*, study: str, out: str, workers: int = 1, ray: str | None = None,
                      trials: int | None = None, demonstrations: int | None = None,
                      epochs: typing.Sequence[int] | None = None, device: str = "cpu") -> dict:
    """Runs (or resumes) the curve; returns summary.json's content. `trials`,
    `demonstrations` and `epochs` override its scale (tests use small ones)."""
    curve = CURVES[study]
    budgets = tuple(epochs or curve.epochs)
    if list(budgets) != sorted(set(budgets)) or budgets[0] < 1:
        raise UserError(f"budget epochs {list(budgets)}: expected increasing positive integers")
    check_output_dir(out, "--out")
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    stages = Stages(root)
    dataset = root.parent / curve.study / "dataset"
    n_demo = demonstrations or curve.demonstrations
    stages.run("collect", lambda: _collect(curve, dataset, n_demo, workers))
    summaries = {}
    for e in budgets:
        ckpt = root / "checkpoints" / f"{curve.method}_e{e}"
        if not (ckpt / "model.safetensors").is_file():
            stages.run(f"train to {e} epochs", lambda: _train_to(curve, dataset, root, e, device))
            _keep_copy(root / "checkpoints" / curve.method, ckpt)
        summaries[e] = stages.run(f"eval {e} epochs", lambda: _evaluate(curve, ckpt, root, trials, workers, ray))
    (root / T.SUMMARY_FILE).write_text(json.dumps({str(k): v for k, v in summaries.items()}, indent=1) + "\n")
    (root / "REPORT.md").write_text(report(curve, summaries, stages.data, n_demo=n_demo))
    return {f"{e} epochs": s for e, s in summaries.items()}


def _collect(curve: BudgetCurve, dataset: Path, n: int, workers: int) -> dict:
    from apps.collect import collect

    return collect(task=curve.task, episodes=n, out=str(dataset), seed=DEMO_SEED, workers=workers)


def _train_to(curve: BudgetCurve, dataset: Path, root: Path, epochs: int, device: str) -> dict:
    from policies.checkpoint import TRAIN_STATE
    from policies.train import train

    work = root / "checkpoints" / curve.method   # the run every budget resumes
    resume = (work / TRAIN_STATE).is_file()
    return train(dataset=str(dataset), method=curve.method, out=str(work), epochs=epochs, device=device,
                 resume=resume, batch_size=None if resume else curve.batch_size,
                 train_config=None if resume else {"lr": curve.lr})


def _keep_copy(work: Path, ckpt: Path) -> None:
    """The weights and config of a finished budget, without the optimiser state (the next
    budget resumes the working run)."""
    from policies.checkpoint import CONFIG, MODEL

    ckpt.mkdir(parents=True, exist_ok=True)
    for name in (CONFIG, MODEL):
        shutil.copy2(work / name, ckpt / name)


def _evaluate(curve: BudgetCurve, ckpt: Path, root: Path, trials: int | None, workers: int, ray) -> dict:
    from apps.evaluate import evaluate

    return evaluate(task=curve.task, policy=str(ckpt), sampler=curve.sampler, trials=trials or curve.trials,
                    seed_base=curve.seed_base, workers=workers, ray=ray, out=str(root / "evals" / ckpt.name))


def report(curve: BudgetCurve, summaries: dict, stages: dict, *, n_demo: int) -> str:
    """REPORT.md: one row per budget, and where success stops improving."""
    from common.io import read_json_object

    lines = [f"# The {curve.task} training-budget curve", "",
             f"`python run.py experiment {curve.task}_budget`: {curve.method} on the {curve.study} study's "
             f"{n_demo} demonstrations, batch {curve.batch_size}, peak lr {curve.lr:g}, each budget resuming the "
             f"one before; each evaluated on the same seeds ({curve.seed_base}…), {curve.sampler}. Success "
             "carries its 95 % Wilson interval; *final* is the paper's reading (distance < 0.3 at 300 s).", "",
             "| epochs | steps | final loss | success, best so far | success, final | best distance median |",
             "|---|---|---|---|---|---|"]
    for e, s in summaries.items():
        cfg = Path(s["policy"]) / "config.json"
        status = read_json_object(cfg, "checkpoint config").get("status", {}) if cfg.is_file() else {}
        fin = (f"{s['success_rate_final']:.2f} [{s['success_final_ci95'][0]:.2f}, {s['success_final_ci95'][1]:.2f}]"
               if "success_rate_final" in s else "–")
        loss = status.get("last_epoch_loss")
        lines.append(f"| {e} | {status.get('steps', '–')} | {'–' if loss is None else f'{loss:.4f}'} | "
                     f"{s['success_rate']:.2f} [{s['success_ci95'][0]:.2f}, {s['success_ci95'][1]:.2f}] | {fin} | "
                     f"{s.get('overlap_distance_median')} |")
    lines += ["", "## Stages", "", "| stage | wall s |", "|---|---|",
              *[f"| {k} | {v['wall_s']} |" for k, v in stages.items()]]
    return "\n".join(lines) + "\n"
