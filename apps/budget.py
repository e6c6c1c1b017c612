"""`run.py experiment <study>_budget`: the training-budget curve of a study's Flow policy.

Before a study spends its trials, it should know whether its policies are trained enough.
A budget curve trains Flow on the study's own demonstrations for increasing epochs, each
budget resuming the one before (so the curve costs the largest budget's training once), and
evaluates each checkpoint on the same trial seeds. Where success stops improving is the
study's budget (docs/evaluation.md §Training budget).

Stages, each resumable where it stopped (stages.json, as `experiment`'s):
1. collect the study's demonstrations into the study's own dataset folder
   (results/<task>/<dataset> beside --out: the curve and the study train on the same data),
   one collection per seed and scenario (the dishwasher's plain and recovery episodes);
2. for each budget E: train to E epochs (resuming the previous budget), keep a copy of the
   weights as checkpoints/flow_e<E>, evaluate it into evals/flow_e<E><suffix>/ under each of
   the curve's scenarios (a rerun skips the trials recorded);
3. write summary.json and REPORT.md: per budget and scenario, its steps, success (and the
   task's other readings) and the figures the task's trials summarise.
"""
from __future__ import annotations

import dataclasses as dc
import json
import multiprocessing as mp
import shutil
import time
import typing
from pathlib import Path

from apps.stages import Stages
from apps.studies import DEMO_SEED
from common import trials as T
from common.errors import UserError
from common.io import check_output_dir



@dc.dataclass(frozen=True)
class Collection:
    """One `collect` run of a curve's demonstrations."""

    episodes: int  # how many
    seed: int  # collect --seed: the episodes' draws
    scenario: str | None = None  # a variant of the task's scenario (None: the task's own)


@dc.dataclass(frozen=True)
class Evaluation:
    """The scenario each budget is evaluated under."""

    suffix: str = ""  # of the evaluation folder: evals/<method>_e<E><suffix>
    scenario: str | None = None  # a variant of the task's scenario (None: the task's own)


@dc.dataclass(frozen=True)
class BudgetCurve:
    """One training-budget curve."""

    task: str  # the task whose study it serves
    study: str  # the study whose demonstrations it trains on (its folder beside --out)
    collections: tuple  # of Collection: the study's demonstrations, into one dataset
    epochs: tuple  # the budgets, increasing; each resumes the one before
    trials: int  # evaluation trials per budget and scenario, the same seeds for each
    dataset: str = "dataset"  # the dataset's folder in the study's
    evaluations: tuple = (Evaluation(),)  # the scenarios every budget is evaluated under
    successful_only: bool = False  # train on the demonstrations that succeeded (train --successful-only)
    method: str = "flow"
    sampler: str = "flow:20"
    batch_size: int = 64
    lr: float = 1e-3
    seed_base: int = 10_000

    @property
    def demonstrations(self) -> int:
        return sum(c.episodes for c in self.collections)


CURVES = {
    "tbox_budget": BudgetCurve(task="tbox", study="tbox", collections=(Collection(68, DEMO_SEED),),
                               epochs=(1, 4, 12), trials=20),
    # the dishwasher's demonstrations that press each drawer home, with recoveries from a pull
    # (results/dishwasher/REPORT.md), each budget evaluated undisturbed and disturbed
    "dishwasher_budget": BudgetCurve(
        task="dishwasher", study="dishwasher", dataset="dataset_press",
        collections=(Collection(37, DEMO_SEED),
                     Collection(30, 100, "diagrams/scenarios/dishwasher_recovery.yaml")),
        epochs=(3, 6, 12), trials=20, successful_only=True, seed_base=30_000,
        evaluations=(Evaluation(), Evaluation("_disturbance", "diagrams/scenarios/dishwasher_disturbance.yaml"))),
}


