"""`run.py experiment reach|tbox`: the paper's simulated study, end to end and resumable.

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
import platform
import sys
import typing
from pathlib import Path

from apps.stages import Stages
from common.errors import UserError
from common.io import check_output_dir
from common import trials as T



@dc.dataclass(frozen=True)
class Arm:
    """One evaluated method: the sampler of a trained method's checkpoint."""

    name: str  # the label in tables and plots
    method: str  # the checkpoint it samples (policies/methods.py)
    sampler: str  # flow:N, ddpm:N, ddim:N or supervised
    mode: str = "auto"  # auto: the policy alone; shared: the scripted operator drives the left hand

    def key(self, distribution: str) -> str:
        """Its summary's key in summary.json: "<sampler>/<distribution>", "shared:" first in
        shared mode."""
        return f"{'' if self.mode == 'auto' else self.mode + ':'}{self.sampler}/{distribution}"


ARMS = (Arm("Flow 20 steps", "flow", "flow:20"), Arm("DDPM 100 steps", "ddpm", "ddpm:100"),
        Arm("DDIM 20 steps", "ddpm", "ddim:20"), Arm("Supervised", "supervised", "supervised"))
# paper §IV-C: the T-box's Flow policy on the U-box, alone and with an operator's left hand
SHARED_ARMS = (Arm("Autonomous", "flow", "flow:20"), Arm("Shared autonomy", "flow", "flow:20", "shared"))


@dc.dataclass(frozen=True)
class Budget:
    """What training every method of a study gets: the same network, the same budget."""

    epochs: int
    batch_size: int
    lr: float  # peak learning rate
    # epochs at which the training stopped and resumed on its way to `epochs`, each resume
    # restarting the lr schedule over its new total: a budget curve's recipe (apps/budget.py),
    # so that the curve's checkpoint of this budget is what the study trains
    restarts: tuple = ()

    def stages(self, epochs_done: int) -> list[int]:
        """The totals still to train to, in order, from a run `epochs_done` epochs in."""
        return [e for e in (*self.restarts, self.epochs) if e > epochs_done]


# The shipped reach_flow's recipe (models/policies/reach_flow/MODEL_CARD.md): ~8,000 steps,
# about 10 min per method on 2 CPU cores, so that a whole study fits a working session.
# The paper trains 5000 epochs on a GPU (batch 256, lr 1e-4): `--epochs/--batch-size/--lr`.
CPU_BUDGET = Budget(epochs=4, batch_size=64, lr=1e-3)
# The T-box's budget, chosen by its training-budget curve (results/tbox_budget/REPORT.md:
# the paper's reading 6, 15 and 18 of 20 at 1, 4 and 12 epochs, still rising): 12 epochs
# (~130,600 steps at batch 64) by the curve's own recipe, stopped and resumed at 1 and 4, so
# that the curve's 12-epoch Flow is the study's and DDPM and supervised train as it did.
TBOX_CPU_BUDGET = Budget(epochs=12, batch_size=64, lr=1e-3, restarts=(1, 4))


@dc.dataclass(frozen=True)
class Target:
    """One success-rate figure a study must show, checked in REPORT.md: the rate of eval
    `lhs` (a summary key, e.g. "flow:20/in") against a number or against another eval's rate."""

    text: str  # the claim as the report states it
    lhs: str
    rhs: typing.Union[float, str]
    strict: bool = False  # ">" rather than ">="
    final: bool = False   # the push studies' final reading (the paper's): success_rate_final
    gap: float = 0.0      # lhs's rate must exceed rhs's by at least this much
    # None: the rates alone; "fisher": also Fisher's one-sided p < 0.05 on the trial records;
    # "logrank": lhs succeeds sooner than rhs, log-rank one-sided p < 0.05 (failures censored)
    test: typing.Optional[str] = None

    def clears(self, margin: float) -> bool:
        """Whether lhs's rate minus rhs's (or the threshold), `margin`, meets the target's gap."""
        return margin - self.gap > 1e-9 if self.strict else margin - self.gap >= -1e-9

    def __post_init__(self):
        if self.test not in (None, "fisher", "logrank"):
            raise ValueError(f"Target {self.text!r}: test {self.test!r}: expected None, 'fisher' or 'logrank'")
        if self.test is not None and not isinstance(self.rhs, str):
            raise ValueError(f"Target {self.text!r}: a statistical test compares two evaluations, got rhs {self.rhs!r}")


