"""A push study's records by round of 10 seeds: the tables of results/tbox_1epoch/NOTES.md.

    python tools/study_rounds.py [EVALS_DIR]

Reads `<method>_in/trials.jsonl` under EVALS_DIR (default results/tbox/evals) and prints,
per method, a Markdown table: each round's trials, successes with their 95 % Wilson interval,
the median [Q1, Q3] best overlap distance, the falls and the successful seeds with the
simulated second of their success; then all rounds so far. Nothing is run: it only reads.
"""
import json
import os
import sys

import numpy as np

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, ROOT)
from common.trials import wilson_interval  # noqa: E402

METHODS = (("flow20_in", "Flow 20"), ("ddpm100_in", "DDPM 100"), ("ddim20_in", "DDIM 20"),
           ("supervised_in", "Supervised"))
SEED_BASE, ROUND = 10000, 10


def row(label: str, trials: list) -> str:
    n = len(trials)
    wins = [t for t in trials if t["success"]]
    lo, hi = wilson_interval(len(wins), n)
    d = np.array([t["overlap_distance_best"] for t in trials], float)
    q1, med, q3 = np.percentile(d, [25, 50, 75])
    falls = sum(bool(t["fell"]) for t in trials)
    seeds = ", ".join(f"{t['seed']} ({t['success_time_s']:.0f} s)" for t in sorted(wins, key=lambda t: t["seed"]))
    return (f"| {label} | {n} | {len(wins)} / {n} = {len(wins) / n:.2f} [{lo:.2f}, {hi:.2f}] | "
            f"{med:.3f} [{q1:.3f}, {q3:.3f}] | {falls} | {seeds or '–'} |")


def main() -> None:
    evals = sys.argv[1] if len(sys.argv) > 1 else os.path.join(ROOT, "results", "tbox", "evals")
    for folder, name in METHODS:
        path = os.path.join(evals, folder, "trials.jsonl")
        if not os.path.exists(path):
            continue
        with open(path) as f:
            trials = [json.loads(line) for line in f if line.strip()]
        print(f"\n| {name} | trials | success [95 % Wilson] | best overlap distance, median [Q1, Q3] "
              "| falls | successes (simulated s) |\n|---|---|---|---|---|---|")
        rounds = sorted({(t["seed"] - SEED_BASE) // ROUND for t in trials})
        for r in rounds:
            first = SEED_BASE + r * ROUND
            print(row(f"round {r + 1} ({first}–{first + ROUND - 1})",
                      [t for t in trials if (t["seed"] - SEED_BASE) // ROUND == r]))
        if len(rounds) > 1:
            print(row(f"rounds 1–{rounds[-1] + 1}", trials))


if __name__ == "__main__":
    main()
