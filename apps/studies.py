"""The paper's simulated studies, declared: what each evaluates, trains and must show.

Each study is data (`Study`): its task, its demonstrations, its arms (a trained method's
sampler, alone or shared with an operator), its training budget, its trials and its
targets. `apps/experiment.py` runs one and `apps/study_report.py` writes its report;
`run.py` reads `STUDIES` for its choices (no heavy imports here). docs/evaluation.md
§The study says what each figure means.
"""
from __future__ import annotations

import dataclasses as dc
import typing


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
    # the report's own checks on the labelled trial records, by name (apps/study_report.SECTIONS:
    # "push", the T-box's statements of the paper; "shared", the U-box's), or None
    sections: typing.Optional[str] = None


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
    # 300 s); the orderings between the methods are among the statements of the report's push section
    # (apps/study_report.push_sections)
    Target("Flow 20 final success ≥ 0.70 (the paper's reading)", "flow:20/in", 0.70, final=True),
    Target("Supervised below Flow 20 (final), Fisher one-sided p < 0.05", "flow:20/in", "supervised/in",
           strict=True, final=True, test="fisher"),
    Target("Flow 20 faster to success than DDPM 100, log-rank one-sided p < 0.05", "flow:20/in", "ddpm:100/in",
           test="logrank"),
)
SIGNIFICANCE = 0.05  # the one-sided p below which a statistical target is met
# "Flow and diffusion comparable" (paper §IV-B): the 95 % interval of their final success
# rates' difference within ± this. "No significant difference" would be met by any small
# study; an interval inside the margin takes trials to show, and one apart from 0 refutes it.
COMPARABLE_MARGIN = 0.15


SHARED_GAIN = 0.30  # shared − autonomous success that the U-box must show (the paper: autonomous fails, shared succeeds)
SUPPORTED_REACHES = 0.8  # of the operator's far reaches made with the policy's support on


STUDIES = {
    "reach": Study("reach", 86, ("in", "out"), 100, PAPER_REACH, targets=REACH_TARGETS, wall_budget_s=7200.0),
    # the paper gives its T-box success rates only in a figure
    # the paper's 100 trials of 300 s per arm take ~12 h of 2 CPU cores here
    # (docs/evaluation.md): in rounds of 10, every arm advances together
    "tbox": Study("tbox", 68, ("in",), 100, {}, TBOX_CPU_BUDGET, targets=TBOX_TARGETS, eval_round=10,
                  sections="push"),
    # the paper's out-of-distribution test: the T-box policy fails alone and succeeds shared
    "ubox": Study("ubox", 0, ("in",), 30, {}, TBOX_CPU_BUDGET, arms=SHARED_ARMS, checkpoints_of="tbox",
                  eval_round=10, sections="shared",
                  targets=(Target(f"Shared above autonomous by ≥ {SHARED_GAIN:.2f} (final), Fisher one-sided "
                                  "p < 0.05", "shared:flow:20/in", "flow:20/in", final=True, gap=SHARED_GAIN,
                                  test="fisher"),)),
}
NOTES_FILE = "NOTES.md"  # a study's hand-written analysis (why a target is missed), kept by reruns
DEMO_SEED = 1  # `collect --seed` of the study's demonstrations
EVAL_SEED_BASE = {"in": 10_000, "out": 20_000}  # seeds never used by the demonstrations' draws


def eval_name(arm: Arm, distribution: str) -> str:
    return f"{arm.sampler.replace(':', '')}_{distribution}" + ("" if arm.mode == "auto" else f"_{arm.mode}")