@dc.dataclass(frozen=True)
class Study:
    """One of the paper's simulated studies."""

    task: str
    demonstrations: int  # the paper's count
    distributions: tuple  # evaluated scene distributions
    trials: int  # per arm and distribution
    paper: dict  # the paper's figures per arm: (success in, median [q1, q3] in, success out, ...)
    budget: Budget = CPU_BUDGET  # training, the same for every method
    targets: tuple = ()  # Target: what the report checks
    wall_budget_s: typing.Optional[float] = None  # the whole study's wall time, when it has one
    eval_round: typing.Optional[int] = None  # trials per arm per round (None: each arm at once)
    arms: tuple = ARMS  # the evaluated methods
    # a study that evaluates another study's trained checkpoints (no demonstrations, no training)
    checkpoints_of: typing.Optional[str] = None
    # sections(spec, summaries, records) -> REPORT.md lines: the study's own checks on its
    # labelled trial records (e.g. the T-box's statements of the paper), or None
    sections: typing.Optional[typing.Callable] = None


PAPER_REACH = {  # paper Fig. 4's table: success rate, placement error median [Q1, Q3] cm, ms
    "Flow 20 steps": {"in": (0.99, 1.4, 1.0, 2.1), "out": (0.78, 3.4, 1.9, 5.7), "ms": "35±4"},
    "DDPM 100 steps": {"in": (1.00, 1.5, 0.9, 1.8), "out": (0.69, 4.0, 2.4, 5.9), "ms": "178±12"},
    "DDIM 20 steps": {"in": (1.00, 1.4, 0.9, 2.0), "out": (0.67, 3.9, 2.7, 6.1), "ms": "39±4"},
    "Supervised": {"in": (0.92, 4.1, 2.6, 5.3), "out": (0.52, 7.6, 4.3, 12.3), "ms": "3±1"},
}
REACH_TARGETS = (  # docs/evaluation.md: the paper's figures and orderings
    Target("Flow 20 success in distribution ≥ 0.99 (the paper's)", "flow:20/in", 0.99),
    Target("Flow 20 success out of distribution ≥ 0.78 (the paper's)", "flow:20/out", 0.78),
    Target("Flow 20 ≥ DDIM 20 out of distribution", "flow:20/out", "ddim:20/out"),
    # the reach's demonstrations are bimodal (either hand, either platform): a regression
    # averages the modes
    Target("Supervised below Flow 20 in distribution", "flow:20/in", "supervised/in", strict=True),
    Target("Supervised below Flow 20 out of distribution", "flow:20/out", "supervised/out", strict=True),
)
TBOX_TARGETS = (  # the paper's T-box claims (issue 41), on its final reading (distance < 0.3 at
    # 300 s); the orderings between the methods are among the statements of push_sections
    Target("Flow 20 final success ≥ 0.70 (the paper's reading)", "flow:20/in", 0.70, final=True),
    Target("Supervised below Flow 20 (final), Fisher one-sided p < 0.05", "flow:20/in", "supervised/in",
           strict=True, final=True, test="fisher"),
    Target("Flow 20 faster to success than DDPM 100, log-rank one-sided p < 0.05", "flow:20/in", "ddpm:100/in",
           test="logrank"),
)
SIGNIFICANCE = 0.05  # the one-sided p below which a statistical target is met


def _arm_records(records: list, arm: Arm, dist: str = "in") -> list:
    return [r for r in records if r.get("arm") == arm.name and r.get("distribution") == dist
            and r.get("error") is None]


def _verdict(ok: bool | None, detail: str) -> str:
    """None: a figure reported beside the checked ones, not a check."""
    if ok is None:
        return detail
    return f"met ({detail})" if ok else f"**missed** ({detail})"


