"""The local worker processes that run closed loops (evaluation trials, demonstrations)."""
from __future__ import annotations

import multiprocessing as mp
import typing

# Closed loops a worker process runs before it is replaced by a fresh one. pydrake keeps a
# diagram that holds Python systems alive after its last reference goes: 21.5 MB per reach
# loop here (measured by dropping loops in one process), so one worker of a 500-episode
# collection would hold ~10 GB. Trials and episodes now free their loops
# (apps/simulator_tools.release_diagram), which leaves ~3.5 MB per loop: the Python
# systems' shells and what Drake holds for them. The fresh worker bounds that. A new worker
# costs ~3 s (imports, the policy's compilation).
LOOPS_PER_WORKER = 20


def worker_pool(workers: int, *, loops_per_worker: int = LOOPS_PER_WORKER):
    """A pool of `workers` spawned processes, each replaced after `loops_per_worker` tasks."""
    return mp.get_context("spawn").Pool(workers, maxtasksperchild=loops_per_worker)


def map_loops(fn: typing.Callable, jobs: typing.Sequence, *, workers: int, ordered: bool = True,
              loops_per_worker: int = LOOPS_PER_WORKER) -> typing.Iterator:
    """Yields fn(job) for each job, each job building and running closed loops.

    One worker with at most `loops_per_worker` jobs runs them in this process (no process to
    start, and what this process keeps of them stays bounded); otherwise in a `worker_pool`,
    so one worker over many jobs is a fresh process every `loops_per_worker` of them too.
    `ordered`: in the jobs' order, else as they finish. The pool is closed when every result
    was taken, and terminated when the caller stops early (an error, Ctrl-C)."""
    jobs = list(jobs)
    if workers == 1 and len(jobs) <= loops_per_worker:
        yield from map(fn, jobs)
        return
    pool = worker_pool(max(1, min(workers, len(jobs))), loops_per_worker=loops_per_worker)
    finished = False
    try:
        yield from (pool.imap if ordered else pool.imap_unordered)(fn, jobs)
        finished = True
    finally:
        pool.close() if finished else pool.terminate()
        pool.join()
