"""The local worker processes that run closed loops (evaluation trials, demonstrations)."""
from __future__ import annotations

import multiprocessing as mp

# Closed loops a worker process runs before it is replaced by a fresh one. pydrake keeps a
# diagram that holds Python systems alive after its last reference goes (their bound
# methods, held by Drake as callbacks, form a cycle the garbage collector cannot see:
# RobotLocomotion/drake#22515): 21.5 MB per reach loop here (8 loops built in one process,
# results/performance/2026-12-21_loop_leak.py), so one worker of a 500-episode collection
# would hold ~10 GB. A new worker costs ~3 s (imports, the policy's compilation).
LOOPS_PER_WORKER = 20


def worker_pool(workers: int):
    """A pool of `workers` spawned processes, each replaced after LOOPS_PER_WORKER tasks."""
    return mp.get_context("spawn").Pool(workers, maxtasksperchild=LOOPS_PER_WORKER)