def push_sections(spec: "Study", summaries: dict, records: list) -> list[str]:
    """The T-box's readings of success side by side, and the paper's statements (§IV-B)
    checked on the records: Flow and diffusion comparable, both above supervised, Flow
    marginally above, Flow faster and with less spread."""
    flow, ddpm, ddim, sup = (_arm_records(records, a) for a in spec.arms)
    lines = ["## Success, both readings", "",
             "*Best so far*: the best overlap distance within the 300 s below 0.3 (this project's "
             "earlier reading). *Final* (**the paper's**, \"final success rate (distance < 0.3) "
             "after 300 s\"): the distance at the trial's end below 0.3, in a trial that the "
             "stopping rule (a fall, the box's top touched) did not end.", "",
             "| method | trials | best so far | final (the paper's) | box-top stops | time to success, median [IQR] s "
             "| far reaches of the left hand alone with the support on |",
             "|---|---|---|---|---|---|---|"]
    for arm in spec.arms:
        s = summaries.get(arm.key("in")) or {}
        fin = (f"{100 * s['success_rate_final']:.0f} % [{100 * s['success_final_ci95'][0]:.0f}, "
               f"{100 * s['success_final_ci95'][1]:.0f}]") if "success_rate_final" in s else "–"
        tts = (f"{s['success_time_s_median']} [{s['success_time_s_iqr']}]"
               if s.get("success_time_s_median") is not None else "–")
        lines.append(f"| {arm.name} | {s.get('trials', 0)} | {_fmt_rate(s) if s.get('success_rate') is not None else '–'} "
                     f"| {fin} | {s.get('box_top_stops', '–')} | {tts} | {_reaches(s, 'far_reaches_alone')} |")
    lines += ["", "The demonstrations put the support down for every far reach of the left hand alone "
              "(docs/evaluation.md §Shared autonomy): the share a policy that learnt it comes near."]
    lines += ["", *misses_section(spec, summaries),
              *pushes_section(spec, summaries, hands={"left_hand": "the policy's left hand", "right_hand": "its right"})]
    if not (flow and ddpm and sup):
        return lines
    return lines + _push_statements(flow, ddpm, ddim, sup)


def misses_section(spec: "Study", summaries: dict) -> list[str]:
    """How each arm's trials missed on the paper's reading (diagrams/tasks/push.MISS_CAUSES)."""
    rows = [(arm, (summaries.get(arm.key("in")) or {}).get("misses")) for arm in spec.arms]
    if not any(m for _, m in rows):
        return []
    lines = ["## How the trials miss, on the paper's reading", "",
             "Each miss by the part of the box's final error that alone leaves it farthest from the "
             "target: *beyond* it in x (away from the robot: the hands push only away, and the far "
             "sides lie beyond their reach, so no push brings it back), *short* of it in x, *aside* "
             "in y, *turned* in yaw; *fell* and *box top* are the stopping rule's.", "",
             "| arm | misses | beyond | short | aside | turned | fell | box top |", "|---|---|---|---|---|---|---|---|"]
    for arm, m in rows:
        if not m:
            continue
        share = lambda c: f"{m[c]} ({m[c] / m['misses']:.2f})" if m["misses"] else "0"  # noqa: E731
        lines.append(f"| {arm.name} | {m['misses']} of {m['recorded']} | {share('beyond')} | {share('short')} "
                     f"| {share('aside')} | {share('turned')} | {share('fell')} | {share('box_top')} |")
    return lines + [""]


def pushes_section(spec: "Study", summaries: dict, *, hands: dict) -> list[str]:
    """Whose pushes brought the box nearer and whose took it away (push.pushes_by_hand);
    `hands` names who drives each hand in this study."""
    rows = [(arm, (summaries.get(arm.key("in")) or {}).get("pushes")) for arm in spec.arms]
    if not any(p for _, p in rows):
        return []
    lines = ["## Whose pushes moved the box", "",
             "The overlap distance read every 0.1 s, each change put to the hands pushing then (a measured "
             f"force above 2 N, the right hand's not while it supports): {hands['left_hand']} and "
             f"{hands['right_hand']}. Summed over the trials: how far each pusher lowered the distance and "
             "how far it raised it, and how often its push took the box from within 0.3 of the target to beyond.", "",
             "| arm | trials | left hand: lowered, raised | right hand: lowered, raised | both: lowered, raised "
             "| took it from within 0.3 to beyond: left, right, both |", "|---|---|---|---|---|---|"]
    for arm, p in rows:
        if not p:
            continue
        pair = lambda h: f"{p['lowered'][h]:.2f}, {p['raised'][h]:.2f}"  # noqa: E731
        out = p["left_target_by"]
        lines.append(f"| {arm.name} | {p['recorded']} | {pair('left_hand')} | {pair('right_hand')} | {pair('both')} "
                     f"| {out['left_hand']}, {out['right_hand']}, {out['both']} |")
    return lines + [""]


def _reaches(s: dict, kind: str) -> str:
    """'supported of all = share' of a summary's far reaches of `kind`, or '–'."""
    if s.get(f"{kind}_supported_fraction") is None:
        return "–"
    return f"{s[kind + '_supported']} of {s[kind]} = {s[kind + '_supported_fraction']:.2f}"


