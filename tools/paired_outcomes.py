#!/usr/bin/env python3
"""Paired outcomes of two evaluations of the same seeds: before and after a change.

    python tools/paired_outcomes.py BEFORE AFTER [--keys success,platform]

BEFORE and AFTER are evaluation directories (their trials.jsonl; several joined with
commas). Over the seeds both recorded without an error it prints one JSON object: how many
trials pair, how many agree on every key, the success counts of each, the seeds that differ
and, where the records carry the push tasks' 1 Hz `overlap_trace`, the second from which
each pair's traces differ (> 1 mm of overlap distance): a change that alters what the loop
computes shows there how soon a trial's path leaves the old one (docs/performance.md
§Detection rate).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from common.trials import TRIALS_FILE, TrialLog  # noqa: E402

DIVERGED = 1e-3  # overlap distance: traces further apart than this have parted


def load(dirs: str) -> dict:
    """{seed: record} of the trials without an error in the comma-separated directories."""
    out = {}
    for d in dirs.split(","):
        for r in TrialLog(os.path.join(d, TRIALS_FILE)).records():
            if r.get("error") is None:
                out[r["seed"]] = r
    return out


def parted_at(a: list, b: list) -> int | None:
    """The first second at which two 1 Hz traces differ by more than DIVERGED, or None."""
    n = min(len(a), len(b))
    far = np.flatnonzero(np.abs(np.asarray(a[:n]) - np.asarray(b[:n])) > DIVERGED)
    return int(far[0]) if far.size else None


def paired(before: dict, after: dict, keys: list[str]) -> dict:
    seeds = sorted(set(before) & set(after))
    same = [s for s in seeds if all(before[s].get(k) == after[s].get(k) for k in keys)]
    out = {"paired": len(seeds), "equal": len(same),
           "equal_fraction": round(len(same) / len(seeds), 4) if seeds else None, "keys": keys,
           "success_before": sum(bool(before[s].get("success")) for s in seeds),
           "success_after": sum(bool(after[s].get("success")) for s in seeds),
           "differ": [s for s in seeds if s not in same]}
    traced = [s for s in seeds if before[s].get("overlap_trace") and after[s].get("overlap_trace")]
    if traced:
        out["traces_part_at_s"] = {s: parted_at(before[s]["overlap_trace"], after[s]["overlap_trace"])
                                   for s in traced}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("before")
    p.add_argument("after")
    p.add_argument("--keys", default="success", help="record keys that must agree (default: success)")
    a = p.parse_args(argv)
    print(json.dumps(paired(load(a.before), load(a.after), a.keys.split(","))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
