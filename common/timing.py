"""Wall time of the closed loop's parts, for `run.py bench loop` and docs/performance.md.

Systems time their own compute (not the evaluation of their inputs, which is their sources'
work) with `timed(part)`. The totals are diagnostics, not simulation state: one running sum
and count per part name, so they stay bounded however long a process simulates.
`recent(part)` keeps the last RECENT durations of a part, for medians (bench seiko).
"""
from __future__ import annotations

import collections
import contextlib
import time

RECENT = 50_000

_total = collections.defaultdict(float)
_count = collections.defaultdict(int)
_recent = collections.defaultdict(lambda: collections.deque(maxlen=RECENT))


@contextlib.contextmanager
def timed(part: str):
    t0 = time.perf_counter()
    try:
        yield
    finally:
        add(part, time.perf_counter() - t0)


def add(part: str, seconds: float) -> None:
    _total[part] += seconds
    _count[part] += 1
    _recent[part].append(seconds)


def totals() -> dict:
    """{part: (seconds, calls)} since the last reset."""
    return {p: (_total[p], _count[p]) for p in _total}


def recent_ms(part: str) -> list:
    """The part's last RECENT durations, in milliseconds."""
    return [1e3 * s for s in _recent[part]]


def reset() -> None:
    _total.clear()
    _count.clear()
    _recent.clear()