def _push_statements(flow: list, ddpm: list, ddim: list, sup: list) -> list[str]:
    """The paper's T-box statements, each met or missed, by how much, on the paper's reading
    where the records carry it."""
    key = "success_final" if all("success_final" in r for r in flow + ddpm + sup) else "success"
    rates = lambda f: f"{f['successes'][0] / f['trials'][0]:.2f} vs {f['successes'][1] / f['trials'][1]:.2f}"  # noqa: E731
    fd, fs, ds = T.fisher_test(flow, ddpm, key), T.fisher_test(flow, sup, key), T.fisher_test(ddpm, sup, key)
    gap = fd["successes"][0] / fd["trials"][0] - fd["successes"][1] / fd["trials"][1]
    tt = T.time_to_success_test(flow, ddpm, 300.0)
    p_fast, iqr = tt.get("p_one_sided"), tt.get("iqr_s")
    rows = [("Flow and DDPM-100 comparable", f"{rates(fd)}, Fisher two-sided p = {fd['p_two_sided']}",
             fd["p_two_sided"] >= SIGNIFICANCE,
             "no significant difference" if fd["p_two_sided"] >= SIGNIFICANCE else "they differ"),
            ("Flow above supervised", f"{rates(fs)}, Fisher one-sided p = {fs['p_one_sided']}",
             fs["p_one_sided"] < SIGNIFICANCE, f"p {fs['p_one_sided']} against {SIGNIFICANCE}"),
            ("DDPM-100 above supervised", f"{rates(ds)}, Fisher one-sided p = {ds['p_one_sided']}",
             ds["p_one_sided"] < SIGNIFICANCE, f"p {ds['p_one_sided']} against {SIGNIFICANCE}"),
            ("Flow marginally above DDPM-100", rates(fd), gap >= 0, f"by {gap:+.2f}"),
            ("Flow faster than DDPM-100 (log-rank, failures censored at 300 s)",
             f"median {tt.get('median_s')} s, one-sided p = {p_fast}", p_fast is not None and p_fast < SIGNIFICANCE,
             f"p {p_fast} against {SIGNIFICANCE}"),
            ("Flow's time to success less spread", f"IQR {iqr} s (Flow, DDPM-100)",
             bool(iqr) and iqr[0] < iqr[1], "the interquartile ranges")]
    if ddim:
        dd = T.fisher_test(ddpm, ddim, key)
        d_gap = dd["successes"][0] / dd["trials"][0] - dd["successes"][1] / dd["trials"][1]
        rows.append(("DDPM-100 marginally above DDIM-20", rates(dd), d_gap >= 0, f"by {d_gap:+.2f}"))
    reading = "the paper's final" if key == "success_final" else "the best-so-far"
    return [f"## The paper's statements (§IV-B), on {reading} reading", "",
            "| statement | measured | verdict |", "|---|---|---|",
            *[f"| {text} | {measured} | {_verdict(ok, detail)} |" for text, measured, ok, detail in rows], ""]


SHARED_GAIN = 0.30  # shared − autonomous success that the U-box must show (the paper: autonomous fails, shared succeeds)
SUPPORTED_REACHES = 0.8  # of the operator's far reaches made with the policy's support on


