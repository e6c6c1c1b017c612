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


def _quartiles(values) -> tuple[float | None, float | None, float | None]:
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


def reach_summary(ok: list[dict]) -> dict:
    """The reach's figures: placement error over the trials that made contact (median,
    quartiles, the median's interval), how the failures failed, the platform choice."""
    made = [100.0 * r["placement_error_m"] for r in ok if r.get("contact_enabled")]
    med, q1, q3 = _quartiles(made)
    lo, hi = median_interval(made)
    return {"contact_made": len(made),
            "placement_error_cm_median": _round(med), "placement_error_cm_q1": _round(q1),
            "placement_error_cm_q3": _round(q3),
            "placement_error_cm_median_ci95": [_round(lo), _round(hi)],
            "failures": reach_failure_modes(ok)} | platform_choice(ok)


def push_summary(ok: list[dict]) -> dict:
    """The T- and U-box's figures: the best overlap distance's quartiles, the paper's final
    reading of success beside the best-so-far one, box-top stops, the time to success."""
    med, q1, q3 = _quartiles(r.get("overlap_distance_best") for r in ok)
    out = {"overlap_distance_median": _round(med), "overlap_distance_q1": _round(q1),
           "overlap_distance_q3": _round(q3)}
    final = [r for r in ok if "success_final" in r]
    if final:   # the paper's reading: the distance at 300 s below 0.3
        wins_final = sum(bool(r["success_final"]) for r in final)
        lo_f, hi_f = wilson_interval(wins_final, len(final))
        out |= {"success_rate_final": round(wins_final / len(final), 4),
                "success_final_ci95": [round(lo_f, 4), round(hi_f, 4)],
                "box_top_stops": sum(bool(r.get("box_top_touched")) for r in ok)}
    times = [r["success_time_s"] for r in ok if r.get("success_time_s") is not None]
    if times:
        out |= {"success_time_s_median": _round(float(np.median(times)), 1),
                "success_time_s_iqr": _round(float(np.subtract(*np.percentile(times, [75, 25]))), 1)}
    return out


# A failed reach whose ball lies this far (as a fraction of the gap) or more from both
# platforms' centres along the line between them is "between" them: the two modes averaged.
# 0.25 of the 0.35 m gap is 8.75 cm, beyond the 8 cm of success.
BETWEEN_MARGIN = 0.25


def reach_failure_modes(records: list[dict]) -> dict:
    """How the failed reach trials failed: `between` the platforms (the modes averaged),
    `beside` one platform (imprecise), `no_contact` (no support made, or an error or a fall);
    `unknown`: records without the contact's place (older ones)."""
    modes = {"failures": 0, "between": 0, "beside": 0, "no_contact": 0, "unknown": 0}
    for r in records:
        if r.get("success"):
            continue
        modes["failures"] += 1
        if r.get("error") is not None or r.get("fell") or not r.get("contact_enabled"):
            modes["no_contact"] += 1
        elif r.get("along_platforms") is None:
            modes["unknown"] += 1
        elif BETWEEN_MARGIN < r["along_platforms"] < 1.0 - BETWEEN_MARGIN:
            modes["between"] += 1
        else:
            modes["beside"] += 1
    return modes


def platform_choice(records: list[dict]) -> dict:
    """The reach's platform choices against the scene: the right fraction, and how often the
    choice agrees with "right exactly when the platforms' first coordinate is below 0" (the
    earlier demonstrator's coupling; a policy that picks its platform independently of the
    scene agrees about half the time). Over the trials that made contact and record their
    scene."""
    rows = [(r["platform"], r["scene"]["reach_platforms"][0]) for r in records
            if r.get("contact_enabled") and r.get("platform") is not None
            and "reach_platforms" in (r.get("scene") or {})]
    if not rows:
        return {}
    right = np.array([p == 1 for p, _ in rows])
    below = np.array([x < 0 for _, x in rows])
    return {"right_fraction": round(float(right.mean()), 4),
            "offset_rule_agreement": round(float(np.mean(right == below)), 4),
            "choice_trials": len(rows)}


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


def _round(x, nd=4):
    return None if x is None else round(float(x), nd)


def success_by_time(records: list[dict], horizon: float, step: float = 1.0):
    """(t, fraction of trials that have succeeded by t): the T-box figure's upper plot."""
    t = np.arange(0.0, horizon + 1e-9, step)
    times = np.array([r["success_time_s"] if r.get("success_time_s") is not None else np.inf
                      for r in records], float)
    frac = (times[None, :] <= t[:, None]).mean(axis=1) if len(records) else np.zeros_like(t)
    return t, frac


def best_distance_over_time(records: list[dict], horizon: float, step: float = 1.0,
                            key: str = "overlap_best_trace"):
    """(t, median, q1, q3) of each trial's best overlap distance so far (`key`
    "overlap_trace": the actual distance), a trial that ended early keeping its last value:
    the T-box figure's lower plot."""
    t = np.arange(0.0, horizon + 1e-9, step)
    rows = []
    for r in records:
        trace = r.get(key)  # 1 Hz samples from t = 0
        if trace:
            trace = np.asarray(trace, float)
            idx = np.minimum((t / step).astype(int), len(trace) - 1)
            rows.append(trace[idx])
    if not rows:
        nan = np.full_like(t, np.nan)
        return t, nan, nan, nan
    q1, med, q3 = np.percentile(np.stack(rows), [25, 50, 75], axis=0)
    return t, med, q1, q3