def budget_experiment(*, study: str, out: str, workers: int = 1, ray: str | None = None,
                      trials: int | None = None, demonstrations: int | None = None,
                      epochs: typing.Sequence[int] | None = None, device: str = "cpu") -> dict:
    """Runs (or resumes) the curve; returns summary.json's content. `trials`,
    `demonstrations` (at most that many episodes per collection) and `epochs` override its
    scale (tests use small ones)."""
    curve = CURVES[study]
    budgets = tuple(epochs or curve.epochs)
    if list(budgets) != sorted(set(budgets)) or budgets[0] < 1:
        raise UserError(f"budget epochs {list(budgets)}: expected increasing positive integers")
    check_output_dir(out, "--out")
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    write_gitignore(curve, root)
    stages = Stages(root)
    dataset = root.parent / curve.study / curve.dataset
    runs = [dc.replace(c, episodes=min(c.episodes, demonstrations or c.episodes)) for c in curve.collections]
    missing = [e for e in budgets if not (_budget_checkpoint(curve, root, e) / "model.safetensors").is_file()]
    if missing:   # a budget that cannot resume says so before the collection, not after it
        _restore_working_run(curve, root, missing[0], root / "checkpoints" / curve.method)
    for k, c in enumerate(runs):
        stages.run("collect" if k == 0 else f"collect {k + 1}", lambda c=c: _collect(curve, dataset, c, workers))
    summaries = {}
    ahead = None   # the next budget's training, running while this one is evaluated
    for i, e in enumerate(budgets):
        ckpt = _budget_checkpoint(curve, root, e)
        if ahead is not None:
            ahead.join(stages)
        elif not (ckpt / "model.safetensors").is_file():
            stages.run(f"train to {e} epochs", lambda: _train_to(curve, dataset, root, e, device))
        if not (ckpt / "model.safetensors").is_file():
            _keep_copy(root / "checkpoints" / curve.method, ckpt)
        nxt = budgets[i + 1] if i + 1 < len(budgets) else None
        overlap = workers > 1 and device == "cpu" and ray is None and nxt is not None
        ahead = _TrainingAhead.start(curve, dataset, root, nxt, stages) if overlap else None
        eval_workers = workers - 1 if ahead is not None else workers
        try:
            for ev in curve.evaluations:
                summaries[_key(e, ev)] = stages.run(
                    f"eval {e} epochs{ev.suffix.replace('_', ' ')}",
                    lambda ev=ev: _evaluate(curve, ckpt, ev, root, trials, eval_workers, ray))
        except BaseException:
            if ahead is not None:
                ahead.stop(stages)
            raise
    (root / T.SUMMARY_FILE).write_text(json.dumps(summaries, indent=1) + "\n")
    plots = _plots(curve, root, budgets)
    (root / "REPORT.md").write_text(report(curve, summaries, stages.data, n_demo=sum(c.episodes for c in runs),
                                           root=root, plots=plots))
    return summaries


def _plots(curve: BudgetCurve, root: Path, budgets: typing.Sequence[int]) -> list[str]:
    """The task's figure (e.g. the T-box's distance over time), one line per budget, per
    evaluation: the files written, relative to `root`."""
    from diagrams.tasks import get_task

    plot = get_task(curve.task).plot
    if plot is None:
        return []
    names = []
    for ev in curve.evaluations:
        evals = {f"{e} epochs": T.TrialLog(root / "evals" / f"{curve.method}_e{e}{ev.suffix}" / T.TRIALS_FILE).records()
                 for e in budgets}
        name = f"{curve.task}_budget{ev.suffix}.png"
        plot(evals, root / name)
        names.append(name)
    return names


def _key(epochs: int, ev: Evaluation) -> str:
    """A budget's evaluation as summary.json names it: "4 epochs", "9 epochs disturbance"."""
    return f"{epochs} epochs{ev.suffix.replace('_', ' ')}"


def _collect(curve: BudgetCurve, dataset: Path, c: Collection, workers: int) -> dict:
    from apps.collect import collect

    return collect(task=curve.task, episodes=c.episodes, out=str(dataset), seed=c.seed, workers=workers,
                   scenario_file=c.scenario)


def _train_to(curve: BudgetCurve, dataset: Path, root: Path, epochs: int, device: str) -> dict:
    from apps.collect import successful_episodes
    from policies.checkpoint import TRAIN_STATE
    from policies.train import train

    work = root / "checkpoints" / curve.method   # the run every budget resumes
    _restore_working_run(curve, root, epochs, work)
    resume = (work / TRAIN_STATE).is_file()
    episodes = successful_episodes(str(dataset)) if curve.successful_only and not resume else None
    return train(dataset=str(dataset), method=curve.method, out=str(work), epochs=epochs, device=device,
                 resume=resume, batch_size=None if resume else curve.batch_size,
                 train_config=None if resume else {"lr": curve.lr}, episodes=episodes)


def _budget_checkpoint(curve: BudgetCurve, root: Path, epochs: int) -> Path:
    return root / "checkpoints" / f"{curve.method}_e{epochs}"


def _train_job(job: dict) -> dict:
    from apps.stages import sigterm_as_interrupt

    with sigterm_as_interrupt():   # stopped by the curve, it saves where it is, as on Ctrl-C
        return _train_to(job["curve"], Path(job["dataset"]), Path(job["root"]), job["epochs"], "cpu")


