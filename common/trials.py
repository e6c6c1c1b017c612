"""Evaluation trials as records: one JSON line per trial, summaries and the paper's plots.

Pure Python (numpy, matplotlib): the evaluation runner (apps/evaluate.py) writes the
records, anything can read them. A trial log is append-only: each record is one line written
with a single write and fsynced, so a run stopped at any moment loses at most the trial it
was running, and a rerun skips the trials already recorded (docs/evaluation.md). A trial
that raised is recorded with its error but is not done: a rerun retries it. Appends take the
log's lock and skip a seed already done, so two processes on one log never record a seed
twice.
"""
from __future__ import annotations

import fcntl
import json
import math
import os
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from common.errors import UserError

TRIALS_FILE = "trials.jsonl"
SUMMARY_FILE = "summary.json"


class TrialLog:
    """The append-only JSONL file of one evaluation's trials, keyed by seed."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def records(self) -> list[dict]:
        """Every complete record. A last line cut short by a crash is ignored (its trial
        reruns); a malformed line elsewhere is an error naming the file and the line."""
        if not self.path.is_file():
            return []
        lines = self.path.read_text().splitlines()
        out = []
        for k, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                if k == len(lines) - 1:
                    break  # the trial being written when the run stopped
                raise UserError(f"{self.path}: line {k + 1} is not a JSON trial record") from None
            if not isinstance(rec, dict) or "seed" not in rec:
                raise UserError(f"{self.path}: line {k + 1}: expected a trial record with a 'seed'")
            if not isinstance(rec["seed"], int) or isinstance(rec["seed"], bool) or rec["seed"] < 0:
                raise UserError(f"{self.path}: line {k + 1}: 'seed' is {rec['seed']!r}, expected a "
                                "non-negative integer")
            out.append(rec)
        return out

    def latest(self) -> dict[int, dict]:
        """{seed: the seed's last record}: a retried trial's new record replaces its error."""
        return {r["seed"]: r for r in self.records()}

    def of_seeds(self, seeds) -> list[dict]:
        """The latest record of each of `seeds` that has one, in their order: the trials an
        evaluation of those seeds counts."""
        latest = self.latest()
        return [latest[s] for s in seeds if s in latest]

    def done_seeds(self) -> set[int]:
        """The seeds whose trial ran to its end (an error is not done: a rerun retries it)."""
        return {s for s, r in self.latest().items() if r.get("error") is None}

    @contextmanager
    def _locked(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:     # the log itself is the lock: no file beside it
            fcntl.flock(f, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    def append(self, record: dict) -> bool:
        """Appends `record`; False (nothing written) when its seed is already done, e.g. by
        another process on the same log."""
        with self._locked():
            if record.get("error") is None and int(record["seed"]) in self.done_seeds():
                return False
            self._drop_partial_tail()
            line = (json.dumps(record, allow_nan=False) + "\n").encode()
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                os.write(fd, line)
                os.fsync(fd)
            finally:
                os.close(fd)
        return True

    def _drop_partial_tail(self) -> None:
        """A crash mid-write leaves a last line without its newline: cut it before appending,
        so the next record starts on a line of its own (complete records are never touched)."""
        if not self.path.is_file() or self.path.stat().st_size == 0:
            return
        data = self.path.read_bytes()
        if data.endswith(b"\n"):
            return
        with open(self.path, "r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate (sound at 0 and n successes)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def difference_interval(wa: int, na: int, wb: int, nb: int, z: float = 1.96) -> tuple[float, float]:
    """95 % interval of the difference of two success rates, wa/na − wb/nb: Newcombe's hybrid
    score interval (his method 10, from each rate's Wilson interval), sound at 0 and n."""
    pa, pb = wa / na, wb / nb
    (la, ua), (lb, ub) = wilson_interval(wa, na, z), wilson_interval(wb, nb, z)
    d = pa - pb
    return (max(-1.0, d - math.sqrt((pa - la) ** 2 + (ub - pb) ** 2)),
            min(1.0, d + math.sqrt((ua - pa) ** 2 + (pb - lb) ** 2)))


def quartiles(values) -> tuple[float | None, float | None, float | None]:
    v = np.asarray([x for x in values if x is not None], float)
    if v.size == 0:
        return None, None, None
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    return float(med), float(q1), float(q3)


def summarize(records: list[dict], *, extra=None) -> dict:
    """The figures of one evaluation (one task, sampler and distribution) over its trials;
    `extra(records)` adds the task's own (Task.trial_summary: reach_summary, push_summary,
    drawer_summary), over the trials that did not raise.

    A trial that raised is no outcome: it is counted in `errors`, apart from the `trials`
    whose success rate this is."""
    ok = [r for r in records if r.get("error") is None]
    n = len(ok)
    wins = sum(bool(r.get("success")) for r in ok)
    lo, hi = wilson_interval(wins, n)
    ms = [r["inference_ms_median"] for r in ok if r.get("inference_ms_median") is not None]
    out = {"trials": n, "success_rate": round(wins / n, 4) if n else None,
           "success_ci95": [round(lo, 4), round(hi, 4)], "errors": len(records) - n,
           "fell": sum(bool(r.get("fell")) for r in ok),
           "inference_ms_median": round(float(np.median(ms)), 2) if ms else None,
           "trials_wall_s": round(sum(float(r.get("wall_s", 0.0)) for r in records), 1)}
    return out | (extra(ok) if extra is not None else {})


def median_interval(values, z: float = 1.96) -> tuple[float | None, float | None]:
    """Distribution-free 95 % interval of a median: the order statistics of ranks
    n/2 − z·√n/2 and 1 + n/2 + z·√n/2 (1-based, rounded; the binomial's normal
    approximation), clamped to the sample."""
    v = np.sort(np.asarray([x for x in values if x is not None], float))
    n = v.size
    if n == 0:
        return None, None
    half = z * math.sqrt(n) / 2
    lo = min(n - 1, max(0, round(n / 2 - half) - 1))
    hi = min(n - 1, max(lo, round(1 + n / 2 + half) - 1))
    return float(v[lo]), float(v[hi])


def round_or_none(x, nd=4):
    return None if x is None else round(float(x), nd)


def time_to_success_test(faster: list[dict], slower: list[dict], horizon: float) -> dict:
    """Whether `faster`'s trials succeed sooner than `slower`'s: the log-rank test (one-sided)
    on the time to success, a trial that never succeeded censored at its end (the horizon),
    with each arm's median time and spread over its successes (scipy.stats.logrank)."""
    from scipy import stats

    def censored(recs):
        done = [float(r["success_time_s"]) for r in recs if r.get("success_time_s") is not None]
        never = [float(r.get("sim_time_s", horizon)) for r in recs if r.get("success_time_s") is None]
        return stats.CensoredData(uncensored=done, right=never), done

    (a, ta), (b, tb) = censored(faster), censored(slower)
    if not ta or not tb:
        return {"p_one_sided": None, "why": "an arm has no success"}
    # scipy's statistic is positive when the first sample's events (here: successes) come
    # sooner than expected under equal hazards, so "greater" is "the first arm is faster"
    # (tests/test_trials.py checks the direction on arms of known order)
    res = stats.logrank(a, b, alternative="greater")
    iqr = lambda v: round(float(np.subtract(*np.percentile(v, [75, 25]))), 1)  # noqa: E731
    return {"p_one_sided": _p(res.pvalue), "statistic": round(float(res.statistic), 3),
            "median_s": [round(float(np.median(ta)), 1), round(float(np.median(tb)), 1)],
            "iqr_s": [iqr(ta), iqr(tb)], "successes": [len(ta), len(tb)], "trials": [len(faster), len(slower)]}


def fisher_test(a: list[dict], b: list[dict], key: str = "success") -> dict:
    """Fisher's exact test that `a`'s success rate (records' `key`) is above `b`'s (one-sided)
    and two-sided, with the counts and the 95 % interval of the difference (a − b)."""
    wa, wb = sum(bool(r.get(key)) for r in a), sum(bool(r.get(key)) for r in b)
    return fisher_counts(wa, len(a), wb, len(b))


def fisher_counts(wa: int, na: int, wb: int, nb: int) -> dict:
    """`fisher_test` on counts: wa of na against wb of nb."""
    from scipy import stats

    table = [[wa, na - wa], [wb, nb - wb]]
    return {"successes": [wa, wb], "trials": [na, nb],
            "p_one_sided": _p(stats.fisher_exact(table, alternative="greater")[1]),
            "p_two_sided": _p(stats.fisher_exact(table)[1]),
            "difference_ci95": [round(x, 3) for x in difference_interval(wa, na, wb, nb)]
            if na and nb else None}


def _p(p) -> float:
    """A p-value to 3 significant digits: a small one stays readable (2.1e-07, never 0.0)."""
    return float(f"{float(p):.3g}")