def shared_sections(spec: "Study", summaries: dict, records: list) -> list[str]:
    """The U-box's claim (§IV-C) on the records: shared autonomy succeeds where the policy
    alone fails, because the policy adds the right-hand support that lets the operator's
    left hand reach far. Success per arm with Fisher's test, and the operator's far reaches
    (beyond the left hand's unsupported reach) made with the support on."""
    auto, shared = (_arm_records(records, a) for a in spec.arms)
    if not (auto and shared):
        return []
    key = "success_final" if all("success_final" in r for r in auto + shared) else "success"
    f = T.fisher_test(shared, auto, key)
    gap = f["successes"][0] / f["trials"][0] - f["successes"][1] / f["trials"][1]
    use = summaries.get(spec.arms[1].key("in")) or {}
    frac = use.get("far_reaches_supported_fraction")
    reading = "the paper's final" if key == "success_final" else "the best-so-far"
    # the gain is the study's Target (its verdict in the Targets table); here, for the words
    rows = [("Shared autonomy succeeds where the policy alone fails",
             f"{f['successes'][0]}/{f['trials'][0]} vs {f['successes'][1]}/{f['trials'][1]} ({gap:+.2f}), "
             f"Fisher one-sided p = {f['p_one_sided']}", None, "the Targets below give the verdict"),
            (f"The operator's far reaches made with the support on ≥ {SUPPORTED_REACHES}",
             f"{use.get('far_reaches_supported', '–')} of {use.get('far_reaches', '–')} far reaches",
             frac is not None and frac >= SUPPORTED_REACHES,
             "no far reach recorded" if frac is None else f"{frac:.2f}")]
    if use.get("support_on_while_far_fraction") is not None:   # a support always on passes the count too
        rows.append(("The support on while the operator's left hand is far, against the rest of the time",
                     f"{use['support_on_while_far_fraction']:.2f} of the far time, "
                     f"{use.get('support_on_while_near_fraction', 0.0):.2f} of the rest", None, "for the record"))
    alone = use.get("far_reaches_alone_supported_fraction")
    if alone is not None:   # beside the target: the reaches with no right-hand push beside them
        rows.append(("Of them, those with the policy's right hand not pushing beside: with the support on",
                     _reaches(use, "far_reaches_alone"), None, "for the record"))
    return [f"## Shared autonomy against the policy alone (§IV-C), on {reading} reading", "",
            "| statement | measured | verdict |", "|---|---|---|",
            *[f"| {text} | {measured} | {_verdict(ok, detail)} |" for text, measured, ok, detail in rows], "",
            *misses_section(spec, summaries),
            *pushes_section(spec, summaries, hands={"left_hand": "the left hand is the operator's (in the shared arm)",
                                                    "right_hand": "the right the policy's"})]


STUDIES = {
    "reach": Study("reach", 86, ("in", "out"), 100, PAPER_REACH, targets=REACH_TARGETS, wall_budget_s=7200.0),
    # the paper gives its T-box success rates only in a figure
    # the paper's 100 trials of 300 s per arm take ~12 h of 2 CPU cores here
    # (docs/evaluation.md): in rounds of 10, every arm advances together
    "tbox": Study("tbox", 68, ("in",), 100, {}, TBOX_CPU_BUDGET, targets=TBOX_TARGETS, eval_round=10,
                  sections=push_sections),
    # the paper's out-of-distribution test: the T-box policy fails alone and succeeds shared
    "ubox": Study("ubox", 0, ("in",), 30, {}, TBOX_CPU_BUDGET, arms=SHARED_ARMS, checkpoints_of="tbox",
                  eval_round=10, sections=shared_sections,
                  targets=(Target(f"Shared above autonomous by ≥ {SHARED_GAIN:.2f} (final), Fisher one-sided "
                                  "p < 0.05", "shared:flow:20/in", "flow:20/in", final=True, gap=SHARED_GAIN,
                                  test="fisher"),)),
}
NOTES_FILE = "NOTES.md"  # a study's hand-written analysis (why a target is missed), kept by reruns
DEMO_SEED = 1  # `collect --seed` of the study's demonstrations
EVAL_SEED_BASE = {"in": 10_000, "out": 20_000}  # seeds never used by the demonstrations' draws


def eval_name(arm: Arm, distribution: str) -> str:
    return f"{arm.sampler.replace(':', '')}_{distribution}" + ("" if arm.mode == "auto" else f"_{arm.mode}")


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
    from policies.train import train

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
    _plots(spec, root, labelled)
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


def _plots(spec: Study, root: Path, records: list[dict]) -> None:
    for dist in spec.distributions:
        evals = {a.name: [r for r in records if r["arm"] == a.name and r["distribution"] == dist]
                 for a in spec.arms}
        from diagrams.tasks import get_task   # here: the parser imports this module for STUDIES

        plot = get_task(spec.task).plot
        if plot is not None:
            plot(evals, root / f"{spec.task}_{dist}.png")


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{os.cpu_count()} CPU cores ({cpu}), {platform.system()} {platform.release()}"


def _fmt_err(s: dict) -> str:
    if s.get("placement_error_cm_median") is None:
        return "–"
    return (f"{s['placement_error_cm_median']:.1f} [{s['placement_error_cm_q1']:.1f}, "
            f"{s['placement_error_cm_q3']:.1f}]")


def _fmt_rate(s: dict) -> str:
    lo, hi = s["success_ci95"]
    return f"{100 * s['success_rate']:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]"


def _overlap(a: dict, b: dict) -> bool:
    return a["success_ci95"][0] <= b["success_ci95"][1] and b["success_ci95"][0] <= a["success_ci95"][1]