def plot_reach(evals: dict[str, list[dict]], path: str | Path) -> None:
    """Placement error over the trials that made contact, one box per evaluation, with the
    8 cm success threshold (the paper's reach figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(evals)
    data = [[100.0 * r["placement_error_m"] for r in evals[k]
             if r.get("error") is None and r.get("contact_enabled")] or [np.nan] for k in labels]
    fig, ax = plt.subplots(figsize=(1.4 * len(labels) + 2, 3.6))
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(labels) + 1), labels, rotation=20)
    ax.axhline(8.0, color="tab:red", ls="--", lw=1, label="success threshold (8 cm)")
    ax.set_ylabel("placement error (cm)")
    # above the axes: inside, it hid the outliers it sits on
    ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), frameon=False, fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_push(evals: dict[str, list[dict]], path: str | Path, *, horizon: float = 300.0) -> None:
    """Fraction of trials succeeded by time t, and the best overlap distance so far (median
    and quartiles), one line per evaluation (the paper's T-box figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    actual = any(r.get("overlap_trace") for recs in evals.values() for r in recs)
    rows = 3 if actual else 2
    fig, axes = plt.subplots(rows, 1, figsize=(6.5, 3 * rows), sharex=True)
    top, bottom = axes[0], axes[1]
    for label, recs in evals.items():
        t, frac = success_by_time(recs, horizon)
        top.plot(t, frac, label=label)
        for ax, key in ((bottom, "overlap_best_trace"),) + (((axes[2], "overlap_trace"),) if actual else ()):
            t, med, q1, q3 = best_distance_over_time(recs, horizon, key=key)
            line, = ax.plot(t, med, label=label)
            ax.fill_between(t, q1, q3, color=line.get_color(), alpha=0.2)
    top.set_ylabel("success rate by t")
    top.set_ylim(0, 1.02)
    top.legend(loc="upper left")
    bottom.set_ylabel("best overlap distance")
    if actual:
        axes[2].set_ylabel("overlap distance at t")
    for ax in axes[1:]:
        ax.axhline(0.3, color="tab:red", ls="--", lw=1)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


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
    return {"p_one_sided": round(float(res.pvalue), 4), "statistic": round(float(res.statistic), 3),
            "median_s": [round(float(np.median(ta)), 1), round(float(np.median(tb)), 1)],
            "iqr_s": [iqr(ta), iqr(tb)], "successes": [len(ta), len(tb)], "trials": [len(faster), len(slower)]}


def fisher_test(a: list[dict], b: list[dict], key: str = "success") -> dict:
    """Fisher's exact test that `a`'s success rate (records' `key`) is above `b`'s (one-sided)
    and two-sided, with the counts."""
    from scipy import stats

    wa, wb = sum(bool(r.get(key)) for r in a), sum(bool(r.get(key)) for r in b)
    table = [[wa, len(a) - wa], [wb, len(b) - wb]]
    return {"successes": [wa, wb], "trials": [len(a), len(b)],
            "p_one_sided": round(float(stats.fisher_exact(table, alternative="greater")[1]), 4),
            "p_two_sided": round(float(stats.fisher_exact(table)[1]), 4)}


def drawer_summary(records: list[dict]) -> dict:
    """The dishwasher's figures: the lenient reading beside the latch rule, the final
    openings (median and largest, mm), the time both were first closed, and for a
    disturbance trial whether the pull came and the drawer was closed again."""
    out = {}
    if records and all("success_lenient" in r for r in records):
        out["success_rate_lenient"] = round(sum(bool(r["success_lenient"]) for r in records) / len(records), 4)
    finals = [max(r["upper_open_m"], r["lower_open_m"]) for r in records if "upper_open_m" in r]
    if finals:
        out |= {"final_opening_mm_median": round(1e3 * float(np.median(finals)), 1),
                "final_opening_mm_max": round(1e3 * float(np.max(finals)), 1)}
    both = [max(r["upper_closed_s"], r["lower_closed_s"]) for r in records
            if r.get("upper_closed_s") is not None and r.get("lower_closed_s") is not None]
    if both:
        out["both_closed_s_median"] = round(float(np.median(both)), 1)
    pulled = [r for r in records if r.get("upper_reopen_peak_s") is not None]
    if any("upper_reopen_peak_s" in r for r in records):
        wins = sum(bool(r.get("success")) for r in pulled)
        lo, hi = wilson_interval(wins, len(pulled))
        out |= {"pull_came": len(pulled), "pull_never_came": len(records) - len(pulled),
                "reclosed_after_pull": wins, "reclosed_ci95": [round(lo, 4), round(hi, 4)]}
    return out