class _TrainingAhead:
    """The next budget's training in a process of its own (one torch thread), started when a
    budget's evaluation starts, so that with 2+ workers the curve's training and evaluation
    overlap: the evaluation runs on the other workers. Its stage's wall time is the
    process's, from start to end (docs/evaluation.md §Training budget)."""

    def __init__(self, name: str, pool, result, t0: float):
        self.name, self.pool, self.result, self.t0 = name, pool, result, t0

    @classmethod
    def start(cls, curve: BudgetCurve, dataset: Path, root: Path, epochs: int, stages: Stages):
        name = f"train to {epochs} epochs"
        if (_budget_checkpoint(curve, root, epochs) / "model.safetensors").is_file() or stages.done(name):
            return None
        pool = mp.get_context("spawn").Pool(1)
        job = {"curve": curve, "dataset": str(dataset), "root": str(root), "epochs": epochs}
        return cls(name, pool, pool.apply_async(_train_job, (job,)), time.perf_counter())

    def join(self, stages: Stages) -> dict:
        """Waits for the training to end; its wall time goes to its stage."""
        try:
            out = self.result.get()
        except BaseException:
            self.stop(stages)
            raise
        self.pool.close()
        self.pool.join()
        stages.add(self.name, time.perf_counter() - self.t0, done=True)
        return out

    def stop(self, stages: Stages) -> None:
        """Ends the training process (it saves where it is: SIGTERM stops a run as Ctrl-C
        does, policies/train.py) and keeps the time it ran."""
        self.pool.terminate()   # SIGTERM to the worker
        self.pool.join()
        stages.add(self.name, time.perf_counter() - self.t0, done=False)


def _restore_working_run(curve: BudgetCurve, root: Path, epochs: int, work: Path) -> None:
    """A fresh clone holds the committed budgets but not the working run (git ignores it):
    the next budget resumes the largest one below `epochs` from its kept optimiser state, so
    that it continues that budget's run as it would have on the machine that trained it."""
    from policies.checkpoint import MODEL, TRAIN_STATE

    if (work / TRAIN_STATE).is_file():
        return   # the working run is here: the budgets resume it
    kept = sorted((int(d.name.rsplit("_e", 1)[1]), d) for d in work.parent.glob(f"{curve.method}_e*")
                  if d.name.rsplit("_e", 1)[1].isdigit() and (d / MODEL).is_file())
    below = [(e, d) for e, d in kept if e < epochs]
    if not below:
        return   # the first budget: trained from the start
    e, ckpt = below[-1]
    if not (ckpt / TRAIN_STATE).is_file():
        raise UserError(f"{ckpt}: holds no {TRAIN_STATE}, so the {epochs}-epoch budget cannot resume the "
                        f"{e}-epoch one and there is no working run {work} to resume either; expected a "
                        f"budget kept with its optimiser state (docs/evaluation.md §Training budget)")
    _copy_run(ckpt, work)


GITIGNORE = """\
# written by apps/budget.py: the working run every budget resumes is rebuilt by a rerun, and
# each kept budget's optimiser state is committed so that a fresh clone's next budget resumes
# it, whatever --out this curve has (docs/evaluation.md §Training budget)
/checkpoints/{method}/
!/checkpoints/{method}_e*/train_state.safetensors
"""


def write_gitignore(curve: BudgetCurve, root: Path) -> None:
    """The curve's own .gitignore in its --out: the repository's ignores every checkpoint's
    optimiser state under results/; the budgets' must be kept, under any folder name."""
    (root / ".gitignore").write_text(GITIGNORE.format(method=curve.method))


def _keep_copy(work: Path, ckpt: Path) -> None:
    """A finished budget: its weights, config and optimiser state, so that the next budget can
    resume it in a fresh clone (_restore_working_run)."""
    _copy_run(work, ckpt)


def _copy_run(src: Path, dst: Path) -> None:
    """A training run's optimiser state, config and weights, the weights last: a budget counts
    as kept once its model.safetensors is there."""
    from policies.checkpoint import CONFIG, MODEL, TRAIN_STATE

    dst.mkdir(parents=True, exist_ok=True)
    for name in (TRAIN_STATE, CONFIG, MODEL):
        shutil.copy2(src / name, dst / name)


def _evaluate(curve: BudgetCurve, ckpt: Path, ev: Evaluation, root: Path, trials: int | None, workers: int,
              ray) -> dict:
    from apps.evaluate import evaluate

    return evaluate(task=curve.task, policy=str(ckpt), sampler=curve.sampler, trials=trials or curve.trials,
                    seed_base=curve.seed_base, workers=workers, ray=ray, scenario=ev.scenario,
                    out=str(root / "evals" / f"{ckpt.name}{ev.suffix}"))