def _reading(s: dict | None, final: bool) -> dict | None:
    """A summary as a target reads it: its final-reading rate in place of the best-so-far."""
    if s is None or not final:
        return s
    if "success_rate_final" not in s:
        return None
    return s | {"success_rate": s["success_rate_final"], "success_ci95": s["success_final_ci95"]}


def _records_of(key: str, records: list) -> list:
    """The labelled trial records (round_records) of the eval whose summary key is `key`,
    errors left out."""
    def key_of(r):   # the key the record's arm has (Arm.key)
        return Arm(r.get("arm", ""), "", r.get("sampler", ""), r.get("mode", "auto")).key(r.get("distribution", ""))
    return [r for r in records if key_of(r) == key and r.get("error") is None]


def check_target(t: Target, summaries: dict, records: typing.Optional[list] = None,
                 *, horizon: float = 300.0) -> tuple[str, str]:
    """(the measured figures, the verdict) of target `t`: met or missed, by how much, and
    whether 95 % intervals separate what is compared; a statistical target (`t.test`) reads
    its p on the round's trial records (`horizon`: where a trial that never succeeded is
    censored)."""
    if t.test is not None:
        return _check_test(t, summaries, records or [], horizon)
    a = _reading(summaries.get(t.lhs), t.final)
    b = _reading(summaries.get(t.rhs), t.final) if isinstance(t.rhs, str) else None
    if a is None or a.get("success_rate") is None or (isinstance(t.rhs, str) and (b is None or b.get("success_rate") is None)):
        return "–", "not measured"
    if b is None:
        margin = a["success_rate"] - float(t.rhs)
        measured = _fmt_rate(a)
        inside = a["success_ci95"][0] <= float(t.rhs) <= a["success_ci95"][1]
        note = "; the threshold lies inside the 95 % interval" if inside else ""
    else:
        margin = a["success_rate"] - b["success_rate"]
        measured = f"{_fmt_rate(a)} vs {_fmt_rate(b)}"
        note = "; the 95 % intervals overlap" if _overlap(a, b) else "; the 95 % intervals are apart"
    met = t.clears(margin)
    verdict = f"met (by {margin:+.2f}{note})" if met else f"**missed** by {abs(margin - t.gap):.2f}{note}"
    return measured, verdict


def _check_test(t: Target, summaries: dict, records: list, horizon: float) -> tuple[str, str]:
    a, b = _records_of(t.lhs, records), _records_of(t.rhs, records)
    if not (a and b):
        return "–", "not measured"
    if t.test == "logrank":
        tt = T.time_to_success_test(a, b, horizon)
        p = tt.get("p_one_sided")
        measured = f"median {tt.get('median_s')} s, IQR {tt.get('iqr_s')} s, one-sided p = {p}"
        if p is None:
            return measured, "not measured (an arm without a success)"
        return measured, (f"met (p {p})" if p < SIGNIFICANCE else f"**missed** (p {p} against {SIGNIFICANCE})")
    key = "success_final" if t.final else "success"
    f = T.fisher_test(a, b, key)
    margin = f["successes"][0] / f["trials"][0] - f["successes"][1] / f["trials"][1]
    measured = (f"{f['successes'][0]}/{f['trials'][0]} vs {f['successes'][1]}/{f['trials'][1]} "
                f"({margin:+.2f}), Fisher one-sided p = {f['p_one_sided']}")
    short = [] if t.clears(margin) else [f"the gap {margin:+.2f} short of {t.gap:+.2f}" if t.gap else f"by {margin:+.2f}"]
    if f["p_one_sided"] >= SIGNIFICANCE:
        short.append(f"p {f['p_one_sided']} against {SIGNIFICANCE}")
    return measured, (f"met (by {margin:+.2f}, p {f['p_one_sided']})" if not short
                      else f"**missed** ({'; '.join(short)})")


def _targets_section(spec: Study, summaries: dict, stages: dict, notes: bool,
                     records: typing.Optional[list] = None) -> list[str]:
    from diagrams.tasks import get_task   # here: the parser imports this module for STUDIES

    horizon = get_task(spec.task).trial_horizon_s
    lines = ["## Targets", "", "| target | measured | verdict |", "|---|---|---|"]
    for t in spec.targets:
        measured, verdict = check_target(t, summaries, records, horizon=horizon)
        lines.append(f"| {t.text} | {measured} | {verdict} |")
    if spec.wall_budget_s is not None:
        wall = sum(v["wall_s"] for v in stages.values())
        over = wall - spec.wall_budget_s
        verdict = "met" if over <= 0 else f"**missed** by {over:.0f} s"
        lines.append(f"| the whole study ≤ {spec.wall_budget_s:.0f} s of wall time | {wall:.0f} s "
                     f"(the stages' sum, over every rerun) | {verdict} |")
    if notes:
        lines += ["", f"Why a target is missed, as measured: [{NOTES_FILE}]({NOTES_FILE})."]
    return lines + [""]


