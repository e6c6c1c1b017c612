"""The VM's speed now: CPU ms of a fixed pure-Python loop and of a fixed numpy loop.

The project's code does not change between two calls, so their spread is the machine's
(docs/performance.md §Session 19). Run it in a loop beside a benchmark to see the phase:
    while true; do python results/performance/2026-12-21_phase_probe.py; sleep 60; done
"""
import datetime
import time

import numpy as np


def main() -> None:
    t0 = time.process_time()
    s = 0
    for i in range(2_000_000):
        s += i * i
    t1 = time.process_time()
    a = np.random.default_rng(0).normal(size=(200, 200))
    for _ in range(200):
        a = a @ a
        a /= np.abs(a).max()
    t2 = time.process_time()
    print(datetime.datetime.now().strftime("%H:%M:%S"),
          f"python loop {1e3 * (t1 - t0):.0f} ms, numpy loop {1e3 * (t2 - t1):.0f} ms CPU", flush=True)


if __name__ == "__main__":
    main()