# the readings a task's trial summaries carry beside success, as the report's columns
READINGS = (("success_rate_final", "success_final_ci95", "success, final (the paper's: < 0.3 at 300 s)"),
            ("success_rate_lenient", None, "success, the 2 cm reading"))
FIGURES = (("overlap_distance_median", "best distance median"),
           ("final_opening_mm_median", "more open drawer at the end, median mm"),
           ("final_opening_mm_max", "largest mm"),
           ("pull_came", "the pull came"),
           ("reclosed_after_pull", "re-closed, both latched"),
           ("far_reaches_supported_fraction", "far reaches with the support on"),
           ("far_reaches_alone_supported_fraction", "far reaches of the left hand alone with the support on"),
           ("support_on_while_far_fraction", "support on while the left hand is far (share of that time)"),
           ("support_on_while_near_fraction", "support on the rest of the time"))


def _rate(s: dict, key: str, ci: str | None) -> str:
    if key not in s:
        return "–"
    return f"{s[key]:.2f}" + (f" [{s[ci][0]:.2f}, {s[ci][1]:.2f}]" if ci and ci in s else "")


def _figure(s: dict, key: str) -> str:
    """A figure's cell; a share of counted events with its counts ("14 of 47 = 0.30")."""
    if s.get(key) is None:
        return "–"
    base = key.removesuffix("_supported_fraction")
    if base != key and base in s:
        return f"{s[base + '_supported']} of {s[base]} = {s[key]:.2f}"
    return str(s[key])


def _demonstrations_section(dataset: Path) -> list[str]:
    """The figures of the budget table's columns that the demonstrations have too (collect's
    dataset summary, rescored from the recorded columns): what the policy was shown."""
    from apps.collect import dataset_summary

    s = dataset_summary(str(dataset))
    cells = [(key, name) for key, name in FIGURES if s.get(key) is not None]
    if not cells:
        return []
    return ["## The demonstrations", "", f"`{dataset}`, {s['episodes']} episodes:", "",
            *[f"- {name}: {_figure(s, key)}" for key, name in cells], ""]


def report(curve: BudgetCurve, summaries: dict, stages: dict, *, n_demo: int, root: Path,
           plots: typing.Sequence[str] = ()) -> str:
    """REPORT.md: per scenario, one row per budget (its steps, loss, success and the task's
    other figures), then each stage's wall time."""
    from common.io import read_json_object

    lines = [f"# The {curve.task} training-budget curve", "",
             f"`python run.py experiment {curve.study}_budget`: {curve.method} on the {curve.study} study's "
             f"{n_demo} demonstrations ({curve.dataset}), batch {curve.batch_size}, peak lr {curve.lr:g}, each "
             f"budget resuming the one before; each evaluated on the same seeds ({curve.seed_base}…), "
             f"{curve.sampler}. Success carries its 95 % Wilson interval.", ""]
    for ev in curve.evaluations:
        rows = [(e, summaries[_key(e, ev)]) for e in sorted({int(k.split()[0]) for k in summaries})
                if _key(e, ev) in summaries]
        readings = [r for r in READINGS if any(r[0] in s for _, s in rows)]
        figures = [f for f in FIGURES if any(f[0] in s for _, s in rows)]
        lines += [f"## {'The task' + chr(39) + 's own scenario' if ev.scenario is None else ev.scenario}", "",
                  "| epochs | steps | final loss | success | " + " | ".join([r[2] for r in readings] + [f[1] for f in figures]) + " |",
                  "|---|---|---|---|" + "---|" * (len(readings) + len(figures))]
        for e, s in rows:
            cfg = root / "checkpoints" / f"{curve.method}_e{e}" / "config.json"
            status = read_json_object(cfg, "checkpoint config").get("status", {}) if cfg.is_file() else {}
            loss = status.get("last_epoch_loss")
            cells = [_rate(s, key, ci) for key, ci, _ in readings] + [_figure(s, key) for key, _ in figures]
            lines.append(f"| {e} | {status.get('steps', '–')} | {'–' if loss is None else f'{loss:.4f}'} | "
                         f"{_rate(s, 'success_rate', 'success_ci95')} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [f"![{name}]({name})\n" for name in plots]
    lines += _demonstrations_section(root.parent / curve.study / curve.dataset)
    lines += ["## Stages", "", "| stage | wall s |", "|---|---|",
              *[f"| {k} | {v['wall_s']} |" for k, v in stages.items()]]
    return "\n".join(lines) + "\n"
