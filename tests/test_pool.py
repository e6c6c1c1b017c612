"""common/pool.map_loops: where closed loops run, and that a worker is replaced after its
share of them (pydrake keeps every dropped diagram: common/pool.py)."""
import os
import time

from common.pool import map_loops


def _pid_and_job(job):
    return os.getpid(), job


def test_few_jobs_on_one_worker_run_in_this_process():
    out = list(map_loops(_pid_and_job, [1, 2, 3], workers=1, loops_per_worker=3))
    assert out == [(os.getpid(), 1), (os.getpid(), 2), (os.getpid(), 3)]


def test_many_jobs_on_one_worker_run_in_fresh_processes():
    out = list(map_loops(_pid_and_job, list(range(5)), workers=1, loops_per_worker=2))
    assert [job for _, job in out] == list(range(5))  # in order
    pids = [pid for pid, _ in out]
    assert os.getpid() not in pids
    # one worker, replaced after every 2 loops: 3 processes, each running consecutive jobs
    assert pids[0] == pids[1] != pids[2] == pids[3] != pids[4]
    assert len(set(pids)) == 3


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:   # a zombie is ended too: it only waits to be reaped
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_stopping_early_ends_the_workers():
    loops = map_loops(_pid_and_job, list(range(6)), workers=2, ordered=False, loops_per_worker=2)
    pid, job = next(loops)
    assert pid != os.getpid() and job in range(6)
    assert _alive(pid)
    loops.close()  # terminates the pool; nothing left running or raised
    deadline = time.monotonic() + 10
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(pid), "a worker outlived the stop"
