"""A push study's records by round of trials: the round tables of its NOTES.md.

    python tools/study_rounds.py [EVALS_DIR] [--study tbox|ubox]

Reads `<arm>/trials.jsonl` under EVALS_DIR (default results/<study>/evals) for every arm of
the study (apps/studies.py `STUDIES`) and prints, per arm, a Markdown table: each round's
trials (the study's `eval_round`, else 10), successes on each reading with their 95 % Wilson
interval (best so far, and final: the paper's), the median
[Q1, Q3] best overlap distance, the falls and the seeds that succeeded, with the simulated
second of their first success; then all rounds so far. Nothing is run: it only reads.
"""
import argparse
import json
import os
import sys

import numpy as np

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, ROOT)
from apps.studies import EVAL_SEED_BASE, STUDIES, eval_name  # noqa: E402
from common.trials import wilson_interval  # noqa: E402


PUSH_STUDIES = ("tbox", "ubox")  # the studies whose trials record overlap distances


def _rate(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"{k} / {n} = {k / n:.2f} [{lo:.2f}, {hi:.2f}]"


def row(label: str, trials: list) -> str:
    """One table row over `trials`."""
    n = len(trials)
    wins = [t for t in trials if t["success"]]
    d = np.array([t["overlap_distance_best"] for t in trials], float)
    q1, med, q3 = np.percentile(d, [25, 50, 75])
    falls = sum(bool(t["fell"]) for t in trials)
    seeds = ", ".join(f"{t['seed']} ({t['success_time_s']:.0f} s)" for t in sorted(wins, key=lambda t: t["seed"]))
    # records from before the final reading (results/tbox_1epoch) have none: "–"
    final = (_rate(sum(bool(t["success_final"]) for t in trials), n)
             if all("success_final" in t for t in trials) else "–")
    readings = _rate(len(wins), n) + " | " + final
    return f"| {label} | {n} | {readings} | {med:.3f} [{q1:.3f}, {q3:.3f}] | {falls} | {seeds or '–'} |"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("evals", nargs="?", help="the study's evals folder (default results/<study>/evals)")
    ap.add_argument("--study", choices=PUSH_STUDIES, default="tbox", help="whose arms to read (default tbox)")
    a = ap.parse_args(argv)
    spec = STUDIES[a.study]
    evals = a.evals or os.path.join(ROOT, "results", spec.task, "evals")
    if not os.path.isdir(evals):
        ap.error(f"EVALS_DIR {evals!r}: no such folder (expected a study's evals/, e.g. results/tbox/evals)")
    per_round = spec.eval_round or 10
    head = "success, best so far | success, final (the paper's)"
    for dist in spec.distributions:
        base = EVAL_SEED_BASE[dist]
        for arm in spec.arms:
            path = os.path.join(evals, eval_name(arm, dist), "trials.jsonl")
            if not os.path.exists(path):
                continue
            with open(path) as f:
                trials = [json.loads(line) for line in f if line.strip()]
            if not trials:
                continue
            print(f"\n| {arm.name} ({dist}) | trials | {head} | best overlap distance, median [Q1, Q3] "
                  f"| falls | successes (simulated s) |\n|{'---|' * 7}")
            rounds = sorted({(t["seed"] - base) // per_round for t in trials})
            for r in rounds:
                first = base + r * per_round
                print(row(f"round {r + 1} ({first}–{first + per_round - 1})",
                          [t for t in trials if (t["seed"] - base) // per_round == r]))
            if len(rounds) > 1:
                print(row(f"rounds 1–{rounds[-1] + 1}", trials))


if __name__ == "__main__":
    main()