def _rate_verdict(paper: float, s: dict) -> str:
    """The paper's success rate against ours and its 95 % interval, in words."""
    lo, hi = s["success_ci95"]
    if lo - 1e-9 <= paper <= hi + 1e-9:
        return "inside our interval"
    diff = s["success_rate"] - paper
    return f"ours better by {diff:.2f}" if diff > 0 else f"**ours worse by {-diff:.2f}**"


def _error_verdict(paper: float, s: dict) -> str:
    """The paper's placement-error median against ours and its 95 % interval, in words."""
    lo, hi = s.get("placement_error_cm_median_ci95") or (None, None)
    ours = s.get("placement_error_cm_median")
    if ours is None or lo is None:
        return "not measured"
    if lo - 1e-9 <= paper <= hi + 1e-9:
        return "inside our interval"
    diff = ours - paper
    return f"ours better (lower) by {-diff:.1f} cm" if diff < 0 else f"**ours worse by {diff:.1f} cm**"


def paper_cells_section(spec: Study, summaries: dict) -> list[str]:
    """Every cell of the paper's table (success rate and placement-error median, per method
    and distribution): the paper's figure, ours with its 95 % interval, a verdict in words."""
    lines = ["## The paper's table, cell by cell", "",
             "Our 95 % intervals: Wilson's for a success rate, the distribution-free order-statistic "
             "interval for a median (over the trials that made contact).", "",
             "| method | distribution | figure | paper | ours [95 %] | verdict |", "|---|---|---|---|---|---|"]
    for arm in spec.arms:
        for dist in spec.distributions:
            p, s = spec.paper.get(arm.name, {}).get(dist), summaries.get(arm.key(dist))
            if p is None or s is None or s.get("success_rate") is None:
                continue
            lines.append(f"| {arm.name} | {dist} | success | {100 * p[0]:.0f} % | {_fmt_rate(s)} | "
                         f"{_rate_verdict(p[0], s)} |")
            ci = s.get("placement_error_cm_median_ci95") or (None, None)
            ours = "–" if ci[0] is None else f"{s['placement_error_cm_median']:.1f} [{ci[0]:.1f}, {ci[1]:.1f}]"
            lines.append(f"| {arm.name} | {dist} | placement error median cm | {p[1]} | {ours} | "
                         f"{_error_verdict(p[1], s)} |")
    return lines + [""]


def failures_section(spec: Study, summaries: dict) -> list[str]:
    """How each method's failed trials failed (diagrams/tasks/reach.reach_failure_modes)."""
    lines = ["## How each method fails", "",
             "A failure is *between* the platforms when the ball lies more than a quarter of the gap "
             "from both centres along the line joining them (the two modes averaged), *beside* one "
             "when it is nearer one platform but beyond the 8 cm of success (imprecision), *no "
             "contact* when no support was made (or the trial fell or raised).", "",
             "| method | distribution | failures | between | beside one | no contact |", "|---|---|---|---|---|---|"]
    for arm in spec.arms:
        for dist in spec.distributions:
            f = (summaries.get(arm.key(dist)) or {}).get("failures")
            if not f:
                continue
            n = f["failures"]
            frac = lambda k: f"{f[k]} ({f[k] / n:.2f})" if n else "0"  # noqa: E731
            unknown = f"; {f['unknown']} recorded without the contact's place" if f.get("unknown") else ""
            lines.append(f"| {arm.name} | {dist} | {n} | {frac('between')} | {frac('beside')} | "
                         f"{frac('no_contact')}{unknown} |")
    return lines + ["", *choice_section(spec, summaries)]


def choice_section(spec: Study, summaries: dict) -> list[str]:
    """Each method's platform choice against the scene: the demonstrations choose either
    platform whatever the scene, and a policy that learnt that agrees with the scene rule
    "right when the platforms' offset is below 0" about half the time."""
    rows = [(arm.name, dist, s) for arm in spec.arms for dist in spec.distributions
            if "offset_rule_agreement" in (s := summaries.get(arm.key(dist)) or {})]
    if not rows:
        return []
    return ["## Which platform each method chooses", "",
            "Over the trials that made contact: the share on the right platform, and the share whose "
            "platform is the one the scene rule \"right when the platforms' first coordinate is below 0\" "
            "predicts (the earlier demonstrator's coupling; about 0.5 for a choice independent of the scene).", "",
            "| method | distribution | right | agreement with the scene rule | trials |", "|---|---|---|---|---|",
            *[f"| {name} | {dist} | {s['right_fraction']:.2f} | {s['offset_rule_agreement']:.2f} | "
              f"{s['choice_trials']} |" for name, dist, s in rows], ""]


def _what_ran(spec: Study, n_demo: int, n_trials: int, budget: Budget, checkpoints: str | None) -> str:
    if spec.checkpoints_of:
        return (f"`python run.py experiment {spec.task}`: the {spec.checkpoints_of} study's checkpoints "
                f"({checkpoints or 'its checkpoints folder'}), {n_trials} trials per arm and distribution, "
                f"each arm on the same seeds. Machine: {_machine()}.")
    return (f"`python run.py experiment {spec.task}`: {n_demo} scripted demonstrations, "
            f"{n_trials} trials per method and distribution; every method trained "
            f"{budget.epochs} epoch{'s' if budget.epochs != 1 else ''} at batch {budget.batch_size}, peak lr {budget.lr:g}"
            + (f", stopped and resumed at {', '.join(map(str, budget.restarts))} epochs (the budget curve's recipe, "
               "each resume restarting the lr schedule)" if budget.restarts else "")
            + f". Machine: {_machine()}.")


def report(spec: Study, summaries: dict, stages: dict, *, n_demo: int, n_trials: int,
           budget: Budget, notes: bool = False, checkpoints: str | None = None,
           records: typing.Optional[list] = None) -> str:
    """REPORT.md: the paper-style table beside the paper's figures, the plots, the stages;
    with the trial records, the study's statistical checks (Study.sections)."""
    lines = [f"# The {spec.task} study", "", _what_ran(spec, n_demo, n_trials, budget, checkpoints),
             "Success rates carry their 95 % Wilson interval in brackets.", ""]
    done = [s.get("trials", 0) for s in summaries.values()]
    if done and min(done) < n_trials:
        count = str(min(done)) if min(done) == max(done) else f"{min(done)}–{max(done)}"
        lines[-1:] = [f"**In progress**: {count} of the {n_trials} trials per method "
                      "so far; the same command continues the study.", ""]
    dists = spec.distributions
    # a study with the paper's table (the reach) shows placement errors beside it, the others
    # the best overlap distance
    reach = bool(spec.paper)
    head = "| method | inference ms (paper) | " + " | ".join(
        f"success {d} | placement error cm {d} | paper {d}" if reach else
        f"success {d}, best so far | success {d}, final (the paper's) | best overlap distance median {d}"
        for d in dists) + " |"
    lines += [head, "|" + "---|" * (2 + 3 * len(dists))]
    for arm in spec.arms:
        paper = spec.paper.get(arm.name, {})
        cells = [arm.name]
        ms = [summaries[arm.key(d)].get("inference_ms_median") for d in dists]
        cells.append(f"{ms[0]} ({paper.get('ms', '–')})")
        for d in dists:
            s = summaries[arm.key(d)]
            cells.append(_fmt_rate(s))
            if reach:
                cells.append(_fmt_err(s))
                p = paper.get(d)
                cells.append(f"{100 * p[0]:.0f} %, {p[1]} [{p[2]}, {p[3]}]" if p else "–")
            else:
                final = _reading(s, True)
                cells += [_fmt_rate(final) if final and final.get("success_rate") is not None else "–",
                          str(s.get("overlap_distance_median"))]
        lines.append("| " + " | ".join(cells) + " |")
    if spec.paper:
        lines += ["", *paper_cells_section(spec, summaries)]
    if records and spec.sections is not None:
        lines += ["", *spec.sections(spec, summaries, records)]
    if any((s or {}).get("failures") for s in summaries.values()):
        lines += failures_section(spec, summaries)
    lines += ["", *_targets_section(spec, summaries, stages, notes, records),
              *[f"![{spec.task} {d}]({spec.task}_{d}.png)" for d in dists], "",
              "## Stages", "", "| stage | wall s |", "|---|---|"]
    lines += [f"| {k} | {v['wall_s']} |" for k, v in stages.items()]
    return "\n".join(lines) + "\n"
